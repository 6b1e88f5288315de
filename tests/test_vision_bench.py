"""The detector benchmark's frames, and the plain baseline giving the same answers."""

import pytest

from agent.bench import GROUPS
from agent.bench.detect import RESOLUTIONS, bench_frames, median_ms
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


def test_median_ms_times_a_call_and_groups_are_registered():
    frames = bench_frames("aibo", n_frames=1)
    calls = []
    ms = median_ms(lambda *args: calls.append(args), frames, repeats=3)
    assert len(calls) == 4 and 0 <= ms < 5
    assert GROUPS["detect_ms"] == "agent.bench.detect:run"
    assert GROUPS["detect_plain_ms"] == "agent.bench.detect_plain:run"
