"""Timing helper shared by the benchmark groups: wall time and CPU time, side by side."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from statistics import median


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
    for _ in range(warmup):
        run()
    walls, cpus = [], []
    for _ in range(repeats):
        wall, cpu = wall_s(), cpu_s()
        run()
        walls.append((wall_s() - wall) * 1e3)
        cpus.append((cpu_s() - cpu) * 1e3)
    return Timing(median(walls), median(cpus))
