"""The real clock behind `agent.ports.Clock` (tests and the emulator inject their own)."""

from __future__ import annotations

import time


class MonotonicClock:
    """Microseconds of `time.monotonic_ns` (immune to wall-clock steps); sleeps for real.

    from_zero: count from the clock's creation, as firmware counts time since boot.
    """

    def __init__(self, from_zero: bool = False) -> None:
        self._origin_ns = time.monotonic_ns() if from_zero else 0

    def now_us(self) -> int:
        return (time.monotonic_ns() - self._origin_ns) // 1000

    def sleep_until_us(self, stamp_us: int) -> None:
        delay_s = (stamp_us - self.now_us()) / 1e6
        if delay_s > 0:
            time.sleep(delay_s)
