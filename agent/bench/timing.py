"""Timing helper shared by the benchmark groups."""

from __future__ import annotations

import time
from collections.abc import Callable
from statistics import median


def median_ms(run: Callable[[], object], repeats: int, warmup: int = 2) -> float:
    """Median wall time of `run()` in milliseconds over `repeats` calls, after `warmup` calls."""
    for _ in range(warmup):
        run()
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        samples.append((time.perf_counter() - start) * 1e3)
    return median(samples)
