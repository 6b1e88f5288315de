"""Sightings whose error follows the viewpoint (a Gauss–Markov error per landmark): the plain filter,
which takes them as independent, is inconsistent; the map that estimates the error is not."""

from __future__ import annotations

import math

import numpy as np

from agent.method.consistency import nis_band
from agent.method.stochastic_map import ColouredSightingError, MappingParams, StochasticMap
from agent.offline import mrclam
from agent.types import Observation
from tests import mapping_sim as sim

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
