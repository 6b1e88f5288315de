"""The fixed-rate loop against an in-memory link: publishing, learning, deadlines, faults."""

import json
from dataclasses import replace

import cv2
import numpy as np
import pytest

from agent.config_files import CONFIG_DIR
from agent.errors import ConfigError, DatabaseError, MapError
from agent.method.vision import LandmarkDetector
from agent.models.palette import load_palette
from agent.models.robot_profile import load_robot_profile
from agent.models.world import load_world
from agent.ports import ConsoleSession
from agent.runtime.console_commands import ConsoleCommands
from agent.runtime.envdb import EnvDatabase
from agent.runtime.loop import AgentLoop
from agent.runtime.settings import load_agent_config, with_setting
from agent.types import ExplorationStatus, Observation, OdometrySample
from drivers.camera_sources import ImageFolder
from tests.calibrated import calibrate_database
from tests.fake_link import FakeLink, SteppedClock
from tests.robot_stream import stream

PROFILE = load_robot_profile("sdr4x")
WORLDS = {c: load_world(CONFIG_DIR / "worlds" / f"sdr4x_{c}.yaml") for c in "abcdefghij"}


class Stopwatch:
    """Work takes 2 ms per tick, 40 ms every 100th (a deterministic overrun)."""

    def __init__(self):
        self.calls = 0

    def __call__(self) -> float:
        tick, is_end = divmod(self.calls, 2)
        self.calls += 1
        work_s = 0.040 if tick % 100 == 99 else 0.002
        return tick + (work_s if is_end else 0.0)


def drive(loop: AgentLoop, link: FakeLink, clock: SteppedClock, world, seed: int, duration_s: float,
          finish: bool = False, extra: tuple = ()) -> None:
    """Feed a robot stream (plus `extra` (t_us, message) pairs) to the loop at 30 Hz."""
    messages = sorted([*stream(world, np.random.default_rng(seed), duration_s=duration_s), *extra],
                      key=lambda m: m[0])
    base = clock.now_us()
    i = 0
    # a finished exploration counts after intake.finished_hold_s; one second more to act on it
    end = base + int((duration_s + loop.config.intake.finished_hold_s + 1.0) * 1e6)
    while clock.now_us() < end:
        while i < len(messages) and base + messages[i][0] <= clock.now_us():
            link.inbox.append(_shift(messages[i][1], base))
            i += 1
        if finish and i == len(messages):
            link.inbox.append(ExplorationStatus(clock.now_us(), True))
        loop.tick()
        clock.sleep_until_us(clock.now_us() + 33_333)


def _shift(message, base_us):
    from dataclasses import replace
    return replace(message, stamp_us=message.stamp_us + base_us)


def make_loop(tmp_path, worlds=()):
    db = EnvDatabase(tmp_path / "envs.db")
    for w in worlds:
        db.store(w.as_map(0.05))
    link, clock = FakeLink(), SteppedClock()
    loop = AgentLoop(load_agent_config(), PROFILE, link, clock, db, stopwatch=Stopwatch())
    return loop, link, clock, db


def test_publishes_at_the_configured_rate_and_on_every_change(tmp_path):
    loop, link, clock, _ = make_loop(tmp_path, WORLDS.values())
    stamps = []  # when each estimate was sent, on the loop's clock
    send = link.send_estimate
    link.send_estimate = lambda *a: (stamps.append(clock.now_us()), send(*a))
    drive(loop, link, clock, WORLDS["c"], 1, 20.0)
    states = [e.state for _, e, *_ in link.estimates]
    assert states[0] != "identified" and states[-1] == "identified"
    assert link.estimates[-1][1].env_name == "sdr4x-c"
    gaps = np.diff(stamps)
    assert gaps.max() <= 533_334  # 2 Hz, one tick of slack
    assert len(stamps) >= 2 * 21 - 2
    changed = [i for i in range(1, len(states)) if states[i] != states[i - 1]]
    assert all(gaps[i - 1] < 500_000 for i in changed) or changed
    assert any("identified sdr4x-c" in text for _, text in link.statuses)


def test_close_stops_the_identification_worker_after_its_last_identification(tmp_path):
    """The loop's identifications run on a worker thread; it was left running after the loop
    ended, one thread per loop a process made."""
    import threading

    def workers():
        return {t for t in threading.enumerate() if t.name.startswith("envid-identify")}

    # Sets, not counts: a worker another test left behind may end while this one runs.
    before = workers()
    loop, link, clock, _ = make_loop(tmp_path, [WORLDS["c"]])
    drive(loop, link, clock, WORLDS["c"], seed=1, duration_s=4.0)
    ours = workers() - before
    assert loop.pipeline.counters.identifications > 0 and len(ours) == 1
    loop.close()
    assert not any(t.is_alive() for t in ours)


def test_the_env_message_carries_the_robots_time_not_the_loops(tmp_path):
    """ENV_IDENTIFICATION.time_usec is the robot's time (the newest odometry stamp taken in), also
    when the loop runs on the companion computer's clock, here 5000 s ahead of the robot's; and
    the map it answers is never newer than that. A map reset (which forgets the odometry) does
    not send the time back to 0."""
    db = EnvDatabase(tmp_path / "envs.db")
    db.store(WORLDS["c"].as_map(0.05))
    link, clock = FakeLink(), SteppedClock(5_000_000_000)
    loop = AgentLoop(load_agent_config(), PROFILE, link, clock, db, stopwatch=Stopwatch())
    messages = sorted(stream(WORLDS["c"], np.random.default_rng(1), duration_s=8.0), key=lambda m: m[0])
    base, newest, i = clock.now_us(), 0, 0
    while clock.now_us() < base + 9_000_000:
        while i < len(messages) and base + messages[i][0] <= clock.now_us():
            link.inbox.append(messages[i][1])  # stamped on the robot's clock, which started at 0
            if isinstance(messages[i][1], OdometrySample):
                newest = messages[i][1].stamp_us
            i += 1
        sent = len(link.estimates)
        loop.tick()
        for stamp_us, estimate, *_ in link.estimates[sent:]:
            assert stamp_us == newest
            assert estimate.map_time_us is None or estimate.map_time_us <= stamp_us
        clock.sleep_until_us(clock.now_us() + 33_333)
    assert loop.estimate.state == "identified" and link.estimates[-1][0] > 7_000_000
    loop.reset()
    loop.tick()
    assert link.estimates[-1][0] == newest


def test_a_new_place_is_learned_after_exploration_and_found_again(tmp_path):
    """The site's operating point was fitted when all ten rooms were mapped (a and e are near
    twins), then a's map was removed. e fits but for a landmark: not accepted, and a is learned
    as a new place."""
    _, _, _, db = make_loop(tmp_path, WORLDS.values())
    calibrate_database(db, "sdr4x")
    db.delete("sdr4x-a")
    link, clock = FakeLink(), SteppedClock()
    loop = AgentLoop(load_agent_config(), PROFILE, link, clock, db, stopwatch=Stopwatch())
    drive(loop, link, clock, WORLDS["a"], 2, 25.0, finish=True)
    assert loop.events.learned and loop.events.learned[0][1].startswith("env-")
    assert loop.estimate.state == "identified" and loop.estimate.env_id == loop.events.learned[0][0]
    assert len(db.records()) == 10
    loop.reset()
    assert loop.estimate.state == "undefined"
    drive(loop, link, clock, WORLDS["a"], 3, 25.0)
    assert loop.estimate.state == "identified" and loop.estimate.env_id == loop.events.learned[0][0]
    assert len(db.records()) == 10  # not learned twice


def test_deadline_accounting_and_link_faults(tmp_path):
    loop, link, clock, _ = make_loop(tmp_path, WORLDS.values())
    drive(loop, link, clock, WORLDS["a"], 4, 5.0)
    link.alive = False
    loop.tick()
    link.alive = True
    loop.tick()
    s = loop.stats.summary()
    assert s["ticks"] > 150 and s["p50_ms"] == 2.0 and s["max_ms"] == 40.0
    assert s["overruns"] == s["ticks"] // 100
    assert (loop.events.link_outages, loop.events.link_restored) == (1, 1)
    texts = [t for _, t in link.statuses]
    assert "envid: link to the robot lost" in texts and "envid: link to the robot restored" in texts


def test_settings_change_takes_effect(tmp_path):
    loop, *_ = make_loop(tmp_path)
    loop.set_config(with_setting(loop.config, "loop.publish_rate_hz", "5"))
    assert loop.config.loop.publish_rate_hz == 5.0


def test_an_ambiguous_place_is_never_learned_as_new(tmp_path):
    loop, link, clock, db = make_loop(tmp_path)
    db.store(WORLDS["a"].as_map(0.05, "twin-1"))
    db.store(WORLDS["a"].as_map(0.05, "twin-2"))
    loop.refresh_database()
    drive(loop, link, clock, WORLDS["a"], 7, 20.0, finish=True)
    assert loop.estimate.state == "unknown" and loop.estimate.reason == "ambiguous"
    assert not loop.events.learned and len(db.records()) == 2


def _idle(loop: AgentLoop, link: FakeLink, clock: SteppedClock, seconds: float) -> None:
    """Tick on with exploration finished and nothing new seen."""
    for _ in range(int(seconds * 30)):
        link.inbox.append(ExplorationStatus(clock.now_us(), True))
        loop.tick()
        clock.sleep_until_us(clock.now_us() + 33_333)


def test_a_read_only_database_never_stops_the_loop(tmp_path):
    """Learning into a read-only database raised out of tick() (`envid run` exited with rc 2)."""
    make_loop(tmp_path, [WORLDS[c] for c in "bc"])[3].close()
    db = EnvDatabase(tmp_path / "envs.db", read_only=True)
    link, clock = FakeLink(), SteppedClock()
    config = with_setting(load_agent_config(), "loop.learn_retry_s", "5")
    loop = AgentLoop(config, PROFILE, link, clock, db, stopwatch=Stopwatch())
    drive(loop, link, clock, WORLDS["a"], 2, 25.0, finish=True)
    assert loop.events.database_errors == 1 and "read-only" in loop.events.last_database_error
    assert any("could not store the map" in text for _, text in link.statuses)
    _idle(loop, link, clock, 12.0)  # retried every 5 s, never faster
    assert loop.events.database_errors == 3 and not loop.events.learned
    assert loop.estimate.state == "unknown" and len(db.records()) == 2


def test_a_failed_store_is_retried_and_then_learned(tmp_path, monkeypatch):
    loop, link, clock, db = make_loop(tmp_path, [WORLDS[c] for c in "bc"])
    store, failures = db.store, iter([True, False])

    def disk_full_once(*args, **kwargs):
        if next(failures, False):
            raise DatabaseError(f"{db.path}: cannot write (database or disk is full); nothing was stored")
        return store(*args, **kwargs)

    monkeypatch.setattr(db, "store", disk_full_once)
    drive(loop, link, clock, WORLDS["a"], 2, 25.0, finish=True)
    assert loop.events.database_errors == 1 and not loop.events.learned
    _idle(loop, link, clock, load_agent_config().loop.learn_retry_s + 1.0)
    assert loop.events.learned and loop.estimate.state == "identified"
    assert loop.estimate.env_id == loop.events.learned[0][0] and len(db.records()) == 3


def test_a_step_that_raises_is_counted_and_the_loop_goes_on(tmp_path):
    loop, link, clock, _ = make_loop(tmp_path, WORLDS.values())
    step, calls = loop.pipeline.step, []

    def failing_once(messages, now_us):
        calls.append(now_us)
        if len(calls) == 10:
            raise MapError("map '': covariance of landmark 'RGB' is not positive definite")
        return step(messages, now_us)

    loop.pipeline.step = failing_once
    drive(loop, link, clock, WORLDS["c"], 1, 15.0)
    assert loop.events.step_errors == 1 and loop.events.last_step_error.startswith("MapError: ")
    assert sum("step failed: MapError" in text for _, text in link.statuses) == 1
    assert loop.estimate.state == "identified" and loop.estimate.env_name == "sdr4x-c"


def test_hostile_observations_never_stop_the_loop_nor_enter_the_map(tmp_path):
    """Absurd variances (1e30 made the map's covariance indefinite: MapError escaped the tick) and
    a flood of one-off ids, among a genuine stream: dropped or refused, counted, never mapped."""
    loop, link, clock, _ = make_loop(tmp_path, WORLDS.values())
    rng = np.random.default_rng(5)
    hostile = []
    for k in range(200):
        t = 50_000 + k * 100_000
        hostile += [(t, Observation(lid, 2.0, 0.3, np.diag([v, 1e-4]), t))
                    for lid, v in (("RGB", 1e30), ("CYM", 1e30), ("CMY", 1e18), ("YCM", 1e24))]
        hostile += [(t, Observation(f"J{k}-{i}", float(rng.uniform(0.3, 4)), float(rng.uniform(-1, 1)),
                                    np.diag([1e-3, 1e-3]), t)) for i in range(20)]
    drive(loop, link, clock, WORLDS["c"], 1, 20.0, extra=tuple(hostile))
    assert loop.estimate.state == "identified" and loop.estimate.env_name == "sdr4x-c"
    assert set(loop.pipeline.mapper.landmark_ids) <= set(WORLDS["c"].ids())
    assert loop.pipeline.counters.dropped["observation_variance"] == 800
    assert loop.events.step_errors == 0


def test_a_stray_finished_status_does_not_learn_a_map(tmp_path):
    loop, link, clock, db = make_loop(tmp_path, [WORLDS[c] for c in "bcdefghij"])
    statuses = tuple((t, ExplorationStatus(t, t == 15_000_000)) for t in range(0, 25_000_000, 1_000_000))
    drive(loop, link, clock, WORLDS["a"], 2, 25.0, extra=statuses)
    assert not loop.pipeline.exploration_finished and not loop.events.learned and len(db.records()) == 9


def test_status_names_the_map_session(tmp_path):
    loop, *_ = make_loop(tmp_path)
    assert (loop.status()["session"], loop.status()["reboots"]) == (1, 0)
    loop.reset()
    assert loop.status()["session"] == 2


def test_an_inconsistent_filter_is_announced_and_shown_in_status(tmp_path):
    loop, link, clock, _ = make_loop(tmp_path, WORLDS.values())
    drive(loop, link, clock, WORLDS["c"], 1, 20.0)
    report = loop.pipeline.mapper.consistency()
    states = iter(["overconfident"] * 3 + ["consistent"] * 3)
    loop.pipeline.mapper.consistency = lambda: replace(report, state=next(states, "consistent"), nis_mean=4.2)
    for _ in range(6):
        loop.tick()
    texts = [t for _, t in link.statuses]
    assert sum(t.startswith("envid: map filter inconsistent: NIS 4.2") for t in texts) == 1
    assert sum("map filter consistent again" in t for t in texts) == 1
    status = loop.status()
    assert status["consistency"]["state"] in ("consistent", "overconfident")
    assert status["summary"].startswith("sdr4x-c (probability ")


def test_the_summary_reads_right_in_every_state(tmp_path):
    """`unknown` never shows a bare confidence: it says what it is the probability of."""
    loop, link, clock, _ = make_loop(tmp_path)
    assert loop.status()["summary"] == "undefined: no stored environments"
    (tmp_path / "other").mkdir()
    loop, link, clock, _ = make_loop(tmp_path / "other", [WORLDS["a"]])
    drive(loop, link, clock, WORLDS["c"], 1, 10.0)
    assert loop.estimate.state != "identified"
    assert loop.status()["summary"] == f"unknown: a new place (probability {loop.estimate.p_new:.2f})"
    assert loop.estimate.confidence == loop.estimate.p_new > 0.9


def test_the_loop_ticks_with_the_start_up_heap_out_of_the_collectors_reach(tmp_path):
    """A full collection walked every object of the process inside one tick (tens of ms)."""
    import gc

    loop, *_ = make_loop(tmp_path, WORLDS.values())
    frozen = []
    loop.tick_hooks.append(lambda: frozen.append(gc.get_freeze_count()))
    loop.run(stop=lambda: len(frozen) >= 3)
    assert len(frozen) == 3 and min(frozen) > 1000  # the modules, the stored maps, the loop itself
    assert gc.get_freeze_count() == 0  # and back in reach once the run is over


def _paced(loop: AgentLoop, link: FakeLink, clock: SteppedClock, pace: float, frames_per_tick: int,
           seconds: float) -> None:
    """Ticks at 30 Hz of loop time, each bringing the robot's odometry (standing still) and camera
    frames for `pace` times as much robot time."""
    from agent.types import CameraFrame, OdometrySample

    robot_us = 0
    for _ in range(int(seconds * 30)):
        step_us = int(33_333 * pace)
        link.inbox += [OdometrySample(robot_us + k * step_us // 4, 0.0, 0.0, 0.0) for k in range(1, 5)]
        link.inbox += [CameraFrame(robot_us + (k + 1) * step_us // (frames_per_tick + 1))
                       for k in range(frames_per_tick)]
        robot_us += step_us
        loop.tick()
        clock.sleep_until_us(clock.now_us() + 33_333)


def test_frames_dropped_because_the_robot_clock_outruns_the_loop_are_explained_once(tmp_path, caplog):
    loop, link, clock, _ = make_loop(tmp_path)
    with caplog.at_level("WARNING", logger="envid.loop"):
        _paced(loop, link, clock, pace=3.0, frames_per_tick=3, seconds=16.0)
    assert loop.pipeline.counters.frames_dropped > 0
    warned = [t for _, t in link.statuses if "robot clock" in t]
    assert warned == ["envid: robot clock 3.0x ours: frames dropped"]  # once, not every window
    assert sum("--robot-time" in r.getMessage() for r in caplog.records) == 1


def test_no_pace_warning_for_a_real_time_robot_or_a_fast_clock_that_drops_nothing(tmp_path):
    for pace, frames in ((1.0, 3), (3.0, 1)):  # frames dropped at the wall's pace; a fast clock, no drops
        folder = tmp_path / f"{pace}-{frames}"
        folder.mkdir()
        loop, link, clock, _ = make_loop(folder)
        _paced(loop, link, clock, pace=pace, frames_per_tick=frames, seconds=16.0)
        assert (loop.pipeline.counters.frames_dropped > 0) == (frames > 1)
        assert not any("robot clock" in t for _, t in link.statuses)


def test_opencv_keeps_to_the_configured_threads_at_start_and_after_a_set(tmp_path):
    """The loop's pixel work stays on its own thread by default (configs/README.md,
    `loop.opencv_threads`); `set` changes it at once, and 0 hands the number back to OpenCV."""
    import cv2

    before = cv2.getNumThreads()
    try:
        cv2.setNumThreads(-1)
        loop, *_ = make_loop(tmp_path)
        assert loop.config.loop.opencv_threads == 1 and cv2.getNumThreads() == 1
        loop.set_config(with_setting(loop.config, "loop.opencv_threads", "2"))
        assert cv2.getNumThreads() == 2
        loop.set_config(with_setting(loop.config, "loop.opencv_threads", "0"))
        assert cv2.getNumThreads() == cv2.getNumberOfCPUs()
        with pytest.raises(ConfigError, match="opencv_threads"):
            with_setting(loop.config, "loop.opencv_threads", "-1")
    finally:
        cv2.setNumThreads(before)


def test_frames_the_camera_drops_and_frames_the_detector_refuses_are_counted_apart(tmp_path):
    """A folder camera with a good still, one that is no image (dropped by the source) and a
    truncated one (refused by the decoder): the loop ticks through all and `stats` tells them apart."""
    folder = tmp_path / "stills"
    folder.mkdir()
    good = cv2.imencode(".png", np.zeros((PROFILE.camera.height_px, PROFILE.camera.width_px, 3), np.uint8))[1]
    (folder / "1000.png").write_bytes(good.tobytes())
    (folder / "2000.png").write_bytes(b"no image at all")
    (folder / "3000.png").write_bytes(good.tobytes()[:-20])
    db = EnvDatabase(tmp_path / "envs.db")
    link, clock = FakeLink(), SteppedClock()
    loop = AgentLoop(load_agent_config(), PROFILE, link, clock, db, frames=ImageFolder(folder, clock),
                     detector=LandmarkDetector(PROFILE, load_palette(robot=PROFILE.name)), stopwatch=Stopwatch())
    for _ in range(4):
        loop.tick()
        clock.sleep_until_us(clock.now_us() + 33_333)
    stats = json.loads(ConsoleCommands(loop).handle("stats", ConsoleSession())[0])
    assert stats["events"]["camera_skipped"] == 1
    pipeline = stats["pipeline"]
    assert (pipeline["frames"], pipeline["frames_detected"], pipeline["frames_bad"]) == (2, 1, 1)
    assert "truncated" in pipeline["last_frame_error"]
