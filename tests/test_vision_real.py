"""Real robot images (a RoboCup field with flags, balls, banners and two-band beacons)."""

from pathlib import Path

import pytest

from agent.config_files import CONFIG_DIR
from agent.method.vision import LandmarkDetector, decode_frame
from agent.models.palette import load_palette
from agent.models.robot_profile import load_robot_profile

PROFILE = load_robot_profile("rover")  # 640×480, about the Nao's 61° field of view


@pytest.fixture(scope="module")
def images(shared_data: Path):
    paths = sorted((shared_data / "nao_beacons").glob("*/*/image*.jpg"))
    assert len(paths) == 20
    return {p: decode_frame(p.read_bytes(), PROFILE.camera.width_px, PROFILE.camera.height_px) for p in paths}


def test_real_clutter_makes_no_three_primitive_landmark(images):
    detector = LandmarkDetector(PROFILE, load_palette(robot="rover"))
    for path, image in images.items():
        assert detector.detect(image) == [], path


def test_beacon_palette_finds_the_beacons_the_dataset_names(images):
    """black1/point1 sees the blue-over-pink beacon, black1/point4 the pink-over-yellow one."""
    detector = LandmarkDetector(PROFILE, load_palette(CONFIG_DIR / "landmarks_beacons.yaml"))
    found = {(p.parent.parent.name, p.parent.name, p.stem): [o.landmark_id for o in detector.detect(img)]
             for p, img in images.items()}
    assert found[("black1", "point1", "imagetop")] == ["BM"]
    assert found[("black1", "point4", "imagetop")] == ["MY"]
    assert all(ids == [] for key, ids in found.items() if key[2] == "imagebottom")  # floor views
