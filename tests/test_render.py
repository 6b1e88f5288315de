"""The emulator's camera: perspective, colours, order of primitives, effects, determinism."""

import math

import numpy as np
import pytest

from agent.models.camera_model import CameraModel
from agent.models.palette import load_palette
from agent.models.robot_profile import load_robot_profile
from agent.models.world import World, WorldLandmark, load_world
from drivers.emulator.camera import EmulatedCamera, RenderEffects

PROFILE = load_robot_profile("sdr4x")
PALETTE = load_palette(robot="sdr4x")


def one_landmark_world(facing_deg: float = 180.0, lid: str = "RGB", x_m: float = 2.0,
                       y_m: float = 0.0) -> World:
    lm = WorldLandmark(lid, x_m, y_m, math.radians(facing_deg), 0.52)  # at camera height
    return World("test", "sdr4x", (-3.0, -3.0, 3.0, 3.0), (0.0, 0.0, 0.0), (lm,))


def test_frontal_landmark_has_the_pinhole_size_and_colour_order():
    cam = EmulatedCamera(one_landmark_world(), PROFILE, PALETTE)
    img, truth = cam.render_with_truth((0.0, 0.0, 0.0))
    (t,) = truth
    assert t.fully_visible
    _, centre = CameraModel.from_profile(PROFILE).camera_pose(0.0, 0.0)
    depth = 2.0 - 0.005 - centre[0]
    f = PROFILE.camera.fx_px
    assert t.box_px[2] == pytest.approx(3 * 0.1 * f / depth, abs=2.0)
    assert t.box_px[3] == pytest.approx(0.1 * f / depth, abs=2.0)
    x, y, w, h = t.box_px
    row = img[y + h // 2]
    for i, letter in enumerate("RGB"):  # read left to right as seen facing the landmark
        u = int(x + (i + 0.5) * w / 3)
        np.testing.assert_allclose(row[u].astype(int), PALETTE.colour(letter).bgr, atol=3)


def test_slanted_landmark_is_foreshortened():
    frontal = EmulatedCamera(one_landmark_world(180.0), PROFILE, PALETTE)
    slanted = EmulatedCamera(one_landmark_world(180.0 + 60.0), PROFILE, PALETTE)
    (a,) = frontal.render_with_truth((0.0, 0.0, 0.0))[1]
    (b,) = slanted.render_with_truth((0.0, 0.0, 0.0))[1]
    assert b.box_px[2] / a.box_px[2] == pytest.approx(math.cos(math.radians(60)), abs=0.06)
    assert b.box_px[3] >= a.box_px[3] - 1  # the near edge is at least as tall as the frontal one


def test_landmark_seen_from_behind_is_not_drawn():
    cam = EmulatedCamera(one_landmark_world(0.0), PROFILE, PALETTE)
    img, truth = cam.render_with_truth((0.0, 0.0, 0.0))
    assert truth == []
    empty = EmulatedCamera(World("e", "sdr4x", (-3.0, -3.0, 3.0, 3.0), (0, 0, 0), ()), PROFILE, PALETTE)
    np.testing.assert_array_equal(img, empty.render((0.0, 0.0, 0.0)))


def test_floor_below_and_walls_ahead():
    world = load_world("configs/worlds/sdr4x_a.yaml")
    img = EmulatedCamera(world, PROFILE, PALETTE).render((0.0, 0.0, math.pi / 2), 0.0, 0.3)
    h, w = img.shape[:2]
    floor, wall = img[h - 5, w // 2].astype(int), img[5, w // 2].astype(int)
    assert img.shape == (240, 320, 3) and img.dtype == np.uint8
    assert floor.sum() < wall.sum() - 100  # dark floor, pale wall


def test_render_is_deterministic_and_seeded():
    world = load_world("configs/worlds/sdr4x_a.yaml")
    fx = RenderEffects(noise_sigma=5.0, blur_sigma_px=0.8, gain=0.8, occlusion_prob=0.5, distractors=4)
    a = EmulatedCamera(world, PROFILE, PALETTE, fx, seed=3)
    b = EmulatedCamera(world, PROFILE, PALETTE, fx, seed=3)
    c = EmulatedCamera(world, PROFILE, PALETTE, fx, seed=4)
    pose = (0.5, -0.3, -0.4)
    np.testing.assert_array_equal(a.render(pose, 0.1, 0.1, 7), b.render(pose, 0.1, 0.1, 7))
    assert not np.array_equal(a.render(pose, 0.1, 0.1, 7), a.render(pose, 0.1, 0.1, 8))
    assert not np.array_equal(a.render(pose, 0.1, 0.1, 7), c.render(pose, 0.1, 0.1, 7))


def test_gain_scales_brightness_and_noise_has_its_sigma():
    world = one_landmark_world()
    plain = EmulatedCamera(world, PROFILE, PALETTE).render((0.0, 0.0, 0.0)).astype(float)
    dark = EmulatedCamera(world, PROFILE, PALETTE, RenderEffects(gain=0.5)).render((0.0, 0.0, 0.0))
    assert dark.astype(float).mean() == pytest.approx(0.5 * plain.mean(), rel=0.02)
    noisy = EmulatedCamera(world, PROFILE, PALETTE, RenderEffects(noise_sigma=6.0)).render((0.0, 0.0, 0.0))
    assert (noisy.astype(float) - plain).std() == pytest.approx(6.0, rel=0.1)


def test_occlusion_is_reported_and_covers_part_of_the_landmark():
    world = one_landmark_world()
    cam = EmulatedCamera(world, PROFILE, PALETTE, RenderEffects(occlusion_prob=1.0))
    img, (t,) = cam.render_with_truth((0.0, 0.0, 0.0))
    assert t.occluded and not t.fully_visible
    plain = EmulatedCamera(world, PROFILE, PALETTE).render((0.0, 0.0, 0.0))
    x, y, w, h = t.box_px
    changed = np.any(img[y:y + h, x:x + w] != plain[y:y + h, x:x + w], axis=2).mean()
    assert 0.15 < changed < 0.7


def test_distractors_stay_clear_of_landmarks():
    world = one_landmark_world()
    fx = RenderEffects(distractors=12)
    plain = EmulatedCamera(world, PROFILE, PALETTE).render((0.0, 0.0, 0.0))
    for seed in range(5):
        img, (t,) = EmulatedCamera(world, PROFILE, PALETTE, fx, seed=seed).render_with_truth((0.0, 0.0, 0.0))
        x, y, w, h = t.box_px
        m = h // 2
        around = (slice(y - m, y + h + m), slice(x - m, x + w + m))
        np.testing.assert_array_equal(img[around], plain[around])
        assert np.any(img != plain)
