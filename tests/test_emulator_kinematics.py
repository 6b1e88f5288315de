"""Emulated robot kinematics: the odometry error has the profile's statistics."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.models.robot_profile import load_robot_profile
from agent.models.world import World
from drivers.emulator.robot import (
    RobotBody,
    between,
    commanded_increment,
    compose,
    increment_std,
    perturb,
)

PROFILES = ("aibo", "sdr4x", "rover")
BIG_ROOM = World("big", "aibo", (-50.0, -50.0, 50.0, 50.0), (0.0, 0.0, 0.0), ())

angles = st.floats(-math.pi, math.pi, allow_nan=False)
coords = st.floats(-10.0, 10.0, allow_nan=False)


@settings(derandomize=True, max_examples=200)
@given(st.tuples(coords, coords, angles), st.tuples(coords, coords, angles))
def test_between_inverts_compose(a, b):
    back = compose(a, between(a, b))
    assert back[0] == pytest.approx(b[0], abs=1e-9)
    assert back[1] == pytest.approx(b[1], abs=1e-9)
    assert math.cos(back[2] - b[2]) == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize("name", PROFILES)
def test_increment_error_matches_model(name):
    noise = load_robot_profile(name).motion_noise
    inc = commanded_increment(0.12, 0.4, 0.02)
    rng = np.random.default_rng(7)
    n = 20000
    err = np.array([perturb(noise, inc, rng) for _ in range(n)]) - inc
    d = math.hypot(inc[0], inc[1])
    u = np.array(inc[:2]) / d
    along = err[:, :2] @ u
    side = err[:, :2] @ np.array([-u[1], u[0]])
    expected = increment_std(noise, inc)
    for sample, sigma in zip((along, side, err[:, 2]), expected, strict=True):
        assert abs(sample.mean()) < 4.0 * sigma / math.sqrt(n)
        assert sample.std() == pytest.approx(sigma, rel=0.03)


def test_standing_still_has_no_error():
    noise = load_robot_profile("aibo").motion_noise
    assert perturb(noise, (0.0, 0.0, 0.0), np.random.default_rng(0)) == (0.0, 0.0, 0.0)


@pytest.mark.parametrize("name,rate_hz", [("aibo", 10.0), ("rover", 50.0)])
def test_one_metre_error_is_rate_independent(name, rate_hz):
    """After 1 m straight, the along-track error std is about trans_per_m (variance ∝ distance)."""
    profile = load_robot_profile(name)
    noise = profile.motion_noise
    v = profile.locomotion.max_speed_m_s
    dt = 1.0 / rate_hz
    steps = round(1.0 / (v * dt))
    rng = np.random.default_rng(3)
    finals = []
    for _ in range(300):
        body = RobotBody(profile, BIG_ROOM, rng)
        for k in range(steps):
            body.step(v, 0.0, dt, k)
        finals.append(between(body.odom_pose, body.true_pose))
    err = np.array(finals)
    d = steps * v * dt
    expected = math.sqrt(noise.trans_per_m ** 2 * d + steps * noise.floor_m ** 2)
    # 300 trials: the sample std is within ~12% of the truth at 3 standard errors.
    assert err[:, 0].std() == pytest.approx(expected, rel=0.15)
    assert abs(err[:, 0].mean()) < 4.0 * expected / math.sqrt(len(err))


@pytest.mark.parametrize("name,reports_command", [("aibo", True), ("sdr4x", True), ("rover", False)])
def test_which_side_carries_the_error(name, reports_command):
    profile = load_robot_profile(name)
    body = RobotBody(profile, BIG_ROOM, np.random.default_rng(1))
    dt = 0.02
    command = commanded_increment(0.1, 0.3, dt)
    odom_before, true_before = body.odom_pose, body.true_pose
    body.step(0.1, 0.3, dt, 20000)
    reported = between(odom_before, body.odom_pose)
    moved = between(true_before, body.true_pose)
    exact, noisy = (reported, moved) if reports_command else (moved, reported)
    assert exact == pytest.approx(command, abs=1e-12)
    assert not np.allclose(noisy, command, atol=1e-9, rtol=0)


def test_commands_clipped_to_profile_limits():
    profile = load_robot_profile("aibo")
    body = RobotBody(profile, BIG_ROOM, np.random.default_rng(2))
    sample = body.step(10.0, -10.0, 1.0, 1_000_000)
    loco = profile.locomotion
    assert math.hypot(sample.x_m, sample.y_m) == pytest.approx(loco.max_speed_m_s, rel=1e-9)
    assert sample.theta_rad == pytest.approx(-loco.max_turn_rad_s, rel=1e-9)
    assert sample.stamp_us == 1_000_000


@pytest.mark.parametrize("name", PROFILES)
def test_body_stays_inside_the_world(name):
    profile = load_robot_profile(name)
    world = World("box", name, (-1.0, -0.5, 1.0, 0.5), (0.0, 0.0, 0.0), ())
    rng = np.random.default_rng(5)
    body = RobotBody(profile, world, rng, body_radius_m=0.15)
    commands = rng.uniform(-1.0, 1.0, (3000, 2)) * (profile.locomotion.max_speed_m_s,
                                                    profile.locomotion.max_turn_rad_s)
    poses = []
    for k, (v, w) in enumerate(commands):
        body.step(v + 0.05, w, 0.05, k)
        poses.append(body.true_pose)
    xy = np.array(poses)[:, :2]
    assert xy[:, 0].min() >= -0.85 - 1e-12 and xy[:, 0].max() <= 0.85 + 1e-12
    assert xy[:, 1].min() >= -0.35 - 1e-12 and xy[:, 1].max() <= 0.35 + 1e-12
    # The drift carried it to the walls: the clip was exercised, not just never reached.
    assert xy[:, 0].max() > 0.8 or xy[:, 0].min() < -0.8
