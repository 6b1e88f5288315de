"""Identification off the tick (agent/runtime/identifier.py): what the loop answers, when, and
that a slow identification never holds a tick up on the wall clock."""

import itertools
import threading
from dataclasses import replace

import numpy as np
import pytest

from agent.method.identify import identify
from agent.method.stochastic_map import LandmarkExport
from agent.runtime.identifier import Identifier, Snapshot
from agent.runtime.loop import AgentLoop
from agent.runtime.settings import load_agent_config
from agent.types import EnvEstimate
from tests.fake_link import FakeLink, SteppedClock
from tests.test_loop import PROFILE, WORLDS, Stopwatch, drive, make_loop

# What the fakes' snapshots hold: what identify reads is the fake's business, the map is made all the same.
NO_LANDMARKS = LandmarkExport((), np.zeros((0, 2)), np.zeros((0, 2, 2)), ())
# Generous: only reached when a test fails (a worker that never finishes), never a timing assertion.
HANG_S = 60.0


class Recording(Identifier):
    """An Identifier that keeps every snapshot it answered, with its answer."""

    def __init__(self, scheduling, identify_fn=identify):
        super().__init__(scheduling, identify_fn)
        self.answered: list[tuple[Snapshot, EnvEstimate]] = []

    def answer(self, snapshot: Snapshot) -> EnvEstimate:
        estimate = super().answer(snapshot)
        self.answered.append((snapshot, estimate))
        return estimate


def loop_with(tmp_path, identifier: Identifier) -> tuple[AgentLoop, FakeLink, SteppedClock]:
    db = make_loop(tmp_path, WORLDS.values())[3]
    link, clock = FakeLink(), SteppedClock()
    return AgentLoop(load_agent_config(), PROFILE, link, clock, db, stopwatch=Stopwatch(),
                     identifier=identifier), link, clock


def test_the_loop_answers_what_a_synchronous_identification_of_its_snapshot_answers(tmp_path):
    recording = Recording("lockstep")
    loop, link, clock = loop_with(tmp_path, recording)
    drive(loop, link, clock, WORLDS["c"], 1, 12.0)
    assert loop.estimate.state == "identified" and loop.estimate.env_name == "sdr4x-c"
    published = {e for _, e, *_ in link.estimates}
    answers = [e for _, e in recording.answered[1:]]  # the first: the empty map, at the start
    assert len(answers) > 20 and loop.estimate in answers and published <= {*answers, recording.answered[0][1]}
    for snapshot, estimate in recording.answered[1:]:
        alone = identify(snapshot.landmarks.landmark_map(), snapshot.index, snapshot.params, snapshot.views)
        assert estimate.map_time_us == snapshot.map_time_us is not None
        assert estimate == replace(alone, map_time_us=snapshot.map_time_us)
    # the map times are those of the robot's stream (odometry from loop time 0 on), in order
    times = [s.map_time_us for s, _ in recording.answered[1:]]
    assert times == sorted(times) and 0 < times[-1] <= clock.now_us()


def test_in_lockstep_an_answer_is_used_one_period_after_its_snapshot_however_slow_the_worker(tmp_path):
    """Same input, a fast and a slow identification: the same answers at the same ticks."""
    runs = []
    for delay_s in (0.0, 0.004):
        (tmp_path / f"d{delay_s}").mkdir()

        def slow(*args, delay_s=delay_s):
            threading.Event().wait(delay_s)
            return identify(*args)
        loop, link, clock = loop_with(tmp_path / f"d{delay_s}", Recording("lockstep", slow))
        used = []
        loop.tick_hooks.append(lambda loop=loop, used=used, clock=clock: used.append(
            (clock.now_us(), loop.pipeline.counters.identifications, loop.estimate)))
        drive(loop, link, clock, WORLDS["c"], 1, 8.0)
        runs.append((used, link.estimates))
    assert runs[0] == runs[1]
    period_us = 1e6 / load_agent_config().loop.identify_rate_hz
    used = runs[0][0]
    firsts = [t for (t, n, _), (_, m, _) in zip(used[1:], used, strict=False) if n != m]
    assert firsts and all(b - a >= period_us for a, b in itertools.pairwise(firsts))


def test_a_slow_identification_never_holds_a_tick_up_on_the_wall_clock(tmp_path):
    """It used to run inside the tick: a tick lasted as long as the identification."""
    release = threading.Event()

    def blocked(*args):
        # The worker's identifications only: the pipeline answers the empty map it starts with on
        # the loop's own thread, and a wait there would only hold the test up until HANG_S.
        if threading.current_thread() is not threading.main_thread():
            assert release.wait(HANG_S)
        return identify(*args)

    recording = Recording("realtime", blocked)
    loop, link, clock = loop_with(tmp_path, recording)
    initial = loop.estimate
    drive(loop, link, clock, WORLDS["c"], 1, 3.0)  # 5 s of ticks; the first snapshot stays in work
    assert loop.stats.ticks > 100 and loop.pipeline.identifier.busy
    assert loop.estimate is initial and loop.pipeline.counters.identifications == 0
    release.set()
    loop.pipeline.identifier._job[0].result(HANG_S)  # the worker is done
    link.estimates.clear()
    for _ in range(int(loop.config.loop.rate_hz)):  # a second of ticks: the answer, then the next
        loop.tick()
        clock.sleep_until_us(clock.now_us() + 33_333)
    assert loop.pipeline.counters.identifications >= 1 and loop.estimate is not initial
    snapshot, answer = recording.answered[1]  # [0]: the empty map, at the start
    assert answer in [e for _, e, *_ in link.estimates]
    assert answer.map_time_us == snapshot.map_time_us is not None


def test_an_answer_is_dropped_when_the_map_or_the_stored_maps_it_was_taken_of_are_replaced(tmp_path):
    loop, link, clock = loop_with(tmp_path, Recording("lockstep"))
    seen = []

    def replace_while_in_work():
        identifier = loop.pipeline.identifier
        if len(seen) == 0 and identifier.busy and clock.now_us() > 2e6:
            loop.refresh_database()  # learn or forget
            seen.append(identifier.busy)
        elif len(seen) == 1:  # the next tick took a snapshot against the new stored maps
            seen.append(identifier.busy)
            loop.reset()  # the robot was carried elsewhere
            seen.append((identifier.busy, loop.estimate.state))

    loop.tick_hooks.append(replace_while_in_work)
    drive(loop, link, clock, WORLDS["c"], 1, 4.0)
    assert seen == [False, True, (False, "undefined")]


def test_a_failing_identification_is_counted_as_a_step_fault_and_the_loop_goes_on(tmp_path):
    calls = []

    def failing_once(*args):
        calls.append(1)
        if len(calls) == 3:
            raise ValueError("identification broke")
        return identify(*args)

    loop, link, clock = loop_with(tmp_path, Identifier("lockstep", failing_once))
    drive(loop, link, clock, WORLDS["c"], 1, 12.0)
    assert loop.events.step_errors == 1 and loop.events.last_step_error == "ValueError: identification broke"
    assert loop.estimate.state == "identified" and loop.estimate.env_name == "sdr4x-c"


def test_the_schedulings_hand_answers_out_when_they_say(tmp_path):
    answer = EnvEstimate("undefined", None, None, 0.0, float("inf"), None, None, float("inf"), 0, 0, "x")
    release = threading.Event()

    def held(*args):
        assert release.wait(HANG_S)
        return answer

    snapshot = Snapshot(NO_LANDMARKS, None, None, None, 7)  # what identify reads is the fake's business
    inline = Identifier("inline", lambda *a: answer)
    inline.submit(snapshot, due_us=1e9)
    assert inline.take(0) == replace(answer, map_time_us=7)
    realtime = Identifier("realtime", held)
    realtime.submit(snapshot, due_us=0)
    assert realtime.take(10**9) is None and realtime.busy  # not ready: never waited for
    with pytest.raises(RuntimeError):
        realtime.submit(snapshot, due_us=0)
    release.set()
    lockstep = Identifier("lockstep", lambda *a: answer)
    lockstep.submit(snapshot, due_us=1000)
    lockstep._job[0].result(HANG_S)  # done, but not due
    assert lockstep.take(999) is None and lockstep.take(1000).map_time_us == 7 and not lockstep.busy
    realtime._job[0].result(HANG_S)
    assert realtime.take(0).map_time_us == 7


def test_every_snapshot_submitted_is_identified_even_when_dropped_before_it_starts():
    """A dropped snapshot still runs (its answer unused), and close waits for it: how many
    identifications a run made never depends on how fast the worker got to them."""
    answer = EnvEstimate("undefined", None, None, 0.0, float("inf"), None, None, float("inf"), 0, 0, "x")
    release = threading.Event()
    calls = []

    def held(*args):
        assert release.wait(HANG_S)
        calls.append(args)
        return answer

    snapshot = Snapshot(NO_LANDMARKS, None, None, None, 7)
    lockstep = Identifier("lockstep", held)
    lockstep.submit(snapshot, due_us=0)
    lockstep.drop()  # the first is still running
    lockstep.submit(snapshot, due_us=0)
    lockstep.drop()  # the second has not started: it is not cancelled either
    release.set()
    lockstep.close()
    assert len(calls) == 2 and not lockstep.busy


def test_lockstep_without_a_worker_thread_hands_the_same_answers_out_at_the_same_loop_times():
    """An evaluation's visit identifies on its own thread: handing each snapshot to a worker on
    another core and back cost a visit a third of its time, for the same answers."""
    answer = EnvEstimate("undefined", None, None, 0.0, float("inf"), None, None, float("inf"), 0, 0, "x")
    threads = []

    def recorded(*args):
        threads.append(threading.get_ident())
        return answer

    handed = []
    for worker_thread in (True, False):
        lockstep = Identifier("lockstep", recorded, worker_thread=worker_thread)
        for k in range(3):
            lockstep.submit(Snapshot(NO_LANDMARKS, None, None, None, k), due_us=1000 * (k + 1))
            handed.append((worker_thread, lockstep.take(1000 * (k + 1) - 1), lockstep.take(1000 * (k + 1))))
        lockstep.close()
    assert [h[1:] for h in handed[:3]] == [h[1:] for h in handed[3:]]
    assert all(early is None and late.map_time_us == k for k, (_, early, late) in enumerate(handed[:3]))
    assert threading.get_ident() not in threads[:3] and threads[3:] == [threading.get_ident()] * 3
