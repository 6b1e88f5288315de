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
