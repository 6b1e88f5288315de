"""Odometry that lies: the realised odometry error has the statistics the faults ask for."""

import math

import numpy as np
import pytest

from agent.models.robot_profile import load_robot_profile
from agent.models.world import World
from drivers.emulator.clock import SimClock
from drivers.emulator.odometry_faults import LyingOdometry, OdometryFaults, scaled_noise
from drivers.emulator.robot import RobotBody, between, increment_std
from drivers.emulator.runner import Emulator
from drivers.emulator.scenario import EmulatorConfig

BIG_ROOM = World("big", "aibo", (-500.0, -500.0, 500.0, 500.0), (0.0, 0.0, 0.0), ())
DT_S = 0.02
V_M_S, W_RAD_S = 0.12, 0.3


def realised_errors(name: str, faults: OdometryFaults, ticks: int, seed: int = 5) -> np.ndarray:
    """(ticks, 3) per-tick error of the true motion against the reported one (along, side, θ),
    in the reported increment's frame, for a robot walking a constant arc."""
    profile = load_robot_profile(name)
    rng, fault_rng = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(2))
    body = RobotBody(profile, BIG_ROOM, rng, faults=faults, fault_rng=fault_rng)
    out = np.empty((ticks, 3))
    for k in range(ticks):
        true0, odom0 = body.true_pose, body.odom_pose
        body.step(V_M_S, W_RAD_S, DT_S, k)
        true_inc, odom_inc = between(true0, body.true_pose), between(odom0, body.odom_pose)
        if not body.reports_command:
            true_inc, odom_inc = odom_inc, true_inc  # the encoders carry the error
        d = math.hypot(odom_inc[0], odom_inc[1])
        ux, uy = odom_inc[0] / d, odom_inc[1] / d
        ex, ey = true_inc[0] - odom_inc[0], true_inc[1] - odom_inc[1]
        out[k] = (ux * ex + uy * ey, -uy * ex + ux * ey, math.remainder(true_inc[2] - odom_inc[2], math.tau))
    return out


@pytest.mark.parametrize("name", ["aibo", "sdr4x", "rover"])
@pytest.mark.parametrize("scale", [0.5, 2.0, 4.0])
def test_noise_scale_multiplies_the_realised_error_sigma(name, scale):
    n = 4000
    err = realised_errors(name, OdometryFaults(noise_scale=scale), n)
    base = realised_errors(name, OdometryFaults(), n, seed=6)
    model = np.array(increment_std(load_robot_profile(name).motion_noise,
                                   (V_M_S * DT_S, 0.0, W_RAD_S * DT_S)))
    # each component's variance is scale² that of the profile's model (and of an honest run)
    tolerance = 4.0 * math.sqrt(2.0 / n)  # of a variance ratio estimated from n Gaussian draws
    assert err.var(axis=0) / (scale * model) ** 2 == pytest.approx(np.ones(3), abs=tolerance)
    assert err.var(axis=0) / base.var(axis=0) == pytest.approx(np.full(3, scale**2), rel=2 * tolerance)


def test_the_scaled_model_scales_every_sigma():
    noise = load_robot_profile("aibo").motion_noise
    inc = (0.003, 0.001, 0.01)
    assert increment_std(scaled_noise(noise, 3.0), inc) == pytest.approx(3.0 * np.array(increment_std(noise, inc)))


def test_heading_and_scale_biases_are_random_walks_at_their_rates():
    q_theta, q_scale = math.radians(2.0), 0.05  # per √minute
    faults = OdometryFaults(noise_scale=0.0, heading_drift_rad_s_per_sqrt_min=q_theta,
                            scale_drift_per_sqrt_min=q_scale)
    err = realised_errors("aibo", faults, 20000)
    d = V_M_S * DT_S
    heading_bias = err[:, 2] / DT_S          # rad/s, the bias of each tick
    scale_bias = err[:, 0] / d               # fraction of the step
    step = math.sqrt(DT_S / 60.0)            # √minutes per tick
    n = err.shape[0]
    tolerance = 4.0 / math.sqrt(2.0 * n)     # of a standard deviation from n draws
    assert np.diff(heading_bias).std() == pytest.approx(q_theta * step, rel=tolerance)
    assert np.diff(scale_bias).std() == pytest.approx(q_scale * step, rel=tolerance)
    assert np.abs(err[:, 1]).max() < 1e-9   # a scale error is along the travel only


def test_initial_biases_have_their_sigma():
    faults = OdometryFaults(scale_bias_sigma=0.03, heading_bias_sigma_rad_s=math.radians(0.5))
    lies = [LyingOdometry(faults, np.random.default_rng(seed)) for seed in range(3000)]
    tolerance = 4.0 / math.sqrt(2.0 * len(lies))
    assert np.std([x.scale_bias for x in lies]) == pytest.approx(0.03, rel=tolerance)
    assert np.std([x.heading_bias_rad_s for x in lies]) == pytest.approx(math.radians(0.5), rel=tolerance)


def test_slip_bursts_have_their_rate_duration_loss_and_yaw():
    faults = OdometryFaults(noise_scale=0.0, slips_per_min=30.0, slip_duration_s=1.0, slip_loss=0.6,
                            slip_yaw_rad_s=math.radians(12.0))
    err = realised_errors("sdr4x", faults, 60000)
    d = V_M_S * DT_S
    slipping = err[:, 0] < -0.5 * d
    assert err[slipping, 0] == pytest.approx(np.full(slipping.sum(), -0.6 * d))
    assert np.abs(err[slipping, 2]) == pytest.approx(np.full(slipping.sum(), math.radians(12.0) * DT_S))
    assert np.abs(err[~slipping]).max() < 1e-12
    edges = np.flatnonzero(np.diff(np.concatenate([[0], slipping.astype(int), [0]])))
    starts, ends = edges[::2], edges[1::2]
    whole = ends < len(slipping)  # a burst cut by the end of the run has no length
    assert np.all((ends - starts)[whole] % round(1.0 / DT_S) == 0)  # 1 s each (back-to-back ones merge)
    rate_d = 30.0 / 60.0 * 1.0
    assert slipping.mean() == pytest.approx(rate_d / (1.0 + rate_d), abs=0.03)
    signs = np.sign(err[starts, 2])
    assert 0.35 < (signs > 0).mean() < 0.65


def test_the_truth_needs_no_fault_stream_and_a_seed_fixes_the_lies():
    profile = load_robot_profile("aibo")
    honest = RobotBody(profile, BIG_ROOM, np.random.default_rng(1))
    assert honest.lies is None and honest.noise == profile.motion_noise
    with pytest.raises(ValueError, match="fault_rng"):
        RobotBody(profile, BIG_ROOM, np.random.default_rng(1), faults=OdometryFaults(slips_per_min=1.0))
    faults = OdometryFaults(noise_scale=2.0, heading_drift_rad_s_per_sqrt_min=0.01, slips_per_min=10.0)
    assert np.array_equal(realised_errors("aibo", faults, 500, seed=3), realised_errors("aibo", faults, 500, seed=3))
    assert not np.array_equal(realised_errors("aibo", faults, 500, seed=3),
                              realised_errors("aibo", faults, 500, seed=4))


def test_lies_leave_the_other_random_streams_alone():
    """An emulator with lying odometry draws its sensor noise exactly as an honest one does."""
    world = World("room", "aibo", (-2.0, -2.0, 2.0, 2.0), (0.0, 0.0, 0.0), ())
    profile = load_robot_profile("aibo")
    faults = OdometryFaults(noise_scale=3.0, slips_per_min=5.0)
    honest, lying = (Emulator.on_wire(world, profile, EmulatorConfig(seed=9, mode="observations",
                                                                      odometry_faults=f), SimClock())[0]
                     for f in (OdometryFaults(), faults))
    assert lying.body.lies is not None and lying.body.noise == scaled_noise(profile.motion_noise, 3.0)
    assert honest.smart_camera.rng.random() == lying.smart_camera.rng.random()
    assert honest.body.rng.random() == lying.body.rng.random()


@pytest.mark.parametrize("kwargs", [{"noise_scale": -1.0}, {"slip_loss": 1.5}, {"slip_duration_s": 0.0},
                                    {"slips_per_min": math.nan}])
def test_bad_settings_are_refused(kwargs):
    with pytest.raises(ValueError):
        OdometryFaults(**kwargs)
