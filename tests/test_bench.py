"""The benchmark groups time the work they name, and report CPU time beside wall time."""

from __future__ import annotations

import itertools

import cv2
import numpy as np
import pytest

from agent.bench import envdb as envdb_bench
from agent.bench import identify as identify_bench
from agent.bench import loop as loop_bench
from agent.bench.timing import interleaved_timings, median_timing
from agent.method.identify import IdentifyParams, MapIndex, identify
from agent.runtime.envdb import EnvDatabase


def test_median_timing_reports_wall_and_cpu_of_the_calls_it_times() -> None:
    calls = []
    wall, cpu = itertools.count(0.0, 0.002), itertools.count(0.0, 0.001)  # each read: +2 ms, +1 ms
    timing = median_timing(lambda: calls.append(1), repeats=5, warmup=2,
                           wall_s=lambda: next(wall), cpu_s=lambda: next(cpu))
    assert len(calls) == 7  # two warm-up calls, then five timed
    assert (round(timing.wall_ms, 9), round(timing.cpu_ms, 9)) == (2.0, 1.0)


def test_interleaved_timings_warm_up_then_take_turns_and_time_each_call_alone() -> None:
    events: list[str] = []
    clock = itertools.count(0.0, 0.001)

    def read() -> float:
        events.append("clock")
        return next(clock)

    runs = {name: (lambda name=name: events.append(name)) for name in ("a", "b")}
    timings = interleaved_timings(runs, repeats=2, warmup=1, wall_s=read, cpu_s=read)
    timed_call = ["clock", "clock", "{}", "clock", "clock"]  # wall and CPU read around each call
    assert events == ["a", "b"] + [e.format(n) for _ in range(2) for n in "ab" for e in timed_call]
    assert set(timings) == {"a", "b"}
    assert all(round(t.wall_ms, 9) == round(t.cpu_ms, 9) == 2.0 for t in timings.values())  # reads 1 ms apart


def test_the_envdb_load_times_opening_packing_and_indexing_every_map(tmp_path) -> None:
    path = tmp_path / "bench.db"
    with EnvDatabase(path) as db:
        db.store_many(envdb_bench.bench_maps(25))
    result = envdb_bench.measure_load(str(path))
    assert result["maps"] == 25
    assert result["cpu_ms"] > 0 and result["wall_ms"] > 0 and 0 < result["rss_mb"] <= result["peak_rss_mb"]


def test_the_identify_bench_targets_a_moved_rotated_noisy_copy_in_both_kinds_of_database(monkeypatch) -> None:
    rng = np.random.default_rng(0)
    for kind in identify_bench.KINDS:
        maps = identify_bench.database(rng, 40, kind)
        target = maps[20][1]
        seen = identify_bench.seen_copy(rng, target)
        # Moved and rotated: far from the stored positions, yet the same shape up to the noise.
        assert np.linalg.norm(seen.means_m - target.means_m, axis=1).min() > 0.5
        d_seen = np.linalg.norm(seen.means_m[:, None] - seen.means_m[None], axis=-1)
        d_stored = np.linalg.norm(target.means_m[:, None] - target.means_m[None], axis=-1)
        assert 0 < np.abs(d_seen - d_stored).max() < 10 * identify_bench.NOISE_M
        others = [m for i, m in maps if i != 20]
        if kind == "near_duplicate":  # every other map is a close copy of the target
            assert all(m.ids == target.ids and np.abs(m.means_m - target.means_m).max() < 0.2 for m in others)
        else:
            assert np.mean([np.abs(m.means_m[:2] - target.means_m[:2]).max() > 0.5 for m in others]) > 0.9
    timed = []
    monkeypatch.setattr(identify_bench, "SIZES", (10,))
    monkeypatch.setattr(identify_bench, "identify", lambda current, index, params: timed.append(
        (current.name, len(index), isinstance(params, IdentifyParams))))
    monkeypatch.setattr(identify_bench, "closed_form_pass", lambda current, index: timed.append(("floor", len(index))))
    out = identify_bench.run()
    # Each kind: 2 warm-up and 21 timed rounds, the identification and its floor taking turns.
    assert timed == [("seen", 10, True), ("floor", 10)] * 2 * 23
    assert set(out) == {"10", "cpu", "closed_form_cpu", "near_duplicate", "near_duplicate_cpu",
                        "near_duplicate_closed_form_cpu"}


def test_the_identify_floor_is_the_closed_form_against_every_stored_map() -> None:
    """One pass gives each stored map the paper's closed-form error over the landmarks it shares: the
    error of the single-map closed form, least for the map the current one is a moved copy of where
    the others are random (near-duplicates are as near as the robot's noise)."""
    from agent.method.matching import batch_from_maps, batch_procrustes

    rng = np.random.default_rng(3)
    for kind in identify_bench.KINDS:
        maps = identify_bench.database(rng, 30, kind)
        seen = identify_bench.seen_copy(rng, maps[15][1])
        error_m2 = identify_bench.closed_form_pass(seen, MapIndex.from_maps(maps))
        assert error_m2.shape == (30,)
        assert error_m2[15] < 10 * 10 * identify_bench.NOISE_M**2  # ten pairs, each about the noise off
        if kind == "random":
            assert int(error_m2.argmin()) == 15 and np.sort(error_m2)[1] > 10 * error_m2[15]
        for row in (0, 15, 29):
            batch, _ = batch_from_maps(seen, maps[row][1])
            assert error_m2[row] == pytest.approx(batch_procrustes(batch, batch.mask.astype(float))[2][0], rel=1e-9)


def test_the_loop_bench_times_each_ticks_decoding_inside_its_work() -> None:
    now = [0.0]
    events = []

    def decode(until_us: int) -> None:  # 2 ms of decoding, then 1 ms of tick
        events.append(("decode", until_us))
        now[0] += 0.002

    def tick() -> None:
        events.append(("tick",))
        now[0] += 0.001

    work = loop_bench.timed_ticks(decode, tick, 1000, 500, lambda: len(events) >= 6, lambda: now[0], lambda: now[0])
    assert events == [("decode", 1000), ("tick",), ("decode", 1500), ("tick",), ("decode", 2000), ("tick",)]
    assert np.allclose(work["work"], 3.0) and np.allclose(work["work_cpu"], 3.0) and np.allclose(work["decode"], 2.0)
    summary = loop_bench.tick_summary(work, period_ms=2.5)
    keys = ("p99_ms", "decode_p99_ms", "decode_s", "overruns_pct")
    assert [summary[k] for k in keys] == [3.0, 2.0, 0.006, 100.0]


def test_the_loop_bench_reads_its_log_a_chunk_per_poll_as_a_port_hands_bytes_out(tmp_path) -> None:
    """The whole link read budget (1 MiB, seconds of the robot's data) was decoded in one tick."""
    from drivers.tlog import TlogTransport

    log = tmp_path / "run.tlog"
    log.write_bytes(b"".join((20_000 * i).to_bytes(8, "big") + frame for i, frame in enumerate(_heartbeats(100))))
    paced = loop_bench.PacedLog(str(log))
    reads = [paced.read(0.0) for _ in range(8)]
    chunk = TlogTransport(str(log)).read(0.0)
    assert reads[0] == chunk and reads[1] == b"" and reads[2] and reads[3] == b""
    assert len(chunk) == len(reads[0]) == 32 * len(_heartbeats(1)[0])


def _heartbeats(n: int) -> list[bytes]:
    from drivers.mavlink_codec import MavlinkCodec

    codec = MavlinkCodec(1, 1)
    return [codec.encode(codec.mav.heartbeat_encode(0, 0, 0, 0, 0)) for _ in range(n)]


def test_the_loop_bench_ticks_with_the_heap_as_the_live_loop_has_it_and_opencv_on_one_thread() -> None:
    """The live loop runs with the start-up heap frozen (AgentLoop.run); so must the timed ticks."""
    import gc
    from types import SimpleNamespace

    class ThreeTicks:
        config = SimpleNamespace(loop=SimpleNamespace(rate_hz=30.0))

        def __init__(self) -> None:
            self.frozen: list[int] = []
            self.opencv_threads: list[int] = []

        def tick(self) -> None:
            self.frozen.append(gc.get_freeze_count())
            self.opencv_threads.append(cv2.getNumThreads())

        def sleep_until_us(self, until_us: int) -> None:
            pass

        def now_us(self) -> int:
            return 0

        @property
        def finished(self) -> bool:
            return len(self.frozen) >= 3

    fake = ThreeTicks()  # the loop and its robot-time link in one
    threads = cv2.getNumThreads()
    work = loop_bench.timed_run(fake, fake)  # type: ignore[arg-type]
    assert len(work["work"]) == 3 and min(fake.frozen) > 1000
    assert gc.get_freeze_count() == 0
    # OpenCV on one thread while timed: no share of a frame's work off the loop thread's clock.
    assert fake.opencv_threads == [1, 1, 1] and cv2.getNumThreads() == threads


def test_the_loop_bench_counts_the_collectors_passes_on_the_loop_thread_alone() -> None:
    import gc
    import threading

    with loop_bench.CollectorWatch() as watch:
        gc.collect()
        gc.collect()
        worker = threading.Thread(target=gc.collect)  # not the loop's thread: not counted
        worker.start()
        worker.join()
    gc.collect()  # after the block: not counted
    assert watch.passes == 2 and watch.max_ms >= 0.0


def test_the_class_identify_bench_times_identifications_of_maps_named_by_class_only(monkeypatch) -> None:
    from agent.bench import identify_classes as bench

    rng = np.random.default_rng(1)
    stored = bench.alike_room(rng, 10, 2, "room")
    seen, truth = bench.seen_by_class(rng, stored, 10, bench.TURN_RAD, bench.MOVE_M)
    assert set(stored.classes) <= {"C0", "C1"} and stored.ids != stored.classes
    assert seen.classes == tuple(stored.classes[i] for i in truth) and not set(seen.ids) & set(stored.ids)
    d_seen = np.linalg.norm(seen.means_m[:, None] - seen.means_m[None], axis=-1)
    d_stored = np.linalg.norm(stored.means_m[truth][:, None] - stored.means_m[truth][None], axis=-1)
    assert 0 < np.abs(d_seen - d_stored).max() < 10 * bench.NOISE_M
    queries = []
    monkeypatch.setattr(bench, "SIZES", (10,))
    monkeypatch.setattr(bench, "identify", lambda current, index, params: queries.append((current, index)))
    out = bench.run()
    # A stored room's map, then one of a room not stored, per K: 2 warm-up and 21 timed calls each.
    timed = [(current.name, len(index), current.classes != current.ids) for current, index in queries]
    assert timed == [("seen", 10, True)] * len(bench.CLASS_COUNTS) * 2 * 23
    answers = [identify(*queries[23 * n]).state for n in range(2 * len(bench.CLASS_COUNTS))]
    assert answers == ["identified", "unknown"] * len(bench.CLASS_COUNTS)
    assert set(out) == {"index_build_ms", *(f"K{k}{case}{clock}" for k in (1, 2) for case in ("", "_new")
                                            for clock in ("", "_wall"))}
    assert set(out["K2"]) == set(out["K2_new"]) == {"10"}
    assert set(out["index_build_ms"]) == {"K1", "K2"}


def test_the_executors_bench_runs_the_same_visits_on_every_executor_and_reports_their_books(monkeypatch) -> None:
    from agent.bench import executors

    monkeypatch.setattr(executors, "SUITE", ["paper-aibo", "--seeds", "1", "--duration-s", "10", "--no-calibrate"])
    # Ray's own run is the executor tests' (tests/test_executors.py); here what the bench makes of a run.
    monkeypatch.setattr(executors, "EXECUTORS", {k: v for k, v in executors.EXECUTORS.items() if k != "ray_2"})
    out = executors.run()
    assert out["same_runs"] is True and "ray_2" not in out and "speedup_ray_2" not in out
    for name, workers in (("in_process", 1), ("jobs_2", 2)):
        books = out[name]
        assert books["visits_run"] == 3 and books["workers"] == workers  # three worlds, one seed
        assert books["visits_per_s"] == pytest.approx(3 / books["wall_s"], rel=0.01)
        assert 0 < books["busy_s"] <= workers * books["wall_s"] + 1e-3 and books["busy_cpu_s"] > 0
        assert books["command_wall_s"] >= books["wall_s"] + books["start_s"]
    assert out["speedup_jobs_2"] == pytest.approx(out["jobs_2"]["visits_per_s"] / out["in_process"]["visits_per_s"],
                                                  rel=0.01)
