"""Timing helpers shared by the benchmark groups: wall time and CPU time of the same calls, side by side."""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from statistics import median

#: The variables that put BLAS (numpy's matrix products) on one thread; read once, when numpy loads.
BLAS_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def one_thread_env() -> dict[str, str]:
    """This process's environment with BLAS on one thread: for a benchmark's child interpreter,
    since a running interpreter's numpy cannot be switched."""
    return {**os.environ, **dict.fromkeys(BLAS_THREAD_VARS, "1")}


@contextmanager
def one_opencv_thread() -> Iterator[None]:
    """OpenCV on one thread inside the block (its own pool otherwise takes part of a frame's work
    onto threads whose CPU the caller's thread clock does not see); its thread count restored after."""
    import cv2

    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        yield
    finally:
        cv2.setNumThreads(threads)


@dataclass(frozen=True)
class Timing:
    """Median milliseconds of one call: wall (perf_counter) and CPU of this process (process_time).
    CPU below wall means waiting (disk, a busy machine); the CPU figure is the code's own cost."""

    wall_ms: float
    cpu_ms: float


def median_timing(run: Callable[[], object], repeats: int, warmup: int = 2,
                  wall_s: Callable[[], float] = time.perf_counter,
                  cpu_s: Callable[[], float] = time.process_time) -> Timing:
    """Median wall and CPU time of `run()` over `repeats` calls, after `warmup` untimed calls."""
    return interleaved_timings({"run": run}, repeats, warmup, wall_s, cpu_s)["run"]


def interleaved_timings(runs: Mapping[str, Callable[[], object]], repeats: int, warmup: int = 2,
                        wall_s: Callable[[], float] = time.perf_counter,
                        cpu_s: Callable[[], float] = time.process_time) -> dict[str, Timing]:
    """Median wall and CPU time of each named call over `repeats` rounds that call each once, in
    turn, after `warmup` untimed rounds (first-call costs: caches, lazily built tables). Taking
    turns spreads a burst of load on a shared machine over all the calls alike, where timing one
    call's repeats after another's would charge it to whichever ran at the time. Wall and CPU time
    are read around the same call."""
    for _ in range(warmup):
        for run in runs.values():
            run()
    walls: dict[str, list[float]] = {name: [] for name in runs}
    cpus: dict[str, list[float]] = {name: [] for name in runs}
    for _ in range(repeats):
        for name, run in runs.items():
            wall, cpu = wall_s(), cpu_s()
            run()
            walls[name].append((wall_s() - wall) * 1e3)
            cpus[name].append((cpu_s() - cpu) * 1e3)
    return {name: Timing(median(walls[name]), median(cpus[name])) for name in runs}
