"""The real clock behind `agent.ports.Clock` (tests and the emulator inject their own)."""

from __future__ import annotations

import time


class MonotonicClock:
    """Microseconds of `time.monotonic_ns`; sleeps for real."""

    def now_us(self) -> int:
        return time.monotonic_ns() // 1000

    def sleep_until_us(self, stamp_us: int) -> None:
        delay_s = (stamp_us - self.now_us()) / 1e6
        if delay_s > 0:
            time.sleep(delay_s)
