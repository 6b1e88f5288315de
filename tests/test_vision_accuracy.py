"""Accuracy of the detector on a seeded suite of rendered frames (issue: ≥ 500 landmarks).

Landmarks 0.5-4 m away within ±60° of the robot's heading (the head pans towards them),
slanted up to 45°, with sensor noise, blur, lighting gain, occlusion and distractors drawn at
random; most frames at the two small resolutions. A second set goes through JPEG and holds
colours that blend at their boundaries (`blending_suite`).
"""

import math

import numpy as np
import pytest

from agent.method.vision import LandmarkDetector
from tests.vision_scenes import PALETTES, PROFILES, ROBOTS, blending_code, distractor_scene, landmark_scene

DETECTORS = {robot: LandmarkDetector(PROFILES[robot], PALETTES[robot]) for robot in ROBOTS}
N_FRAMES = 640
N_BLENDING_FRAMES = 320

def boxes_overlap(a, b) -> bool:
    return a[0] < b[0] + b[2] and b[0] < a[0] + a[2] and a[1] < b[1] + b[3] and b[1] < a[1] + a[3]

def measure(scenes) -> dict:
    """Found, detections, wrong ids and the range and bearing errors over (robot, scene) pairs."""
    visible = found = detections = wrong = 0
    range_rel, bearing_abs = [], []
    for robot, scene in scenes:
        obs = DETECTORS[robot].detect(scene.image, scene.pan_rad, scene.tilt_rad)
        truth_box = {t.landmark.landmark_id: t.box_px for t in scene.truths}
        by_id = {o.landmark_id: o for o in obs}
        detections += len(obs)
        wrong += sum(o.landmark_id not in truth_box or not boxes_overlap(o.box_px, truth_box[o.landmark_id])
                     for o in obs)
        for t in scene.truths:
            if not t.fully_visible:
                continue
            visible += 1
            o = by_id.get(t.landmark.landmark_id)
            if o is not None:
                found += 1
                r, b = scene.polar[t.landmark.landmark_id]
                range_rel.append(abs(o.range_m - r) / r)
                bearing_abs.append(abs(math.remainder(o.bearing_rad - b, 2 * math.pi)))
    return {"visible": visible, "found": found, "detections": detections, "wrong": wrong,
            "range_rel": np.array(range_rel), "bearing_abs": np.array(bearing_abs)}


def robot_of(i: int) -> str:
    return ROBOTS[(i % 20 >= 9) + (i % 20 >= 17)]  # 45 % aibo, 40 % sdr4x, 15 % rover


@pytest.fixture(scope="module")
def suite():
    return measure((robot_of(i), landmark_scene(i, robot_of(i))) for i in range(N_FRAMES))


@pytest.fixture(scope="module")
def blending_suite():
    """Frames through JPEG, as over the link, whose first landmark has two colours side by side
    that blend at their boundary into a third palette colour (blue beside green leaves a strip of
    cyan): the demo's phantom landmark YBC was YBG read so."""
    scenes = []
    for i in range(N_BLENDING_FRAMES):
        seed, robot = 20_000 + i, robot_of(i)
        code = blending_code(np.random.default_rng(seed), PALETTES[robot].letters, DETECTORS[robot].blends)
        scenes.append((robot, landmark_scene(seed, robot, first_code=code, jpeg=True)))
    return measure(scenes)


def test_suite_is_large_enough(suite):
    assert suite["visible"] >= 500

def test_fully_visible_landmarks_are_found_with_their_id(suite):
    assert suite["found"] >= 0.99 * suite["visible"]

def test_almost_no_wrong_ids(suite):
    assert suite["wrong"] <= 0.005 * suite["detections"]

def test_median_range_error_within_5_percent(suite):
    assert np.median(suite["range_rel"]) <= 0.05
    assert np.percentile(suite["range_rel"], 90) <= 0.12

def test_median_bearing_error_within_1_degree(suite):
    assert np.median(suite["bearing_abs"]) <= math.radians(1.0)
    assert np.percentile(suite["bearing_abs"], 90) <= math.radians(2.0)

def test_no_landmark_invented_among_distractors():
    for i in range(90):
        scene = distractor_scene(10_000 + i, ROBOTS[i % 3])
        assert DETECTORS[scene.robot].detect(scene.image, scene.pan_rad, scene.tilt_rad) == []

def test_reported_covariance_matches_the_errors():
    """Normalised range errors have a spread of order one (the covariance is neither wild nor tiny)."""
    z = []
    for i in range(120):
        robot = ROBOTS[i % 3]
        scene = landmark_scene(50_000 + i, robot, n_landmarks=1)
        for o in DETECTORS[robot].detect(scene.image, scene.pan_rad, scene.tilt_rad):
            r, _ = scene.polar[o.landmark_id]
            z.append((o.range_m - r) / math.sqrt(o.cov_rb[0, 0]))
    z = np.array(z)
    assert len(z) > 80
    assert 0.5 < np.sqrt(np.mean(z ** 2)) < 2.0


def test_colours_that_blend_at_a_boundary_are_not_read_as_a_third_colour(blending_suite):
    """A strip where two colours blend must neither make a wrong id (the demo's phantom) nor hide the
    primitive beyond it. Measured on this set: found 281 of 295 (269 when the strips are left in,
    294 of the same scenes without JPEG: its chroma subsampling costs small landmarks), 1 wrong
    id in 399 detections (2 with the strips left in)."""
    assert blending_suite["visible"] >= 250
    assert blending_suite["found"] >= 0.93 * blending_suite["visible"]
    assert blending_suite["wrong"] <= 0.005 * blending_suite["detections"]


def test_a_blend_strip_between_two_primitives_gives_way_to_the_primitive_beyond_it():
    """The demo's frame: yellow, blue, a 2 px strip of cyan where blue meets green, green."""
    from agent.method.vision import Regions

    palette = PALETTES["aibo"]
    cls = {letter: palette.letters.index(letter) + 1 for letter in "YBCG"}
    rows = [(cls["Y"], 82, 58, 7, 10, 61), (cls["G"], 98, 59, 7, 10, 64), (cls["C"], 96, 60, 2, 6, 9),
            (cls["B"], 90, 59, 6, 9, 54)]
    candidates = DETECTORS["aibo"].group(Regions.from_rows(rows), (144, 176))
    assert [(c.landmark_id, c.members) for c in candidates] == [("YBG", (0, 3, 1))]


# -- facing (issue 17): the face's orientation relative to the line of sight ------------------

N_FACING_FRAMES = 300


def true_facing(truth, bearing_rad: float) -> float:
    """The facing the detector should report: the face's world direction less the line of sight
    from the robot (at the origin, heading 0) and π (0 = square to the robot, CCW positive)."""
    return math.remainder(truth.landmark.facing_rad - bearing_rad - math.pi, 2 * math.pi)


@pytest.fixture(scope="module")
def facing_suite():
    """Facing errors (rad; NaN where no facing is reported), reported variances, robots and box
    heights (px) over frames whose faces are turned up to 60° from the line of sight, fully
    visible landmarks found with their id."""
    errors, variances, robots, heights = [], [], [], []
    for i in range(N_FACING_FRAMES):
        robot = robot_of(i)
        scene = landmark_scene(70_000 + i, robot, max_slant_deg=60.0)
        by_id = {o.landmark_id: o for o in DETECTORS[robot].detect(scene.image, scene.pan_rad, scene.tilt_rad)}
        for t in scene.truths:
            o = by_id.get(t.landmark.landmark_id)
            if o is None or not t.fully_visible:
                continue
            truth = true_facing(t, scene.polar[t.landmark.landmark_id][1])
            errors.append(math.remainder(o.facing_rad - truth, 2 * math.pi))
            variances.append(o.facing_var_rad2)
            robots.append(robot)
            heights.append(o.box_px[3])
    return np.array(errors), np.array(variances), np.array(robots), np.array(heights)


def reported(facing_suite):
    """The suite's errors, variances, robots and box heights where a facing is reported."""
    errors, variances, robots, heights = facing_suite
    kept = np.isfinite(errors)
    return errors[kept], variances[kept], robots[kept], heights[kept]


def test_a_facing_is_one_gaussian_or_none_and_most_detections_carry_one(facing_suite):
    """Either a finite facing with a finite positive variance, or NaN for both (the sign mixture
    has two modes). Measured: 77 % of the detections carry one; AIBO 59 %, SDR-4X 88 %,
    rover 88 % (the AIBO's landmarks 3-4 m away are 5-8 px tall: the sign often stays open)."""
    errors, variances, robots, _ = facing_suite
    assert len(errors) >= 250
    has = np.isfinite(errors)
    assert np.all(np.isfinite(variances) == has) and np.all(variances[has] > 0)
    assert has.mean() >= 0.7
    for robot, floor in (("aibo", 0.5), ("sdr4x", 0.8), ("rover", 0.8)):
        assert has[robots == robot].mean() >= floor, robot


def test_a_face_turned_to_the_cameras_right_has_a_positive_facing():
    """Sign convention (agent.types.Observation): CCW positive, so a face turned 40° counter-
    clockwise from facing the robot (its normal towards the robot's right) reads +40°."""
    from agent.models.world import World, WorldLandmark
    from drivers.emulator.camera import EmulatedCamera

    for sign in (1.0, -1.0):
        for robot in ROBOTS:
            height = PALETTES[robot].layout.mount_height_m or 0.2
            lm = WorldLandmark("RGB", 1.2, 0.0, math.pi + sign * math.radians(40), height)
            world = World("one", robot, (-6.0, -6.0, 6.0, 6.0), (0.0, 0.0, 0.0), (lm,))
            head = PROFILES[robot].head
            tilt = math.atan2(head.neck_height_m + head.camera_offset_m[2] - height, 1.2)
            image = EmulatedCamera(world, PROFILES[robot], PALETTES[robot]).render((0.0, 0.0, 0.0), 0.0, tilt)
            (o,) = DETECTORS[robot].detect(image, 0.0, tilt)
            assert abs(o.facing_rad - sign * math.radians(40)) < math.radians(5), (robot, sign, o.facing_rad)


def test_facing_error_at_the_two_larger_resolutions(facing_suite):
    """320×240 and 640×480 frames, reported facings (measured: median 0.9°/0.7°, 95th
    percentile 9°/4°)."""
    errors, _, robots, _ = reported(facing_suite)
    larger = np.abs(errors[robots != "aibo"])
    assert np.median(larger) <= math.radians(2.0)


def test_facing_error_target(facing_suite):
    """Issue 17: faces within ±60° of the line of sight, median |error| <= 5°, 95th percentile
    <= 15°, over the facings reported (measured: 1.2° and 14.0°)."""
    errors = np.abs(reported(facing_suite)[0])
    assert np.median(errors) <= math.radians(5.0)
    assert np.percentile(errors, 95) <= math.radians(15.0)


def nees_is_consistent(errors, variances) -> bool:
    """NEES = error²/var is χ²(1) when the variance is right: mean 1, sd √2; over n landmarks the
    mean's sd is √(2/n), so within 1 ± 4·√(2/n)."""
    nees = errors ** 2 / variances
    return abs(nees.mean() - 1.0) <= 4.0 * math.sqrt(2.0 / len(nees))


def test_facing_variance_is_consistent(facing_suite):
    errors, variances, _, _ = reported(facing_suite)
    assert nees_is_consistent(errors, variances)


def test_facing_variance_is_consistent_for_large_landmarks(facing_suite):
    """Boxes 30 px tall or more, where a landmark's slanted sides leave partial columns at its
    ends that tilt a centre line fitted over the whole box by far more than its pixel noise."""
    errors, variances, _, heights = reported(facing_suite)
    large = heights >= 30
    assert large.sum() >= 30
    assert nees_is_consistent(errors[large], variances[large])


def test_no_facing_is_reported_confidently_wrong(facing_suite):
    """No reported facing more than 4.5 σ off (χ²(1) gives that once in 150 000): a landmark
    nearly level with the camera leaves its centre line's facing bunched towards edge-on with a
    tiny linearised variance; the sign hypotheses are tested on the line's rise in pixels
    instead."""
    errors, variances, _, _ = reported(facing_suite)
    assert np.max(np.abs(errors) / np.sqrt(variances)) <= 4.5
