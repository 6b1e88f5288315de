"""`envid detect`: text and JSON output, annotated images, one-line errors."""

import json
import math
import subprocess
import sys
from pathlib import Path

import cv2
import pytest

from agent.models.palette import load_palette
from agent.models.robot_profile import load_robot_profile
from agent.models.world import World, WorldLandmark
from drivers.emulator.camera import EmulatedCamera
from tests.schemas import check

REPO = Path(__file__).resolve().parent.parent


def envid(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "agent", *args], cwd=REPO, capture_output=True, text=True,
                          timeout=60)


def rendered(tmp_path: Path) -> tuple[Path, Path]:
    profile, palette = load_robot_profile("rover"), load_palette(robot="rover")
    world = World("t", "rover", (-4.0, -4.0, 4.0, 4.0), (0.0, 0.0, 0.0),
                  (WorldLandmark("RGB", 2.0, 0.3, math.pi, 0.38),
                   WorldLandmark("CMY", 2.5, -0.6, math.pi, 0.38)))
    img = EmulatedCamera(world, profile, palette).render((0.0, 0.0, 0.0))
    with_landmarks, empty = tmp_path / "a" / "frame.png", tmp_path / "b" / "frame.jpg"
    with_landmarks.parent.mkdir()
    empty.parent.mkdir()
    cv2.imwrite(str(with_landmarks), img)
    cv2.imwrite(str(empty), img[:, :120])  # a crop that holds no landmark
    return with_landmarks, empty


def test_json_output_and_drawing(tmp_path):
    a, b = rendered(tmp_path)
    out_dir = tmp_path / "drawn"
    proc = envid("detect", str(a), str(b), "--robot", "rover", "--json", "--draw", str(out_dir))
    assert proc.returncode == 0, proc.stderr
    result = check("detect", json.loads(proc.stdout))["images"]
    assert [entry["image"] for entry in result] == [str(a), str(b)]
    assert sorted(o["id"] for o in result[0]["observations"]) == ["CMY", "RGB"]
    assert result[1]["observations"] == []
    by_id = {o["id"]: o for o in result[0]["observations"]}
    assert by_id["RGB"]["range_m"] == pytest.approx(math.hypot(2.0, 0.3), rel=0.03)
    assert by_id["RGB"]["bearing_rad"] > 0 > by_id["CMY"]["bearing_rad"]
    assert len(by_id["RGB"]["box"]) == 4 and set(by_id["RGB"]) >= {"id", "range_m", "bearing_rad", "box"}
    drawn = sorted(out_dir.iterdir())
    assert len(drawn) == 2 and cv2.imread(str(drawn[0])).shape == (480, 640, 3)


def test_text_output_lists_each_image(tmp_path):
    a, _ = rendered(tmp_path)
    proc = envid("detect", str(a))
    assert proc.returncode == 0
    assert proc.stdout.splitlines()[0].startswith(f"{a}: 2 landmark(s), ")
    assert "RGB" in proc.stdout and "CMY" in proc.stdout


def test_unreadable_and_garbage_files_are_named_and_nothing_analysed_exits_2(tmp_path):
    garbage = tmp_path / "garbage.jpg"
    garbage.write_bytes(b"\xff\xd8not really a jpeg")
    for target in (str(tmp_path / "missing.png"), str(garbage)):
        proc = envid("detect", target)
        assert proc.returncode == 2
        first, last = proc.stderr.strip().splitlines()
        assert first.startswith(f"envid detect: {target}: skipped: ")
        assert last == "envid: error: no image could be analysed (1 skipped)"


def test_a_bad_image_in_a_batch_is_skipped_and_the_rest_analysed(tmp_path):
    a, _ = rendered(tmp_path)
    large = tmp_path / "large.png"
    cv2.imwrite(str(large), cv2.resize(cv2.imread(str(a)), (1280, 960), interpolation=cv2.INTER_NEAREST))
    proc = envid("detect", str(large), str(tmp_path / "missing.png"), str(a), "--json")
    assert proc.returncode == 1
    result = check("detect", json.loads(proc.stdout))["images"]
    assert [entry["image"] for entry in result] == [str(large), str(tmp_path / "missing.png"), str(a)]
    assert "more than the camera's 640x480" in result[0]["error"] and "cannot read" in result[1]["error"]
    assert sorted(o["id"] for o in result[2]["observations"]) == ["CMY", "RGB"]
    assert "2 of 3 image(s) skipped" in proc.stderr


def test_max_size_lets_a_larger_still_through_with_the_camera_model_scaled(tmp_path):
    a, _ = rendered(tmp_path)
    large = tmp_path / "large.png"
    cv2.imwrite(str(large), cv2.resize(cv2.imread(str(a)), (1280, 960), interpolation=cv2.INTER_NEAREST))
    proc = envid("detect", str(large), str(a), "--max-size", "1280x960", "--json")
    assert proc.returncode == 0, proc.stderr
    big, small = ({o["id"]: o for o in entry["observations"]} for entry in json.loads(proc.stdout)["images"])
    assert sorted(big) == sorted(small) == ["CMY", "RGB"]
    for lid in big:  # the same scene at twice the resolution: the same ranges and bearings
        assert big[lid]["range_m"] == pytest.approx(small[lid]["range_m"], rel=0.03)
        assert big[lid]["bearing_rad"] == pytest.approx(small[lid]["bearing_rad"], abs=0.01)
    assert envid("detect", str(a), "--max-size", "big").returncode == 2
