"""The stochastic map against a dense textbook EKF, and its bookkeeping (gate, growth, export)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.method.stochastic_map import MappingParams, StochasticMap
from agent.runtime.settings import load_mapping_params
from agent.types import Observation, OdometryDelta
from tests import mapping_sim as sim
from tests.dense_ekf import DenseEKF


@pytest.mark.parametrize("relinearisations", [0, 1, 3])
def test_sparse_filter_equals_dense_textbook_ekf(relinearisations: int) -> None:
    rng = np.random.default_rng(7 + relinearisations)
    lm = sim.landmarks(rng, 6)
    # initial_landmarks=1 forces growth; the textbook filter has neither adaptation nor inflation.
    params = MappingParams(relinearisations=relinearisations, initial_landmarks=1, adapt_noise=False,
                           max_inflation=0.0, relinearisation_tolerance=0.0)
    sparse, dense = StochasticMap(sim.NOISE, params), DenseEKF(relinearisations)
    for step in sim.run(rng, lm, steps=60):
        sparse.predict(step.delta)
        dense.predict(step.delta)
        sparse.update(step.observations)
        for obs in step.observations:
            dense.update(obs, params.gate_chi2)
    order = np.concatenate([[0, 1, 2], *[[dense.slots[k], dense.slots[k] + 1] for k in sparse.landmark_ids]])
    assert len(sparse.landmark_ids) == len(dense.slots) >= 4
    np.testing.assert_allclose(sparse.x, dense.x[order], rtol=0, atol=1e-9)
    np.testing.assert_allclose(sparse.P, dense.P[np.ix_(order, order)], rtol=0, atol=1e-9)


@pytest.mark.parametrize("relinearisations", [1, 3])
def test_iterations_stop_early_only_where_the_next_would_move_the_estimate_by_under_the_tolerance(
        relinearisations: int) -> None:
    """The early stop against every iteration: the estimate moves by at most a few hundredths of a σ
    of the landmark, and the first sightings (large steps) still iterate as before."""
    import agent.method.stochastic_map as stochastic_map

    stops = []
    linear_enough = stochastic_map._linear_enough

    def counted(*args):  # type: ignore[no-untyped-def]
        stops.append(linear_enough(*args))
        return stops[-1]

    rng_seed, base = 17 + relinearisations, MappingParams(relinearisations=relinearisations)
    every = sim.mapped(rng_seed, 6, 80, dataclasses.replace(base, relinearisation_tolerance=0.0))
    stochastic_map._linear_enough = counted
    try:
        early = sim.mapped(rng_seed, 6, 80, base)
    finally:
        stochastic_map._linear_enough = linear_enough
    assert 0 < sum(stops) < len(stops)  # some steps are final at once, some iterate
    assert early.landmark_ids == every.landmark_ids
    sigma = np.sqrt(np.diag(every.P))
    assert np.max(np.abs(early.x - every.x) / sigma) <= 0.05
    np.testing.assert_allclose(early.P, every.P, rtol=0.02, atol=1e-9)  # measured: 0.9 % and 1.2 %


@pytest.mark.parametrize("block_elements", [1, 7])
def test_covariance_update_in_blocks_smaller_than_a_row_is_the_same(monkeypatch, block_elements: int) -> None:
    """A map whose state outgrows one block row (32 768 states and more) still updates, a row per block."""
    import agent.method.stochastic_map as stochastic_map

    whole = sim.mapped(11, 6, 40, MappingParams(initial_landmarks=1))
    monkeypatch.setattr(stochastic_map, "_BLOCK_ELEMENTS", block_elements)
    blocked = sim.mapped(11, 6, 40, MappingParams(initial_landmarks=1))
    assert len(blocked.landmark_ids) >= 4
    np.testing.assert_allclose(blocked.P, whole.P, rtol=0, atol=1e-12)
    np.testing.assert_allclose(blocked.x, whole.x, rtol=0, atol=1e-12)


def test_gate_counts_and_never_applies_an_outlier() -> None:
    m = StochasticMap(sim.NOISE)
    R = sim.COV_RB
    m.update([Observation("A", 2.0, 0.0, R, 0)])
    for k in range(5):
        m.update([Observation("A", 2.0 + 0.01 * (k % 2), 0.0, R, k)])
    x_before, P_before = m.x.copy(), m.P.copy()
    m.update([Observation("A", 3.0, 0.0, R, 9)])  # 1 m off with σ_r = 5 cm
    np.testing.assert_array_equal(m.x, x_before)
    np.testing.assert_array_equal(m.P, P_before)
    h = m.health()
    assert (h.landmarks, h.updates, h.rejected) == (1, 5, 1)
    assert h.rejected_by_landmark == {"A": 1}
    assert h.rejection_rate == pytest.approx(1 / 6)


def test_new_params_move_the_gate() -> None:
    """Parameters set on a running map (a reloaded configuration) gate the next observation as a
    map made with them does: the χ² gate follows the new gate_probability."""
    R = sim.COV_RB
    strict = MappingParams(gate_probability=0.9, max_inflation=0.0)
    reloaded, fresh = StochasticMap(sim.NOISE), StochasticMap(sim.NOISE, strict)
    reloaded.params = strict
    for m in (reloaded, fresh):
        for k in range(6):
            m.update([Observation("A", 2.0 + 0.01 * (k % 2), 0.0, R, k)])
        m.update([Observation("A", 2.15, 0.0, R, 9)])  # about 2.7 σ: beyond the 90 % gate, within 99.9 %
        assert (m.health().updates, m.health().rejected) == (5, 1)
    np.testing.assert_array_equal(reloaded.P, fresh.P)


def test_new_monitor_settings_on_a_running_map_start_the_monitor_afresh() -> None:
    """A reloaded window or adaptation setting is the monitor's from the next step (a fresh one, as a
    map made with it has); other new parameters leave the monitor's estimate as it was."""
    m = sim.mapped(5, 6, 30)
    seen = m.consistency().nis_samples
    assert seen > 20
    m.params = MappingParams(relinearisations=0)  # not a monitor setting: the estimate stays
    assert m.consistency().nis_samples == seen
    m.params = MappingParams(nis_window=20, adapt_noise=False)
    c = m.consistency()
    assert (c.nis_samples, c.noise_scale, c.state) == (0, 1.0, "warming-up")
    assert c.nis_high - c.nis_low > 1.0  # the band of a 20-innovation window (100: about 0.8 wide)


def test_invalid_observations_and_odometry_are_counted_and_skipped() -> None:
    m = StochasticMap(sim.NOISE)
    R = sim.COV_RB
    m.update([Observation("A", float("nan"), 0.0, R, 0), Observation("B", -1.0, 0.0, R, 0),
              Observation("C", 1.0, 0.0, np.array([[1.0, 0.0], [0.0, -1.0]]), 0)])
    m.predict(OdometryDelta(1, float("inf"), 0.0, 0.0, 0.1))
    m.predict(OdometryDelta(2, 1e6, 0.0, 0.0, 0.1))
    m.update([Observation("D", 1e6, 0.0, R, 0)])
    h = m.health()
    assert (h.landmarks, h.invalid) == (0, 6)
    assert m.robot_pose() == (0.0, 0.0, 0.0)


def test_new_landmark_is_correlated_with_the_robot() -> None:
    m = StochasticMap(sim.NOISE)
    for _ in range(10):
        m.predict(OdometryDelta(0, 0.1, 0.0, 0.05, 0.1))
    m.update([Observation("A", 2.0, 0.5, sim.COV_RB, 0)])
    x, y, th = m.robot_pose()
    np.testing.assert_allclose(m.x[3:5], [x + 2 * math.cos(th + 0.5), y + 2 * math.sin(th + 0.5)], atol=1e-12)
    cross = m.P[3:5, :3]
    assert np.abs(cross).max() > 1e-4  # robot uncertainty carries into the landmark
    assert np.linalg.eigvalsh(m.P).min() > -1e-12


def test_landmark_map_exports_means_and_symmetric_pd_marginals() -> None:
    m = sim.mapped(3, 8, 80)
    out = m.landmark_map("sim", {"robot": "test"})
    assert out.name == "sim" and out.metadata["robot"] == "test"
    assert out.ids == m.landmark_ids
    for k in range(len(out)):
        j = 3 + 2 * k
        np.testing.assert_array_equal(out.means_m[k], m.x[j:j + 2])
        np.testing.assert_allclose(out.covs_m2[k], m.P[j:j + 2, j:j + 2], atol=1e-15)
        assert np.linalg.eigvalsh(out.covs_m2[k]).min() > 0
    m.reset()
    assert len(m.landmark_map()) == 0 and m.health().updates == 0


def test_mapping_params_load_from_yaml(tmp_path) -> None:
    assert load_mapping_params(tmp_path / "absent.yaml") == MappingParams()
    p = tmp_path / "agent.yaml"
    p.write_text("mapping:\n  relinearisations: 2\n  gate_probability: 0.99\n")
    params = load_mapping_params(p)
    assert (params.relinearisations, params.gate_probability) == (2, 0.99)
    assert params.gate_chi2 == pytest.approx(9.2103, abs=1e-4)  # χ²(2) 99 % quantile
    p.write_text("mapping:\n  relinearisation: 2\n")
    with pytest.raises(Exception, match=r"mapping\.relinearisation"):
        load_mapping_params(p)
    # Every key configs/README.md documents is read.
    p.write_text("mapping:\n  nis_window: 50\n  adapt_noise: false\n  noise_scale_limits: [0.25, 4]\n"
                 "  max_inflation: 3\n")
    params = load_mapping_params(p)
    assert (params.nis_window, params.adapt_noise, params.noise_scale_limits, params.max_inflation) == (
        50, False, (0.25, 4.0), 3.0)
    p.write_text("mapping:\n  noise_scale_limits: [2, 4]\n")
    with pytest.raises(Exception, match=r"mapping\.noise_scale_limits"):
        load_mapping_params(p)


def test_observation_of_a_landmark_under_the_robot_is_refused() -> None:
    m = StochasticMap(sim.NOISE)
    m.update([Observation("A", 1.0, 0.0, sim.COV_RB, 0)])
    m.predict(OdometryDelta(1, 1.0, 0.0, 0.0, 1.0))  # drive onto the landmark's estimate
    x, P = m.x.copy(), m.P.copy()
    m.update([Observation("A", 0.5, 0.0, sim.COV_RB, 1)])
    np.testing.assert_array_equal(m.x, x)
    np.testing.assert_array_equal(m.P, P)
    assert m.health().invalid == 1


floats = st.floats(allow_nan=True, allow_infinity=True, width=64)
ops = st.one_of(
    st.tuples(st.just("odo"), st.floats(-0.3, 0.3) | floats, st.floats(-0.1, 0.1), st.floats(-0.5, 0.5)),
    st.tuples(st.sampled_from("ABCD"), st.floats(-1.0, 6.0) | floats, st.floats(-4.0, 4.0),
              st.floats(1e-4, 0.5)),
)


@settings(max_examples=150, derandomize=True, deadline=None)
@given(st.lists(ops, max_size=40))
def test_any_input_sequence_keeps_the_state_finite_and_counted(sequence) -> None:
    m = StochasticMap(sim.NOISE, MappingParams(initial_landmarks=1))
    seen = 0
    for op in sequence:
        if op[0] == "odo":
            m.predict(OdometryDelta(0, op[1], op[2], op[3], 0.1))
        else:
            m.update([Observation(op[0], op[1], op[2], np.diag([op[3] ** 2, 0.01]), 0)])
            seen += 1
    h = m.health()
    assert np.all(np.isfinite(m.x)) and np.all(np.isfinite(m.P))
    np.testing.assert_allclose(m.P, m.P.T, rtol=0, atol=1e-12 * max(1.0, np.abs(m.P).max()))
    bad_odometry = sum(1 for op in sequence if op[0] == "odo" and not abs(op[1]) <= 100.0)
    assert h.landmarks + h.updates + h.rejected + h.invalid == seen + bad_odometry
