"""Landmark facings in the stochastic map: the (x, y, φ) state against a dense textbook EKF, its
consistency (NEES), maps without facings unchanged, and faces seen from behind refused."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from agent.method.consistency import chi2_quantile
from agent.method.stochastic_map import ColouredSightingError, MappingParams, StochasticMap
from agent.models.angles import wrap_angle
from agent.types import Observation, OdometryDelta
from tests import mapping_sim as sim
from tests.dense_ekf import DenseEKF

R = sim.COV_RB
FACING_VAR = math.radians(3.0) ** 2


class DenseFacingEKF(DenseEKF):
    """The dense reference with facings: φ appended at a landmark's first facing, the facing applied
    after the range and bearing as a scalar iterated update with full Jacobians (Joseph form)."""

    def __init__(self, relinearisations: int):
        super().__init__(relinearisations)
        self.phi: dict[str, int] = {}

    def update(self, obs: Observation, gate: float) -> None:
        super().update(obs, gate)
        if math.isnan(obs.facing_rad):
            return
        j = self.slots[obs.landmark_id]
        if obs.landmark_id not in self.phi:
            self._add_facing(obs, j)
            return
        k = self.phi[obs.landmark_id]
        angles = [2, *self.phi.values()]
        x0 = self.x.copy()
        xi = x0
        for _ in range(self.iters):
            dx, dy = xi[j] - xi[0], xi[j + 1] - xi[1]
            q = dx * dx + dy * dy
            H = np.zeros((1, x0.size))
            H[0, [0, 1, j, j + 1, k]] = [-dy / q, dx / q, dy / q, -dx / q, 1.0]
            S = (H @ self.P @ H.T).item() + obs.facing_var_rad2
            K = self.P @ H.T / S
            nu = wrap_angle(obs.facing_rad - (xi[k] - math.atan2(dy, dx) - math.pi))
            d = x0 - xi
            d[angles] = wrap_angle(d[angles])
            xi = x0 + K[:, 0] * (nu - (H @ d).item())
            xi[angles] = wrap_angle(xi[angles])
        IKH = np.eye(x0.size) - K @ H
        self.x = xi
        self.P = IKH @ self.P @ IKH.T + obs.facing_var_rad2 * K @ K.T

    def _add_facing(self, obs: Observation, j: int) -> None:
        N = self.x.size
        dx, dy = self.x[j] - self.x[0], self.x[j + 1] - self.x[1]
        q = dx * dx + dy * dy
        J = np.zeros((N + 1, N))
        J[:N, :N] = np.eye(N)
        J[N, [0, 1, j, j + 1]] = [dy / q, -dx / q, -dy / q, dx / q]
        self.x = np.append(self.x, wrap_angle(math.atan2(dy, dx) + math.pi + obs.facing_rad))
        self.P = J @ self.P @ J.T
        self.P[N, N] += obs.facing_var_rad2
        self.phi[obs.landmark_id] = N


def facing_run(rng: np.random.Generator, n: int = 16, steps: int = 150
               ) -> tuple[np.ndarray, sim.Facings, list[sim.Step]]:
    """Landmarks along a room's walls, their faces turned to the room's centre ± 23°, and a run."""
    lm = sim.room_landmarks(rng, n)
    facings = sim.Facings(sim.facing_centre(lm) + rng.uniform(-0.4, 0.4, n))
    return lm, facings, sim.run(rng, lm, steps=steps, facings=facings)


@pytest.mark.parametrize("relinearisations", [0, 1, 3])
def test_sparse_facing_update_equals_dense_textbook_ekf(relinearisations: int) -> None:
    rng = np.random.default_rng(40 + relinearisations)
    _, _, steps = facing_run(rng, 10, 80)
    # No gate (p = 1 − 1e-12) and neither adaptation nor inflation: the textbook filter has none.
    params = MappingParams(relinearisations=relinearisations, initial_landmarks=1, adapt_noise=False,
                           max_inflation=0.0, gate_probability=1.0 - 1e-12, relinearisation_tolerance=0.0)
    sparse, dense = StochasticMap(sim.NOISE, params), DenseFacingEKF(relinearisations)
    for k, step in enumerate(steps):
        sparse.predict(step.delta)
        dense.predict(step.delta)
        # every third sighting without its facing: landmarks that get their φ after their position
        observations = [o if (k + i) % 3 else dataclasses.replace(o, facing_rad=math.nan, facing_var_rad2=math.nan)
                        for i, o in enumerate(step.observations)]
        sparse.update(observations)
        for obs in observations:
            dense.update(obs, params.gate_chi2)
    assert sparse.health().rejected == 0
    # Both append a landmark's states, and a facing's, where they come: the layouts are the same.
    assert len(dense.phi) == len(sparse.landmark_ids) >= 5
    for lid in sparse.landmark_ids:
        mean, _ = sparse.landmark_state(lid)
        np.testing.assert_allclose(mean, dense.x[[dense.slots[lid], dense.slots[lid] + 1, dense.phi[lid]]],
                                   rtol=0, atol=1e-9)
    phi = list(dense.phi.values())
    x = sparse.x.copy()
    x[phi] = wrap_angle(x[phi])
    np.testing.assert_allclose(x, dense.x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(sparse.P, dense.P, rtol=0, atol=1e-9)
    assert sparse.health().facing_updates > 50


RUNS = 40


def test_landmark_pose_nees_with_facings_inside_the_95_percent_band() -> None:
    """The (x, y, φ) of every landmark at the end of seeded runs: ANEES inside the χ² band. The
    landmarks of one run share the robot's errors, so the band is that of RUNS independent draws
    (the mean over correlated ones varies less than one per run, more than all independent)."""
    nees, nees_facing = [], []
    for run in range(RUNS):
        rng = np.random.default_rng(2000 + run)
        lm, facings, steps = facing_run(rng)
        m = StochasticMap(sim.NOISE)
        for step in steps:
            m.predict(step.delta)
            m.update(step.observations)
        per_run, per_run_facing = [], []
        for lid in m.landmark_ids:
            i = int(lid[1:])
            mean, cov = m.landmark_state(lid)
            assert mean.shape == (3,)
            e = np.array([*(mean[:2] - lm[i]), wrap_angle(mean[2] - facings.facing_rad[i])])
            per_run.append(e @ np.linalg.solve(cov, e))
            per_run_facing.append(e[2] ** 2 / cov[2, 2])
        nees.append(np.mean(per_run))
        nees_facing.append(np.mean(per_run_facing))
        assert m.health().back_facing == 0
    for dof, values in ((3, nees), (1, nees_facing)):
        lo = chi2_quantile(dof * RUNS, -1.959964) / RUNS
        hi = chi2_quantile(dof * RUNS, 1.959964) / RUNS
        assert lo <= np.mean(values) <= hi, (dof, lo, hi, np.mean(values))


#: x, P and the exported map of the runs of `runs_without_facings`, as the stochastic map gave them
#: before facings joined the state. Recorded where this code gave that version's sha256 of the same
#: arrays bit for bit; a digest holds on one kind of CPU only (numpy picks its kernels by the
#: CPU's instruction sets, and they round differently), so they are compared to 1e-9 here, the
#: discrete outcomes exactly.
BEFORE_FACINGS = Path(__file__).with_name("data") / "map_before_facings.json"
#: Random directions v of the quadratic forms vᵀPv that stand for the whole of P.
_N_FORMS = 4


def runs_without_facings() -> list[StochasticMap]:
    """Runs without facing: white and coloured sighting errors, ambiguous observations, buffer
    growth; every iteration taken and the pose inflated alone, as then (the iterations' early stop
    and the recent landmarks' share of an inflation came later)."""
    every_iteration = MappingParams(relinearisation_tolerance=0.0, inflate_recent=False)
    maps = []
    for seed, coloured in ((3, None), (4, ColouredSightingError(0.03, 0.02, 1.0, 1.0))):
        rng = np.random.default_rng(seed)
        lm = sim.room_landmarks(rng, 30)
        m = StochasticMap(sim.NOISE, dataclasses.replace(every_iteration, initial_landmarks=2), coloured)
        for step in sim.run(rng, lm, steps=300):
            m.predict(step.delta)
            m.update(step.observations)
        maps.append(m)
    rng = np.random.default_rng(6)
    lm = sim.room_landmarks(rng, 24)
    m = StochasticMap(sim.NOISE, every_iteration)
    for step in sim.run(rng, lm, steps=300):
        m.predict(step.delta)
        m.update([dataclasses.replace(o, landmark_id="C#?", class_id="C") if int(o.landmark_id[1:]) % 4 == 0 else o
                  for o in step.observations])
    return [*maps, m]


def fingerprint(m: StochasticMap) -> dict[str, object]:
    """What a run left: its landmarks, counters and classes exactly; x, the diagonal of P, vᵀPv
    for seeded directions v, the exported means and covariances as numbers."""
    out = m.landmark_map()
    forms = np.random.default_rng(0).normal(size=(_N_FORMS, m.x.size))
    return {"ids": list(out.ids), "classes": list(out.classes), "rejected": m.health().rejected,
            "inflated": m.health().inflated, "has_facing": bool(out.has_facing.any()),
            "x": m.x.tolist(), "p_diagonal": np.diag(m.P).tolist(),
            "p_forms": np.einsum("ki,ij,kj->k", forms, m.P, forms).tolist(),
            "means": out.means_m.ravel().tolist(), "covs": out.covs_m2.ravel().tolist()}


def test_runs_without_facings_are_the_map_before_facings() -> None:
    recorded = json.loads(BEFORE_FACINGS.read_text())
    runs = [fingerprint(m) for m in runs_without_facings()]
    assert len(runs) == len(recorded)
    for run, before in zip(runs, recorded, strict=True):
        for key in ("ids", "classes", "rejected", "inflated", "has_facing"):
            assert run[key] == before[key], key
        for key in ("x", "p_diagonal", "p_forms", "means", "covs"):
            np.testing.assert_allclose(run[key], before[key], rtol=1e-9, atol=1e-15, err_msg=key)


def mapped_facing_ahead() -> StochasticMap:
    """A landmark 2 m ahead whose face looks back at the robot (φ = π), seen five times."""
    m = StochasticMap(sim.NOISE)
    for k in range(5):
        m.update([Observation("A", 2.0, 0.0, R, k, facing_rad=0.0, facing_var_rad2=FACING_VAR)])
    return m


def test_a_face_seen_from_behind_is_refused_and_counted() -> None:
    m = mapped_facing_ahead()
    mean, cov = m.landmark_state("A")
    assert mean[2] == pytest.approx(-math.pi) and cov[2, 2] < FACING_VAR
    m.predict(OdometryDelta(5, 4.0, 0.0, math.pi, 10.0))  # drive past it and turn round
    x_before, P_before = m.x.copy(), m.P.copy()
    # 2 m ahead again, its range and bearing as mapped, but a face towards the robot: the mapped
    # face points away, so this is the back of the landmark or another one.
    m.update([Observation("A", 2.0, 0.0, R, 6, facing_rad=0.0, facing_var_rad2=FACING_VAR)])
    np.testing.assert_array_equal(m.x, x_before)
    np.testing.assert_array_equal(m.P, P_before)
    h = m.health()
    assert (h.rejected, h.back_facing, h.rejected_by_landmark) == (1, 1, {"A": 1})
    assert h.as_dict()["back_facing"] == 1
    # Without a facing the same sighting is applied: the refusal was the facing's.
    m.update([Observation("A", 2.0, 0.0, R, 7)])
    assert m.health().updates == h.updates + 1


def test_a_facing_beyond_its_gate_from_the_front_is_refused_but_not_as_back_facing() -> None:
    m = mapped_facing_ahead()
    x_before = m.x.copy()
    m.update([Observation("A", 2.0, 0.0, R, 6, facing_rad=math.radians(40.0), facing_var_rad2=FACING_VAR)])
    np.testing.assert_array_equal(m.x, x_before)
    assert (m.health().rejected, m.health().back_facing) == (1, 0)
    m.update([Observation("A", 2.0, 0.0, R, 7, facing_rad=math.radians(2.0), facing_var_rad2=FACING_VAR)])
    assert m.health().facing_updates == 5


def test_a_facing_joins_a_landmark_mapped_without_one_and_is_exported() -> None:
    m = StochasticMap(sim.NOISE)
    m.update([Observation("A", 2.0, 0.0, R, 0), Observation("B", 2.0, 1.0, R, 0)])
    assert m.x.size == 7
    _, position_cov = m.landmark_state("A")
    m.update([Observation("A", 2.0, 0.0, R, 1, facing_rad=0.3, facing_var_rad2=FACING_VAR)])
    assert m.x.size == 8
    mean, cov = m.landmark_state("A")
    # the range and bearing applied first moved the position; the facing is added at that position
    assert np.all(np.diag(cov)[:2] < np.diag(position_cov))
    assert mean[2] == pytest.approx(wrap_angle(math.atan2(mean[1], mean[0]) + math.pi + 0.3))
    assert cov[2, 2] > FACING_VAR
    out = m.landmark_map()
    assert out.has_facing.tolist() == [True, False]
    assert out.facing_rad[0] == pytest.approx(mean[2]) and out.facing_var_rad2[0] == cov[2, 2]
    assert math.isnan(out.facing_rad[1]) and math.isnan(out.facing_var_rad2[1])


@pytest.mark.parametrize("facing, var", [(0.1, math.nan), (math.nan, 0.1), (0.1, 0.0), (0.1, -1.0),
                                         (math.inf, 0.1), (0.1, math.inf)])
def test_an_invalid_facing_is_counted_and_the_sighting_skipped(facing: float, var: float) -> None:
    m = StochasticMap(sim.NOISE)
    m.update([Observation("A", 2.0, 0.0, R, 0, facing_rad=facing, facing_var_rad2=var),
              Observation("B", 2.0, 0.0, R, 0, class_id="C", facing_rad=facing, facing_var_rad2=var)])
    assert m.landmark_ids == ()
    assert m.health().invalid == 2


def test_ambiguous_observations_with_facings_are_associated_and_carry_them() -> None:
    m = StochasticMap(sim.NOISE)
    frame = [Observation("C#?", 2.0, 0.5, R, 0, class_id="C", facing_rad=0.1, facing_var_rad2=FACING_VAR),
             Observation("C#?", 2.0, -0.5, R, 0, class_id="C", facing_rad=-0.1, facing_var_rad2=FACING_VAR)]
    assert m.update(frame) == ("C#1", "C#2")
    assert m.update(frame[::-1]) == ("C#2", "C#1")
    h = m.health()
    assert (h.updates, h.facing_updates, h.rejected) == (2, 2, 0)
    assert m.landmark_map().has_facing.all()
