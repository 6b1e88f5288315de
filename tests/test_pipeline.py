"""The pipeline: time alignment of odometry and measurements, frame handling, identification."""

import math
from collections import deque

import numpy as np
import pytest

from agent.config_files import CONFIG_DIR
from agent.method.identify import MapIndex
from agent.models.robot_profile import load_robot_profile
from agent.models.world import load_world
from agent.runtime.pipeline import Pipeline, _interpolate
from agent.runtime.settings import load_agent_config, with_setting
from agent.types import CameraFrame, ExplorationStatus, Observation, OdometrySample
from tests.robot_stream import stream

CONFIG = load_agent_config()
PROFILE = load_robot_profile("sdr4x")
WORLDS = [load_world(CONFIG_DIR / "worlds" / f"sdr4x_{c}.yaml") for c in "abcdefghij"]


def stored():
    return MapIndex.from_maps([(i + 1, w.as_map(0.05)) for i, w in enumerate(WORLDS)])


def test_interpolation_is_linear_and_wraps_the_angle():
    samples = deque([OdometrySample(0, 0.0, 0.0, math.pi - 0.1),
                     OdometrySample(100, 1.0, 2.0, -math.pi + 0.1)])
    mid = _interpolate(samples, 50)
    assert (mid.x_m, mid.y_m) == pytest.approx((0.5, 1.0))
    assert abs(abs(mid.theta_rad) - math.pi) < 1e-9  # through ±π, not through 0
    assert _interpolate(samples, 500).x_m == 1.0 and _interpolate(samples, -5).x_m == 0.0


@pytest.mark.parametrize("world_index", [0, 3, 7])
def test_identifies_the_world_from_a_stream(world_index):
    rng = np.random.default_rng(world_index)
    pipe = Pipeline(CONFIG, PROFILE, None, stored())
    assert pipe.estimate.state == "undefined"
    batch, last = [], 0
    for t_us, message in stream(WORLDS[world_index], rng, duration_s=40.0):
        batch.append(message)
        if t_us - last >= 33_000:  # a 30 Hz loop
            pipe.step(batch, t_us)
            batch, last = [], t_us
    pipe.step(batch, last + 1_000_000)
    est = pipe.estimate
    assert est.state == "identified" and est.env_name == WORLDS[world_index].name
    assert est.n_matched == 6
    assert pipe.counters.observations_late == 0
    assert pipe.counters.odometry > 1900


def test_a_measurement_is_placed_at_its_own_time():
    """Observations stamped between two odometry samples see the interpolated pose."""
    pipe = Pipeline(CONFIG, PROFILE, None, stored())
    cov = np.diag([1e-4, 1e-6])
    odo = [OdometrySample(t, t * 2e-7, 0.0, 0.0) for t in range(0, 2_000_001, 20_000)]  # 0.2 m/s along x
    # The landmark is at x = 2.1: seen from x = 0.06, 0.08 and 0.1 (t = 0.3, 0.4, 0.5 s) it is
    # admitted at its third sighting.
    seen = [Observation("RGB", 2.1 - t * 2e-7, 0.0, cov, t) for t in (300_010, 400_010, 500_010)]
    pipe.step(odo[:10], 180_000)
    pipe.step([*seen, *odo[10:]], 2_000_000)
    pipe.step([], 3_000_000)
    lm = pipe.current_map()
    assert lm.ids == ("RGB",)
    assert lm.means_m[0, 0] == pytest.approx(2.1, abs=0.005)


def test_late_and_unaligned_measurements_are_counted_not_lost():
    config = with_setting(CONFIG, "admission.min_sightings", "1")
    pipe = Pipeline(config, PROFILE, None, stored())
    cov = np.diag([1e-4, 1e-6])
    pipe.step([OdometrySample(t, 0.0, 0.0, 0.0) for t in range(0, 1_000_001, 20_000)], 1_000_000)
    pipe.step([Observation("RGB", 2.0, 0.0, cov, 100_000)], 1_000_000)  # behind the filter
    pipe.step([Observation("GBY", 2.0, 0.5, cov, 5_000_000)], 1_100_000)  # no odometry covers it
    assert pipe.counters.observations_unaligned == 0  # it waits measurement_wait_ms after arrival
    pipe.step([], 1_600_000)
    assert pipe.counters.observations_late == 1
    assert pipe.counters.observations_unaligned == 1
    assert set(pipe.current_map().ids) == {"RGB", "GBY"}


def test_one_frame_per_step_at_most_one_waits_and_bad_frames_are_counted():
    class CountingDetector:
        palette = None

        def __init__(self):
            self.stamps = []

        def detect_frame(self, frame, head):
            from agent.method.vision import decode_frame
            self.stamps.append(frame.stamp_us)
            decode_frame(frame.encoded, 320, 240)
            return []

    detector = CountingDetector()
    pipe = Pipeline(CONFIG, PROFILE, detector, stored())
    frames = [CameraFrame(t, encoded=b"\xff\xd8garbage") for t in (10, 30, 20)]
    result = pipe.step(frames, 40)
    assert detector.stamps == [20]  # the oldest is dropped, 20 is detected, 30 waits
    assert pipe.counters.frames == 3 and pipe.counters.frames_dropped == 1
    assert pipe.counters.frames_bad == 1 and result.frame_errors
    pipe.step([], 45)
    assert detector.stamps == [20, 30] and pipe.counters.frames_dropped == 1
    pipe.step([CameraFrame(50, encoded=b"x")], 55)
    pipe.step([], 60)
    assert detector.stamps == [20, 30, 50]
