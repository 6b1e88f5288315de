"""Sightings whose error follows the viewpoint (a Gauss–Markov error per landmark): the plain filter,
which takes them as independent, is inconsistent; the map that estimates the error is not."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agent.method.consistency import nis_band
from agent.method.stochastic_map import ColouredSightingError, MappingParams, StochasticMap
from agent.models.angles import wrap_angle
from agent.offline import mrclam
from agent.types import Observation
from tests import mapping_sim as sim
from tests.dense_ekf import DenseEKF

WHITE = np.diag([0.01**2, 0.003**2])
COLOURED = ColouredSightingError(range_rel=0.04, bearing_rad=0.015, range_length_m=1.0, bearing_length_m=1.0)
MONITOR_ONLY = MappingParams(adapt_noise=False, max_inflation=0.0)


def _coloured_run(seed: int) -> tuple[list[sim.Step], np.ndarray]:
    """A simulated run whose sightings carry COLOURED on top of WHITE, propagated over the viewpoint."""
    rng = np.random.default_rng(seed)
    lm = sim.landmarks(rng)
    steps = sim.run(rng, lm, steps=300, cov_rb=WHITE)
    error: dict[str, np.ndarray] = {}
    view: dict[str, np.ndarray] = {}
    sd = np.array([COLOURED.range_rel, COLOURED.bearing_rad])
    for step in steps:
        x, y, th = step.true_pose
        c, s = math.cos(th), math.sin(th)
        noisy = []
        for obs in step.observations:
            lx, ly = lm[int(obs.landmark_id[1:])]
            here = np.array([c * (lx - x) + s * (ly - y), -s * (lx - x) + c * (ly - y)])
            if obs.landmark_id not in error:
                error[obs.landmark_id] = sd * rng.standard_normal(2)
            else:
                phi = np.exp(-float(np.hypot(*(here - view[obs.landmark_id]))) / COLOURED.lengths_m)
                fresh = sd * np.sqrt(1 - phi**2) * rng.standard_normal(2)
                error[obs.landmark_id] = phi * error[obs.landmark_id] + fresh
            view[obs.landmark_id] = here
            e = error[obs.landmark_id]
            r_true = math.hypot(*here)
            noisy.append(Observation(obs.landmark_id, obs.range_m + r_true * e[0], obs.bearing_rad + e[1],
                                     obs.cov_rb, obs.stamp_us))
        step.observations = noisy
    return steps, lm


def _consistency(coloured: ColouredSightingError | None, runs: int = 12) -> tuple[float, float]:
    """Mean NIS over all innovations and mean landmark NEES at the end, over seeded runs."""
    nis, nees = [], []
    for seed in range(runs):
        steps, lm = _coloured_run(seed)
        smap = StochasticMap(sim.NOISE, MONITOR_ONLY, coloured)
        for step in steps:
            smap.predict(step.delta)
            if coloured is None:  # the plain filter: the whole error taken as white, at each range
                step = sim.Step(step.delta, [Observation(o.landmark_id, o.range_m, o.bearing_rad,
                                                         WHITE + np.diag([(COLOURED.range_rel * o.range_m) ** 2,
                                                                          COLOURED.bearing_rad**2]), o.stamp_us)
                                             for o in step.observations], step.true_pose)
            smap.update(step.observations)
        h = smap.health()
        nis.append(h.consistency.nis_mean)
        out = smap.landmark_map()
        for k, lid in enumerate(out.ids):
            e = out.means_m[k] - lm[int(lid[1:])]
            nees.append(float(e @ np.linalg.solve(out.covs_m2[k], e)))
    return float(np.mean(nis)), float(np.mean(nees))


def test_the_plain_filter_is_inconsistent_on_coloured_sightings_and_the_coloured_model_is_not():
    low, high = nis_band(12 * 100)  # the band of the mean of 12 windows of 100
    nis_plain, nees_plain = _consistency(None)
    assert nis_plain < low  # innovations far smaller than S says: the error went into the landmarks
    assert nees_plain > 4.0  # ... whose covariances are then too small (NEES of a 2-D estimate: 2)
    nis, nees = _consistency(COLOURED)
    assert low <= nis <= high
    assert 1.0 <= nees <= 3.5  # the EKF linearisation leaves ~1.5× (measured 2.98); the plain filter 6×


def test_a_white_sensor_keeps_the_map_of_two_states_per_landmark():
    steps, _ = _coloured_run(0)
    plain, also_plain = StochasticMap(sim.NOISE), StochasticMap(sim.NOISE, None, None)
    for step in steps[:60]:
        for m in (plain, also_plain):
            m.predict(step.delta)
            m.update(step.observations)
    assert plain.P.shape[0] == 3 + 2 * len(plain.landmark_ids)
    np.testing.assert_array_equal(plain.P, also_plain.P)
    coloured = StochasticMap(sim.NOISE, None, COLOURED)
    coloured.predict(steps[0].delta)
    coloured.update(steps[0].observations)
    assert coloured.P.shape[0] == 3 + 4 * len(coloured.landmark_ids)


def test_exactly_repeated_readings_are_counted_and_not_used():
    log = mrclam.MeasurementLog(np.array([0.0, 0.25, 0.5, 0.75]), np.array([6, 6, 7, 6]),
                                np.array([1.0, 1.0, 2.0, 1.1]), np.array([0.1, 0.1, 0.2, 0.1]))
    assert mrclam.repeated_readings(log).tolist() == [False, True, False, False]


class DenseColouredEKF(DenseEKF):
    """The coloured map written as a textbook EKF: 4 states per landmark (lx, ly, c_rel, c_b), full
    Jacobians, dense products, Joseph-form update; each landmark's error carried to the current
    viewpoint (c ← Φ c + w) just before it is used, as the map does."""

    def __init__(self, relinearisations: int):
        super().__init__(relinearisations)
        self.view: dict[str, np.ndarray] = {}

    def _in_robot_frame(self, j: int) -> np.ndarray:
        c, s = math.cos(self.x[2]), math.sin(self.x[2])
        dx, dy = self.x[j] - self.x[0], self.x[j + 1] - self.x[1]
        return np.array([c * dx + s * dy, -s * dx + c * dy])

    def prepare(self, landmark_id: str) -> None:
        j = self.slots[landmark_id]
        view = self._in_robot_frame(j)
        d_m = float(np.hypot(*(view - self.view[landmark_id])))
        self.view[landmark_id] = view
        A = np.eye(self.x.size)
        A[j + 2 : j + 4, j + 2 : j + 4] = np.diag(np.exp(-d_m / COLOURED.lengths_m))
        Q = np.zeros_like(self.P)
        Q[j + 2 : j + 4, j + 2 : j + 4] = COLOURED.cov - A[j + 2 : j + 4, j + 2 : j + 4] @ COLOURED.cov @ A[
            j + 2 : j + 4, j + 2 : j + 4]
        self.x = A @ self.x
        self.P = A @ self.P @ A.T + Q

    def h(self, x: np.ndarray, j: int) -> tuple[np.ndarray, np.ndarray]:
        dx, dy = x[j] - x[0], x[j + 1] - x[1]
        q = dx * dx + dy * dy
        r = math.sqrt(q)
        g = 1.0 + x[j + 2]
        H = np.zeros((2, x.size))
        H[:, :3] = [[-g * dx / r, -g * dy / r, 0], [dy / q, -dx / q, -1]]
        H[:, j : j + 4] = [[g * dx / r, g * dy / r, r, 0], [-dy / q, dx / q, 0, 1]]
        return np.array([r * g, wrap_angle(math.atan2(dy, dx) - x[2] + x[j + 3])]), H

    def add(self, obs: Observation) -> None:
        """The landmark from z = (r (1 + c_rel), b + c_b) + white noise with a fresh, stationary c."""
        N = self.x.size
        r, a = obs.range_m, self.x[2] + obs.bearing_rad
        Gz = np.array([[math.cos(a), -r * math.sin(a)], [math.sin(a), r * math.cos(a)]])
        J = np.zeros((N + 4, N + 2 + 2))  # over (old state, white noise, c)
        J[:N, :N] = np.eye(N)
        J[N : N + 2, :3] = [[1, 0, -r * math.sin(a)], [0, 1, r * math.cos(a)]]
        J[N : N + 2, N : N + 2] = Gz
        J[N : N + 2, N + 2 :] = -Gz @ np.diag([r, 1.0])
        J[N + 2 :, N + 2 :] = np.eye(2)
        inputs = np.zeros((N + 4, N + 4))
        inputs[:N, :N], inputs[N : N + 2, N : N + 2], inputs[N + 2 :, N + 2 :] = self.P, obs.cov_rb, COLOURED.cov
        self.x = np.concatenate([self.x, [self.x[0] + r * math.cos(a), self.x[1] + r * math.sin(a), 0.0, 0.0]])
        self.P = J @ inputs @ J.T
        self.slots[obs.landmark_id] = N
        self.view[obs.landmark_id] = self._in_robot_frame(N)


@pytest.mark.parametrize("relinearisations", [0, 1, 2])
def test_the_coloured_map_equals_a_dense_textbook_ekf_of_the_augmented_state(relinearisations: int) -> None:
    steps, _ = _coloured_run(relinearisations)
    params = MappingParams(relinearisations=relinearisations, initial_landmarks=1, adapt_noise=False,
                           max_inflation=0.0, relinearisation_tolerance=0.0)
    sparse, dense = StochasticMap(sim.NOISE, params, COLOURED), DenseColouredEKF(relinearisations)
    for step in steps[:80]:
        sparse.predict(step.delta)
        dense.predict(step.delta)
        sparse.update(step.observations)
        for obs in step.observations:
            dense.update(obs, params.gate_chi2)
    order = np.concatenate([[0, 1, 2], *[dense.slots[k] + np.arange(4) for k in sparse.landmark_ids]])
    assert len(sparse.landmark_ids) == len(dense.slots) >= 4 and sparse.health().updates > 100
    np.testing.assert_allclose(sparse.x, dense.x[order], rtol=0, atol=1e-9)
    np.testing.assert_allclose(sparse.P, dense.P[np.ix_(order, order)], rtol=0, atol=1e-9)
