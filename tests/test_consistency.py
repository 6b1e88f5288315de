"""The consistency monitor and the two mechanisms that keep the stochastic map consistent."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from agent.method.consistency import NoiseAdaptation, chi2_quantile, nis_band
from agent.method.stochastic_map import MappingParams, StochasticMap
from agent.types import Observation, OdometryDelta
from tests import mapping_sim as sim


@pytest.mark.parametrize(("dof", "z", "table"), [(200, 1.959964, 241.058), (200, -1.959964, 162.728),
                                                 (20, 1.959964, 34.170), (300, -1.959964, 253.912)])
def test_chi2_quantiles_match_the_tables(dof, z, table):
    assert chi2_quantile(dof, z) == pytest.approx(table, rel=5e-3)


def _feed(monitor: NoiseAdaptation, q_true: float, n: int, rng: np.random.Generator) -> None:
    """Innovations of a filter whose pose part q (whitened: r = 1 of measurement noise, q = 1 of
    modelled pose) is really q_true: ν ~ N(0, (r + q_true) I), S(λ) = (r + λ q) I."""
    for _ in range(n):
        nu = rng.normal(scale=math.sqrt(1.0 + q_true), size=2)
        s = 1.0 + monitor.noise_scale
        monitor.add(float(nu @ nu / s), pose_share=2.0 * monitor.noise_scale / s, gated=False)


def test_the_scale_settles_where_the_innovations_are_consistent():
    rng = np.random.default_rng(3)
    for q_true in (1.0, 4.0):
        monitor = NoiseAdaptation(100, (0.25, 16.0), cap=13.8)
        _feed(monitor, q_true, 5000, rng)
        report = monitor.report()
        assert report.noise_scale == pytest.approx(q_true, rel=0.35), report
        assert report.state == "consistent" and 0.8 <= report.in_band_share <= 1.0
    low, high = nis_band(100)
    assert low < 2.0 < high


def test_an_overconfident_stream_is_named_and_a_frozen_monitor_only_watches():
    rng = np.random.default_rng(4)
    frozen = NoiseAdaptation(100, (0.25, 16.0), cap=13.8, adapt=False)
    _feed(frozen, 4.0, 300, rng)
    report = frozen.report()
    assert report.state == "overconfident" and report.noise_scale == 1.0 and report.nis_mean > 3.0


def _anees(noise_factor: float, params: MappingParams, runs: int = 40, steps: int = 120) -> float:
    """Mean robot-pose NEES over runs and the second half of each run, true odometry noise
    `noise_factor` times the model's σ."""
    true_noise = sim.NOISE.__class__(**{k: v * noise_factor for k, v in vars(sim.NOISE).items()})
    nees = []
    for run in range(runs):
        rng = np.random.default_rng(500 + run)
        m = StochasticMap(sim.NOISE, params)
        for k, step in enumerate(sim.run(rng, sim.landmarks(rng), steps=steps, noise=true_noise)):
            m.predict(step.delta)
            m.update(step.observations)
            if k >= steps // 2:
                e = step.true_pose - m.x[:3]
                e[2] = math.remainder(e[2], 2 * math.pi)
                nees.append(e @ np.linalg.solve(m.P[:3, :3], e))
    return float(np.mean(nees))


def test_odometry_three_times_noisier_than_modelled_is_largely_caught():
    """True odometry σ three times the model's, a lap and a half (the loop closes): the textbook
    filter claims a pose error five times smaller than it is; the adaptive one far less so. (The
    absolute pose is seen only through loop closures: the innovations of a SLAM filter show the
    drift slowly, so the adaptation does not reach the true scale of 9 within the run.)"""
    plain = _anees(3.0, MappingParams(adapt_noise=False, max_inflation=0.0), runs=8, steps=320)
    adaptive = _anees(3.0, MappingParams(), runs=8, steps=320)
    assert plain > 3 * 4.5 and adaptive < 0.65 * plain
    assert _anees(1.0, MappingParams(), runs=8, steps=320) < 3 * 1.5  # a right model stays right


def test_a_drift_beyond_the_gate_is_absorbed_not_rejected():
    """The robot drove 2 m unseen and slid 0.35 m more than odometry says: the textbook gate
    refuses the landmark it sees again; inflating the pose first lets it correct the pose."""
    R = sim.COV_RB
    out = {}
    for name, params in (("plain", MappingParams(max_inflation=0.0)), ("inflate", MappingParams())):
        m = StochasticMap(sim.NOISE, params)
        m.update([Observation("A", 3.0, 0.0, R, 0)])
        for k in range(200):
            m.predict(OdometryDelta(k, 0.01, 0.0, 0.0, 0.05))
        m.update([Observation("A", 3.0 - 2.0 - 0.35, 0.0, R, 200)])
        out[name] = (m.robot_pose()[0], m.health())
    assert out["plain"][1].rejected == 1 and out["plain"][0] == pytest.approx(2.0, abs=1e-9)
    assert out["inflate"][1].rejected == 0 and out["inflate"][1].inflated == 1
    assert out["inflate"][0] > 2.15  # most of the way to the true 2.35 m
    assert np.linalg.eigvalsh(StochasticMap(sim.NOISE).P).min() >= 0.0


def test_the_monitor_is_published_in_the_health():
    m = StochasticMap(sim.NOISE, replace(MappingParams(), nis_window=5))
    R = sim.COV_RB
    m.update([Observation("A", 2.0, 0.0, R, 0)])
    for k in range(6):
        m.update([Observation("A", 2.0, 0.0, R, k)])
    c = m.health().consistency
    assert c.nis_samples == 6 and c.state in ("conservative", "consistent") and c.gated_share == 0.0
    assert set(c.as_dict()) == {"nis_mean", "nis_band", "nis_samples", "in_band_share", "gated_share",
                                "noise_scale", "state"}
