"""The detector benchmark's frames, and the plain baseline giving the same answers."""

import numpy as np
import pytest

from agent.bench import GROUPS
from agent.bench import detect as detect_bench
from agent.bench.detect import RESOLUTIONS, bench_frames
from agent.bench.detect_plain import PlainDetector
from agent.method.vision import LandmarkDetector
from agent.models.palette import load_palette
from agent.models.robot_profile import load_robot_profile


@pytest.mark.parametrize("key, robot", sorted(RESOLUTIONS.items()))
def test_bench_frames_hold_four_landmarks_and_both_pipelines_agree(key, robot):
    profile, palette = load_robot_profile(robot), load_palette(robot=robot)
    fast, plain = LandmarkDetector(profile, palette), PlainDetector(profile, palette)
    for image, pan, tilt in bench_frames(robot, n_frames=3):
        assert f"{image.shape[1]}x{image.shape[0]}" == key
        a = sorted(fast.detect(image, pan, tilt), key=lambda o: o.landmark_id)
        b = sorted(plain.detect(image, pan, tilt), key=lambda o: o.landmark_id)
        assert [o.landmark_id for o in a] == [o.landmark_id for o in b] == ["BRG", "CYM", "RGB", "YMC"]
        for x, y in zip(a, b, strict=True):
            assert x.range_m == pytest.approx(y.range_m, rel=0.03)
            assert x.bearing_rad == pytest.approx(y.bearing_rad, abs=2e-3)


def test_the_detect_bench_times_the_resolutions_in_turn_after_an_untimed_round(monkeypatch):
    """Timed one after another, a first call's costs or a burst of load landed on one resolution
    (176×144 once came out slower than 320×240)."""
    calls = []

    class Counting(LandmarkDetector):
        def detect(self, image, pan_rad=0.0, tilt_rad=0.0, stamp_us=0):
            calls.append(f"{image.shape[1]}x{image.shape[0]}")
            return []

    def frames(robot, n_frames=2):
        cam = load_robot_profile(robot).camera
        return [(np.zeros((cam.height_px, cam.width_px, 3), np.uint8), 0.0, 0.0)] * n_frames

    monkeypatch.setattr(detect_bench, "bench_frames", frames)
    monkeypatch.setattr(detect_bench, "REPEATS", 3)
    out = detect_bench.timings(Counting)
    one_round = [key for key in RESOLUTIONS for _ in range(2)]
    assert calls == one_round * (1 + 3)  # the warm-up round, then three timed rounds
    assert set(out) == {*RESOLUTIONS, "cpu_ms", "cvtcolor_cpu_ms"}
    assert set(out["cpu_ms"]) == set(out["cvtcolor_cpu_ms"]) == set(RESOLUTIONS)
    assert all(out[key] >= 0 and out["cpu_ms"][key] >= 0 and out["cvtcolor_cpu_ms"][key] >= 0 for key in RESOLUTIONS)


def test_the_detect_groups_are_registered():
    assert GROUPS["detect_ms"] == "agent.bench.detect:run"
    assert GROUPS["detect_plain_ms"] == "agent.bench.detect_plain:run"
