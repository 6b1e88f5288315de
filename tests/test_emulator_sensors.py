"""Emulator geometry: what the camera can see, the smart camera's noise, the head scan."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.models.palette import load_palette
from agent.models.robot_profile import load_robot_profile
from agent.models.world import World, WorldLandmark, load_world
from drivers.emulator.camera import EmulatedCamera
from drivers.emulator.head import HeadScanner, look_tilt_rad
from drivers.emulator.sensors import SensorModel, SmartCamera, Visibility
from tests.conftest import REPO

AIBO = load_robot_profile("aibo")
LAYOUT = load_palette(robot="aibo").layout
TILT = look_tilt_rad(AIBO.head, 0.1, 1.0)


def one_landmark_world(x_m=1.0, y_m=0.0, facing_deg=180.0) -> World:
    lm = WorldLandmark("RGB", x_m, y_m, math.radians(facing_deg), 0.1)
    return World("one", "aibo", (-3.0, -3.0, 3.0, 3.0), (0.0, 0.0, 0.0), (lm,))


def visible(world, pose, pan=0.0, model=None):
    return bool(Visibility(world, AIBO, LAYOUT, model or SensorModel()).visible(pose, pan, TILT)[0])


def test_visibility_geometry():
    ahead = one_landmark_world()
    assert visible(ahead, (0.0, 0.0, 0.0))
    assert not visible(ahead, (0.0, 0.0, math.pi))            # behind the camera
    assert not visible(ahead, (0.0, 0.0, math.pi / 2))        # far outside the field of view
    assert visible(ahead, (0.0, 0.0, math.pi / 2), pan=-math.pi / 2)  # ... until the head pans
    assert not visible(one_landmark_world(facing_deg=0.0), (0.0, 0.0, 0.0))  # seen from behind
    assert not visible(one_landmark_world(facing_deg=100.0), (0.0, 0.0, 0.0))  # too oblique
    assert not visible(one_landmark_world(x_m=2.5), (0.0, 0.0, 0.0), model=SensorModel(max_range_m=2.0))
    assert not visible(one_landmark_world(x_m=0.1), (0.0, 0.0, 0.0))  # too close: overflows the image


def test_visibility_agrees_with_the_renderer():
    """Whatever the geometry calls visible, the renderer draws whole and inside the frame."""
    world = load_world(REPO / "configs" / "worlds" / "aibo_place_a.yaml")
    vis = Visibility(world, AIBO, LAYOUT, SensorModel())
    camera = EmulatedCamera(world, AIBO, load_palette(robot="aibo"))
    rng = np.random.default_rng(4)
    agree = checked = 0
    for _ in range(150):
        pose = (rng.uniform(-0.9, 0.9), rng.uniform(-0.6, 0.6), rng.uniform(-math.pi, math.pi))
        pan = rng.uniform(*AIBO.head.pan_limits_rad)
        mask = vis.visible(pose, pan, TILT)
        _, truths = camera.render_with_truth(pose, pan, TILT)
        width, height = AIBO.camera.width_px, AIBO.camera.height_px
        inside = {t.landmark.landmark_id for t in truths
                  if t.box_px[0] >= 0 and t.box_px[1] >= 0 and t.box_px[0] + t.box_px[2] <= width
                  and t.box_px[1] + t.box_px[3] <= height}
        for lm, seen in zip(world.landmarks, mask, strict=True):
            if seen:
                checked += 1
                agree += lm.landmark_id in inside
    assert checked > 30
    assert agree == checked


def test_smart_camera_noise_matches_its_model():
    world = one_landmark_world(x_m=1.2, y_m=0.3)
    model = SensorModel()
    cam = SmartCamera(Visibility(world, AIBO, LAYOUT, model), np.random.default_rng(11))
    pose = (0.0, 0.0, 0.2)
    n = 2000
    obs = [o for k in range(n) for o in cam.observe(pose, 0.0, TILT, k)]
    assert len(obs) == n
    r_true = math.hypot(1.2, 0.3)
    b_true = math.atan2(0.3, 1.2) - 0.2
    r = np.array([o.range_m for o in obs])
    b = np.array([o.bearing_rad for o in obs])
    sigma_r = model.range_sigma_frac * r_true + model.range_sigma_floor_m
    assert abs(r.mean() - r_true) < 4 * sigma_r / math.sqrt(n)
    assert r.std() == pytest.approx(sigma_r, rel=0.07)
    assert abs(b.mean() - b_true) < 4 * model.bearing_sigma_rad / math.sqrt(n)
    assert b.std() == pytest.approx(model.bearing_sigma_rad, rel=0.07)
    assert np.allclose(obs[0].cov_rb, np.diag([sigma_r ** 2, model.bearing_sigma_rad ** 2]), rtol=0.3)
    assert {o.landmark_id for o in obs} == {"RGB"}


def test_smart_camera_reports_no_facing_unless_asked_and_the_same_ranges_and_bearings():
    world = load_world(REPO / "configs" / "worlds" / "aibo_place_a.yaml")
    pose = (0.0, 0.0, 0.3)
    off = SmartCamera(Visibility(world, AIBO, LAYOUT, SensorModel()), np.random.default_rng(3))
    on = SmartCamera(Visibility(world, AIBO, LAYOUT, SensorModel(facing_sigma_rad=math.radians(3.0))),
                     np.random.default_rng(3))
    plain, with_facing = off.observe(pose, 0.0, TILT, 0), on.observe(pose, 0.0, TILT, 0)
    assert len(plain) >= 1
    assert all(math.isnan(o.facing_rad) and math.isnan(o.facing_var_rad2) for o in plain)
    # the facing's noise is drawn after the range and bearing's: a frame's are the same either way
    assert [(o.landmark_id, o.range_m, o.bearing_rad) for o in plain] == \
        [(o.landmark_id, o.range_m, o.bearing_rad) for o in with_facing]
    assert all(math.isfinite(o.facing_rad) and o.facing_var_rad2 > 0 for o in with_facing)


@pytest.mark.parametrize("facing_deg", [180.0, 150.0, 125.0])
def test_smart_camera_facing_matches_its_stated_variance(facing_deg):
    """A landmark 1.2 m ahead whose face is turned 0°, 30°, 55° from the robot: the facing is minus
    the view angle, its error consistent with the variance reported (NEES ≈ 1), which grows edge-on."""
    world = one_landmark_world(x_m=1.2, facing_deg=facing_deg)
    model = SensorModel(facing_sigma_rad=math.radians(3.0))
    cam = SmartCamera(Visibility(world, AIBO, LAYOUT, model), np.random.default_rng(12))
    n = 2000
    obs = [o for k in range(n) for o in cam.observe((0.0, 0.0, 0.0), 0.0, TILT, k)]
    assert len(obs) == n
    view = math.radians(180.0 - facing_deg)
    sigma = model.facing_sigma_rad / math.cos(view)
    assert all(o.facing_var_rad2 == pytest.approx(sigma ** 2) for o in obs)
    e = np.array([o.facing_rad for o in obs]) + view
    assert abs(e.mean()) < 4 * sigma / math.sqrt(n)
    nees = float(np.mean(e ** 2 / np.array([o.facing_var_rad2 for o in obs])))
    assert 1.0 - 4 * math.sqrt(2 / n) < nees < 1.0 + 4 * math.sqrt(2 / n)


def test_smart_camera_facing_noise_is_capped_edge_on():
    world = one_landmark_world(x_m=1.2, facing_deg=95.0)  # 85° off its normal, seen by a wide limit
    model = SensorModel(max_view_angle_rad=math.radians(89.0), facing_sigma_rad=math.radians(3.0))
    cam = SmartCamera(Visibility(world, AIBO, LAYOUT, model), np.random.default_rng(2))
    (o,) = cam.observe((0.0, 0.0, 0.0), 0.0, TILT, 0, seen=np.array([True]))
    assert o.facing_var_rad2 == pytest.approx(model.facing_sigma_max_rad ** 2)


def test_head_scan_sweeps_the_pan_range_at_its_speed():
    scanner = HeadScanner(AIBO.head, TILT, pan_speed_rad_s=0.8)
    lo, hi = AIBO.head.pan_limits_rad
    stamps = np.arange(0, 20_000_000, 20_000)
    pans = np.array([scanner.state(int(t)).pan_rad for t in stamps])
    assert pans.min() >= lo - 1e-12 and pans.max() <= hi + 1e-12
    assert pans.min() < lo + 0.02 and pans.max() > hi - 0.02
    speed = np.abs(np.diff(pans)) / 0.02
    assert np.median(speed) == pytest.approx(0.8, rel=1e-6)
    assert pans[0] == pytest.approx((lo + hi) / 2)
    assert scanner.state(0).tilt_rad == TILT


def test_look_tilt_is_clipped_to_the_joint_limits():
    lo, hi = AIBO.head.tilt_limits_rad
    assert look_tilt_rad(AIBO.head, -10.0, 0.1) == pytest.approx(hi)
    assert look_tilt_rad(AIBO.head, 10.0, 0.1) == pytest.approx(lo)
    assert 0.0 < TILT < hi


@settings(derandomize=True, max_examples=300)
@given(st.integers(0, 10**12), st.integers(0, 10**7), st.floats(0.05, 3.0))
def test_head_pan_stays_in_range_and_moves_no_faster_than_its_speed(t_us, dt_us, speed):
    scanner = HeadScanner(AIBO.head, TILT, pan_speed_rad_s=speed)
    lo, hi = AIBO.head.pan_limits_rad
    a, b = scanner.state(t_us).pan_rad, scanner.state(t_us + dt_us).pan_rad
    assert lo - 1e-9 <= a <= hi + 1e-9 and lo - 1e-9 <= b <= hi + 1e-9
    assert abs(b - a) <= speed * dt_us / 1e6 + 1e-6
