"""The pipeline: time alignment of odometry and measurements, frame handling, identification."""

import dataclasses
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


COV = np.diag([1e-4, 1e-6])


def still(t0_us: int, t1_us: int, x_m: float = 0.0) -> list[OdometrySample]:
    """50 Hz odometry of a robot standing at (x_m, 0), stamped t0 ≤ t < t1."""
    return [OdometrySample(t, x_m, 0.0, 0.0) for t in range(t0_us, t1_us, 20_000)]


@pytest.mark.parametrize(("field", "value", "reason"), [
    ("cov_rb", np.diag([1e30, 1e-4]), "observation_variance"),
    ("cov_rb", np.diag([1e18, 1e-4]), "observation_variance"),
    ("cov_rb", np.diag([1e-4, 1e24]), "observation_variance"),
    ("cov_rb", np.diag([1e-30, 1e-4]), "observation_variance"),
    ("cov_rb", np.array([[1e-4, 1e-2], [1e-2, 1e-4]]), "observation_variance"),
    ("range_m", 1e6, "observation_range"),
    ("range_m", 0.0, "observation_range"),
    ("bearing_rad", 40.0, "observation_bearing"),
    ("bearing_rad", math.nan, "observation_bearing"),
    ("landmark_id", "", "observation_id"),
    ("landmark_id", "Z" * 17, "observation_id"),
    ("landmark_id", "RG\x00", "observation_id"),
    ("stamp_us", 10**13, "observation_stamp_ahead"),  # a year ahead of the odometry
])
def test_an_absurd_observation_field_is_dropped_and_counted(field, value, reason):
    from dataclasses import replace
    config = with_setting(CONFIG, "admission.min_sightings", "1")
    pipe = Pipeline(config, PROFILE, None, stored())
    pipe.step(still(0, 1_000_000), 1_000_000)
    bad = replace(Observation("RGB", 2.0, 0.1, COV, 500_000), **{field: value})
    pipe.step([bad], 1_000_000)
    pipe.step(still(1_000_000, 2_000_000), 2_000_000)
    assert pipe.counters.dropped == {reason: 1}
    assert len(pipe.current_map()) == 0 and pipe.mapper.health().invalid == 0


def test_a_palette_allows_only_its_ids():
    from agent.models.palette import load_palette
    config = with_setting(CONFIG, "admission.min_sightings", "1")
    pipe = Pipeline(config, PROFILE, None, stored(), palette=load_palette(robot="sdr4x"))
    pipe.step(still(0, 1_000_000), 1_000_000)
    pipe.step([Observation(code, 2.0, 0.1, COV, 500_000) for code in ("RGB", "RGR", "XYZ")], 1_000_000)
    pipe.step(still(1_000_000, 2_000_000), 2_000_000)
    assert pipe.counters.dropped == {"observation_id": 2} and pipe.current_map().ids == ("RGB",)


def test_head_angles_outside_the_joint_limits_are_dropped():
    from agent.types import HeadState
    pipe = Pipeline(CONFIG, PROFILE, None, stored())
    pan_hi = PROFILE.head.pan_limits_rad[1]
    pipe.step([HeadState(0, 0.0, 0.1), HeadState(1, pan_hi + 1.0, 0.1), HeadState(2, 0.0, math.inf)], 0)
    assert pipe.counters.dropped == {"head_angles": 2}
    assert pipe._head_at(2).stamp_us == 0


def test_a_landmark_enters_the_map_only_after_consistent_sightings():
    pipe = Pipeline(CONFIG, PROFILE, None, stored())  # admission.min_sightings: 3
    pipe.step(still(0, 1_000_000), 1_000_000)
    # Two sightings of RGB, then one 1 m off: it starts afresh and is not admitted ...
    seen = [Observation("RGB", r, 0.0, COV, t) for r, t in ((2.0, 600_000), (2.0, 700_000), (3.0, 800_000))]
    pipe.step([*seen, *still(1_000_000, 1_500_000)], 1_500_000)
    assert len(pipe.current_map()) == 0 and pipe.admission.counters.inconsistent == 1
    # ... until two more agree with the last one.
    more = [Observation("RGB", 3.0, 0.0, COV, t) for t in (1_600_000, 1_700_000)]
    pipe.step([*more, *still(1_500_000, 2_500_000)], 2_500_000)
    assert pipe.current_map().ids == ("RGB",)
    assert pipe.current_map().means_m[0, 0] == pytest.approx(3.0, abs=0.01)


def flood(pipe: Pipeline, steps: int, genuine: tuple[str, ...], junk_per_step: int) -> None:
    """10 Hz steps of still odometry, `junk_per_step` one-off ids and a sighting of each genuine id."""
    rng = np.random.default_rng(12)
    for k in range(steps):
        t = k * 100_000
        junk = [Observation(f"junk{k}-{i}", float(rng.uniform(0.5, 5.0)), float(rng.uniform(-1, 1)), COV, t + 10)
                for i in range(junk_per_step)]
        real = [Observation(lid, 2.0, 0.2 * j - 0.4, COV, t + 50) for j, lid in enumerate(genuine)]
        pipe.step([*still(t, t + 100_000), *junk, *real], t + 100_000)
        assert pipe.admission.tentative <= pipe.config.admission.max_tentative
    pipe.step(still(steps * 100_000, steps * 100_000 + 1_000_000), steps * 100_000 + 1_000_000)


GENUINE = ("RGB", "GBY", "BYM", "YMC", "MCR")


def test_a_flood_of_new_ids_keeps_the_tentative_buffer_bounded_and_the_filter_small():
    """2·10⁴ ids seen once each (2000 a second) found nothing; genuine landmarks seen among them at
    10 Hz still get in."""
    pipe = Pipeline(CONFIG, PROFILE, None, stored())
    flood(pipe, 100, GENUINE, 200)
    assert pipe.current_map().ids == GENUINE
    c = pipe.admission.counters
    assert c.admitted == 5 and c.evicted >= 20_000 - pipe.config.admission.max_tentative
    assert pipe.mapper.x.size == 3 + 2 * 5  # the filter state never held a junk landmark


def test_the_map_holds_at_most_max_landmarks():
    pipe = Pipeline(with_setting(CONFIG, "admission.max_landmarks", "3"), PROFILE, None, stored())
    flood(pipe, 10, GENUINE, 0)
    assert pipe.current_map().ids == GENUINE[:3]
    assert pipe.admission.counters.map_full == 2 * 8  # the other two, from their third sighting on


def test_one_outlier_stamp_does_not_latch_the_odometry():
    """One ODOMETRY a year ahead (or a reordered one) is dropped; the genuine stream goes on at once."""
    pipe = Pipeline(CONFIG, PROFILE, None, stored())
    pipe.step(still(0, 1_000_000), 1_000_000)
    year_us = 365 * 86400 * 10**6
    pipe.step([OdometrySample(year_us, 0.0, 0.0, 0.0), *still(1_000_000, 2_000_000),
               OdometrySample(1_970_000, 0.0, 0.0, 0.0), *still(2_000_000, 3_000_000)], 3_000_000)
    assert pipe.counters.odometry == 150
    assert pipe.counters.dropped == {"odometry_time_ahead": 1} and pipe.counters.odometry_out_of_order == 1
    assert pipe.session == 1 and pipe.counters.reboots == 0


def test_an_outlier_seconds_ahead_neither_latches_the_odometry_nor_passes_it_for_a_reboot():
    """A fuzzed ODOMETRY stamped 7 s ahead, where the robot stood, was accepted; the genuine
    stream behind it was then "out of order" and, three samples later, a reboot: a new map."""
    pipe = Pipeline(CONFIG, PROFILE, None, stored())
    pipe.step(still(0, 1_000_000), 1_000_000)
    pipe.step([OdometrySample(8_000_000, 0.0, 0.0, 0.0), *still(1_000_000, 2_000_000)], 2_000_000)
    assert pipe.session == 1 and pipe.counters.reboots == 0
    assert pipe.counters.odometry == 100 and pipe.counters.dropped == {"odometry_gap_unconfirmed": 1}
    assert pipe.robot_clock.last.stamp_us == 1_980_000


def test_a_gap_the_next_samples_continue_is_taken_in_the_same_session():
    pipe = Pipeline(CONFIG, PROFILE, None, stored())
    pipe.step(still(0, 1_000_000), 1_000_000)
    pipe.step(still(5_000_000, 6_000_000), 6_000_000)  # 4 s of lost odometry
    assert pipe.session == 1 and pipe.counters.odometry == 100 and pipe.robot_clock.last.stamp_us == 5_980_000


def test_an_impossible_odometry_jump_is_dropped_and_a_lasting_one_starts_a_new_map():
    pipe = Pipeline(CONFIG, PROFILE, None, stored())
    pipe.step(still(0, 1_000_000), 1_000_000)
    pipe.step([OdometrySample(1_000_000, 1e6, 0.0, 0.0), *still(1_020_000, 2_000_000)], 2_000_000)
    assert pipe.counters.dropped == {"odometry_too_fast": 1} and pipe.session == 1
    result = pipe.step(still(2_000_000, 2_100_000, x_m=50.0), 2_100_000)  # the firmware re-zeroed its odometry
    assert result.new_session == "odometry_jump" and pipe.session == 2 and pipe.counters.odometry_jumps == 1


def test_a_reboot_starts_a_new_map_session():
    """The robot clock goes back to 0: after three agreeing samples the old map is dropped and the
    new stream is taken at once (observations on it are neither late nor lost)."""
    config = with_setting(CONFIG, "admission.min_sightings", "1")
    pipe = Pipeline(config, PROFILE, None, stored())
    pipe.step([*still(0, 5_000_000), Observation("RGB", 2.0, 0.0, COV, 4_000_000)], 5_000_000)
    assert pipe.current_map().ids == ("RGB",)
    results = [pipe.step(still(t, t + 20_000), 5_000_000 + t) for t in range(0, 200_000, 20_000)]
    assert [r.new_session for r in results] == ["", "", "reboot", *[""] * 7]
    assert (pipe.session, pipe.counters.reboots) == (2, 1) and len(pipe.current_map()) == 0
    pipe.step([Observation("GBY", 2.0, 0.0, COV, 150_000), *still(200_000, 1_000_000)], 6_000_000)
    assert pipe.current_map().ids == ("GBY",) and pipe.counters.observations_late == 0


def test_reset_clears_the_odometry_history():
    pipe = Pipeline(CONFIG, PROFILE, None, stored())
    pipe.step(still(0, 10_000_000), 10_000_000)
    pipe.reset()
    pipe.step(still(0, 1_000_000), 11_000_000)  # a new robot, its clock from 0: taken at once
    assert pipe.counters.odometry == 550 and pipe.counters.odometry_out_of_order == 0
    assert pipe.counters.reboots == 0 and pipe.session == 2


def test_a_stray_finished_status_does_not_end_exploration():
    """intake.finished_confirmations (2) statuses in a row standing intake.finished_hold_s (2 s),
    after intake.min_exploration_s (10 s)."""
    pipe = Pipeline(CONFIG, PROFILE, None, stored())
    pipe.step([*still(0, 12_000_000), ExplorationStatus(11_000_000, False)], 12_000_000)
    assert not pipe.step([ExplorationStatus(11_500_000, True)], 12_000_000).exploration_finished
    assert not pipe.step([ExplorationStatus(12_000_000, False)], 12_000_000).exploration_finished
    early = Pipeline(CONFIG, PROFILE, None, stored())
    early.step([*still(0, 5_000_000), ExplorationStatus(1, True), ExplorationStatus(2, True)], 5_000_000)
    assert not early.exploration_finished  # a map of 5 s is not an explored place
    # a burst of them at one time is not yet a finished exploration: it has not stood
    assert not pipe.step([ExplorationStatus(12_500_000, True), ExplorationStatus(13_000_000, True)],
                         12_000_000).exploration_finished
    assert not pipe.step([ExplorationStatus(14_000_000, True)], 13_900_000).exploration_finished
    assert pipe.step([ExplorationStatus(14_100_000, True)], 14_000_000).exploration_finished


def test_finished_statuses_contradicted_within_the_hold_do_not_end_exploration():
    """A fuzzed burst of valid-CRC finished=1 statuses between two genuine ones auto-learned a
    map of an exploration still under way."""
    pipe = Pipeline(CONFIG, PROFILE, None, stored())
    pipe.step(still(0, 12_000_000), 12_000_000)
    for t_us in range(12_000_000, 30_000_000, 1_000_000):
        genuine = ExplorationStatus(t_us, False)
        forged = [ExplorationStatus(t_us, True)] * 5
        assert not pipe.step([genuine, *forged], t_us).exploration_finished
        assert not pipe.step([*forged], t_us + 900_000).exploration_finished


def test_intake_and_admission_settings_are_validated():
    from agent.errors import ConfigError
    assert with_setting(CONFIG, "intake.max_range_m", "6").intake.max_range_m == 6.0
    for key, value in (("intake.min_range_sigma_m", "10"), ("admission.min_sightings", "0"),
                       ("intake.new_clock_samples", "1"), ("admission.max_landmarks", "-1")):
        with pytest.raises(ConfigError, match=key.split(".")[1]):
            with_setting(CONFIG, key, value)


def test_a_sighting_without_a_proper_covariance_is_refused_not_raised():
    """A range next to zero seen from a pose known exactly (the map's start) gives a map covariance
    that is singular or, after round-off, indefinite: `Singular matrix` escaped a step in a fuzz
    run, and an indefinite one became a tentative landmark."""
    from agent.method.landmark_admission import LandmarkAdmission, sighting_in_map

    admission = LandmarkAdmission()
    mean, cov = sighting_in_map((0.0, 0.0, 0.0), np.zeros((3, 3)), 1e-200, 0.3, np.diag([1e-4, 1e-4]))
    assert not admission.offer("RGB", mean, cov, 0, 0, 13.8)
    assert admission.tentative == 0 and admission.counters.degenerate == 1
    good_mean, good_cov = sighting_in_map((0.0, 0.0, 0.0), np.zeros((3, 3)), 2.0, 0.3, np.diag([1e-4, 1e-4]))
    assert not admission.offer("RGB", good_mean, good_cov, 1, 0, 13.8) and admission.tentative == 1


@pytest.mark.parametrize("classes", [("Y",), ("Y", "B")])
def test_ambiguous_sightings_map_the_world_as_unique_ids_do(classes):
    """A sender that reports only a class (one for all landmarks, or two alternating): each of the
    link's observations of one stamp is associated with the others, new ones are admitted by
    class and position, and the map has the world's landmarks, named <class>#<k>, where unique
    ids put them."""
    world = WORLDS[3]
    class_of = {lid: classes[k % len(classes)] for k, lid in enumerate(world.ids())}
    unique, classed = Pipeline(CONFIG, PROFILE, None, stored()), Pipeline(CONFIG, PROFILE, None, stored())
    frames = []
    associate = classed.mapper.associate
    classed.mapper.associate = lambda frame: frames.append(frame) or associate(frame)  # type: ignore[method-assign]
    batch, last = [], 0
    for t_us, message in stream(world, np.random.default_rng(3), duration_s=40.0):
        batch.append(message)
        if t_us - last >= 33_000:
            unique.step(batch, t_us)
            classed.step([dataclasses.replace(m, landmark_id=class_of[m.landmark_id], class_id=class_of[m.landmark_id])
                          if isinstance(m, Observation) else m for m in batch], t_us)
            batch, last = [], t_us
    want, got = unique.current_map(), classed.current_map()
    assert len(got) == len(want) == 6 and classed.admission.counters.admitted == 6
    assert sorted(got.classes) == sorted(class_of.values())
    assert all(lid.startswith(f"{cls}#") for lid, cls in zip(got.ids, got.classes, strict=True))
    apart_m = np.linalg.norm(got.means_m[:, None] - want.means_m[None], axis=-1)
    assert sorted(apart_m.argmin(axis=1).tolist()) == list(range(6))  # one each
    assert apart_m.min(axis=1).max() < 0.05
    assert all(len({obs.stamp_us for obs in frame}) == 1 for frame in frames if frame)  # one stamp a frame ...
    assert max(map(len, frames)) >= 3  # ... with all its observations, though each came alone
    counters = classed.mapper.health().association
    assert counters["ambiguous"] == classed.counters.observations
    assert counters["nearest_neighbour"] + counters["joint"] > 0.95 * counters["ambiguous"]
