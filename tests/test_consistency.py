"""The consistency monitor and the two mechanisms that keep the stochastic map consistent."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from agent.config_files import Section
from agent.method.consistency import NoiseAdaptation, chi2_quantile, nis_band
from agent.method.stochastic_map import MappingParams, StochasticMap
from agent.runtime.settings import mapping_params_from
from agent.types import Observation, OdometryDelta
from tests import mapping_sim as sim


@pytest.mark.parametrize(("dof", "z", "table"), [(200, 1.959964, 241.058), (200, -1.959964, 162.728),
                                                 (20, 1.959964, 34.170), (300, -1.959964, 253.912)])
def test_chi2_quantiles_match_the_tables(dof, z, table):
    assert chi2_quantile(dof, z) == pytest.approx(table, rel=5e-3)


def _feed(monitor: NoiseAdaptation, q_true: float, n: int, rng: np.random.Generator, r_true: float = 1.0,
          mixed: bool = False) -> None:
    """Innovations of a filter whose fresh process noise Q_dir and sighting noise R_dir are really
    q_true and r_true times what it models: ν ~ N(0, q_true Q_dir + r_true R_dir), S = λ_Q Q_dir +
    λ_R R_dir. Q_dir = I and R_dir = I (the two cannot be told apart), or with `mixed` a process
    part mostly in bearing and a sighting part mostly in range, in proportions that vary."""
    for _ in range(n):
        if mixed:
            a = rng.uniform(0.2, 3.0)
            q_dir, r_dir = np.diag([0.1 * a, a]), np.diag([1.0, 0.2])
        else:
            q_dir, r_dir = np.eye(2), np.eye(2)
        nu = rng.multivariate_normal(np.zeros(2), q_true * q_dir + r_true * r_dir)
        S = monitor.noise_scale * q_dir + monitor.sighting_scale * r_dir
        C_inv = np.linalg.inv(np.linalg.cholesky(S))
        w = C_inv @ nu
        mq, mr = (C_inv @ (scale * d) @ C_inv.T for scale, d in ((monitor.noise_scale, q_dir),
                                                                  (monitor.sighting_scale, r_dir)))
        monitor.add((float(w[0]), float(w[1])), (mq[0, 0], mq[0, 1], mq[1, 1]), (mr[0, 0], mr[0, 1], mr[1, 1]),
                    gated=False)


def test_the_scale_settles_where_the_innovations_are_consistent():
    rng = np.random.default_rng(3)
    for q_true in (1.0, 4.0):
        monitor = NoiseAdaptation(100, (0.25, 16.0), cap=13.8)
        _feed(monitor, q_true, 5000, rng)
        report = monitor.report()
        # One direction for both: the process scale alone moves (the sighting scale is frozen).
        assert report.noise_scale == pytest.approx(q_true, rel=0.35), report
        assert report.sighting_scale == 1.0
        assert report.state == "consistent" and 0.8 <= report.in_band_share <= 1.0
    low, high = nis_band(100)
    assert low < 2.0 < high


def test_process_and_sighting_scales_are_told_apart_by_where_the_innovations_fall():
    """Odometry 4× worse than modelled (variance) and a sensor half as noisy: both scales found."""
    rng = np.random.default_rng(5)
    monitor = NoiseAdaptation(100, (0.5, 16.0), cap=13.8, sighting_limits=(0.25, 4.0))
    _feed(monitor, 4.0, 6000, rng, r_true=0.5, mixed=True)
    report = monitor.report()
    assert report.noise_scale == pytest.approx(4.0, rel=0.3), report
    assert report.sighting_scale == pytest.approx(0.5, rel=0.3), report
    assert report.in_band_share > 0.8, report


def test_a_short_memory_follows_a_noise_level_that_changes_within_the_monitors_window():
    """The odometry turns 4× worse (variance) after a long consistent stretch: a memory of 10
    innovations has the scale near 4 within 40 innovations, a memory of the whole window (100,
    the monitor's) is still far below; the monitor's window and band are the same for both."""
    scales = {}
    for memory in (10, None):
        rng = np.random.default_rng(8)
        monitor = NoiseAdaptation(100, (0.25, 16.0), cap=13.8, memory=memory)
        _feed(monitor, 1.0, 1000, rng)
        _feed(monitor, 4.0, 40, rng)
        scales[memory] = monitor.noise_scale
        assert (monitor.report().nis_low, monitor.report().nis_high) == nis_band(100)
    assert scales[10] > 2.5 and scales[None] < 2.0, scales


def test_the_adaptation_memory_is_a_mapping_setting():
    params = mapping_params_from(Section({"adaptation_window": 10}, "agent.yaml", "mapping"))
    monitor = StochasticMap(sim.NOISE, params)._monitor
    assert (monitor.memory, monitor.window) == (10, params.nis_window)
    assert StochasticMap(sim.NOISE, MappingParams(adaptation_window=0))._monitor.memory == params.nis_window


def test_an_overconfident_stream_is_named_and_a_frozen_monitor_only_watches():
    rng = np.random.default_rng(4)
    frozen = NoiseAdaptation(100, (0.25, 16.0), cap=13.8, adapt=False)
    _feed(frozen, 4.0, 300, rng)
    report = frozen.report()
    assert report.state == "overconfident" and report.noise_scale == 1.0 and report.nis_mean > 3.0


def test_scale_limits_must_hold_one():
    with pytest.raises(ValueError, match="scale limits"):
        NoiseAdaptation(100, (2.0, 16.0), cap=13.8)
    with pytest.raises(ValueError, match="memory"):
        NoiseAdaptation(100, (0.5, 16.0), cap=13.8, memory=0)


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
                                "noise_scale", "sighting_noise_scale", "state"}


def test_an_emulated_visit_with_odometry_four_times_noisier_than_modelled_gets_the_scale_it_needs(tmp_path):
    """The AIBO places, odometry σ 4× the profile's (variance 16×), the agent's whole loop on the
    emulator: the process-noise scale climbs most of the way to 16 and the window ends near its
    band. Weighing the innovations by the pose's whole map-frame covariance (most of which the
    landmarks' cross-covariances cancel in S) left the scale near 3 and the NIS near 4."""
    from agent.commands.simulated_run import visit
    from agent.models.robot_profile import load_robot_profile
    from agent.offline.evaluation import suite_worlds
    from agent.runtime.envdb import EnvDatabase
    from agent.runtime.settings import load_agent_config
    from drivers.emulator.odometry_faults import OdometryFaults
    from drivers.emulator.scenario import EmulatorConfig

    emulator = EmulatorConfig(odometry_faults=OdometryFaults(noise_scale=4.0))
    scales, nis = [], []
    for world in suite_worlds("paper-aibo"):
        with EnvDatabase(tmp_path / f"{world.name}.db") as db:
            result = visit(world, load_robot_profile(world.robot), load_agent_config(None), db, 0, 150.0,
                           emulator, stop_after_finish_s=2.0)
        assert result.map_health is not None
        scales.append(result.map_health.consistency.noise_scale)
        nis.append(result.map_health.consistency.nis_mean)
    assert float(np.median(scales)) > 8.0, scales
    assert float(np.median(nis)) < nis_band(100)[1], nis


SLIP_A, SLIP_B = np.array([3.0, 0.0]), np.array([1.0, 2.5])  # the landmarks of the slip below (m)


def _slip_then_new_landmark(params: MappingParams, facing_var_rad2: float = math.nan
                            ) -> tuple[StochasticMap, dict[str, np.ndarray]]:
    """The robot maps A from its start, slips 12° that odometry does not report, drives 1 m, maps B
    (with a facing of that variance, unless NaN), and sees A again beyond the gate. Returns the map
    and the covariances of A and B before that."""
    def sighting(pose: np.ndarray, point: np.ndarray, landmark_id: str, stamp: int) -> Observation:
        d = point - pose[:2]
        return Observation(landmark_id, float(np.hypot(*d)), float(math.atan2(d[1], d[0]) - pose[2]), sim.COV_RB,
                           stamp, facing_rad=0.0 if landmark_id == "B" and facing_var_rad2 == facing_var_rad2
                           else math.nan, facing_var_rad2=facing_var_rad2 if landmark_id == "B" else math.nan)

    m = StochasticMap(sim.NOISE, params)
    pose = np.zeros(3)
    m.update([sighting(pose, SLIP_A, "A", 0)])
    pose[2] = math.radians(12.0)
    for k in range(100):  # 1 m ahead as odometry says, along the slipped heading in truth
        m.predict(OdometryDelta(k, 0.01, 0.0, 0.0, 0.05))
        pose[:2] += 0.01 * np.array([math.cos(pose[2]), math.sin(pose[2])])
    m.update([sighting(pose, SLIP_B, "B", 100)])
    before = {lid: m.landmark_state(lid)[1] for lid in ("A", "B")}
    m.update([sighting(pose, SLIP_A, "A", 101)])
    assert (m.health().inflated, m.health().rejected) == (1, 0)
    return m, before


def test_a_landmark_first_seen_after_an_unreported_slip_is_inflated_with_the_pose():
    """B, mapped after the noise accrued since the pose was last tied to A, takes the pose's
    inflation too, and its error stays near the gate; inflating the pose alone (`inflate_recent`
    off) leaves B's covariance as it was (an update only shrinks it) and its error at NEES 31.
    A, mapped before any noise accrued, is not inflated."""
    nees = {}
    for inflate_recent in (True, False):
        m, before = _slip_then_new_landmark(MappingParams(inflate_recent=inflate_recent))
        mean_b, cov_b = m.landmark_state("B")
        error = mean_b - SLIP_B
        nees[inflate_recent] = float(error @ np.linalg.solve(cov_b, error))
        grew = np.diag(cov_b) > 1.5 * np.diag(before["B"])
        assert grew.all() if inflate_recent else not grew.any()
        assert np.all(np.diag(m.landmark_state("A")[1]) <= np.diag(before["A"]))
        assert np.linalg.eigvalsh(m.P).min() >= -1e-12
    assert nees[True] <= 1.1 * MappingParams().gate_chi2 < 25.0 <= nees[False], nees
    read = mapping_params_from(Section({"inflate_recent": False}, "agent.yaml", "mapping"))
    assert read.inflate_recent is False and MappingParams().inflate_recent


def test_the_facing_of_a_landmark_inflated_with_the_pose_turns_with_the_heading():
    """B seen with a facing: its facing's variance grows with the heading's share, and P stays
    positive semi-definite; without `inflate_recent` it does not grow."""
    var = math.radians(3.0) ** 2
    grown = {}
    for inflate_recent in (True, False):
        m, before = _slip_then_new_landmark(MappingParams(inflate_recent=inflate_recent), facing_var_rad2=var)
        grown[inflate_recent] = m.landmark_state("B")[1][2, 2] / before["B"][2, 2]
        assert np.linalg.eigvalsh(m.P).min() >= -1e-12
    assert grown[True] > 1.2 and grown[False] <= 1.0, grown  # 1.33 and 0.99 here
