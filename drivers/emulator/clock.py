"""Clocks for the emulator; both implement `agent.ports.Clock` (time in integer microseconds).

`SimClock` is simulated time: `sleep_until_us` jumps the clock forward at once, so a run goes
as fast as the CPU allows and is reproducible. `RealClock` paces to the host's monotonic
clock, starting at 0 µs when it is created (the firmware's "time since boot").
"""

from __future__ import annotations

import time


class SimClock:
    """Simulated time that only moves when someone sleeps (or calls `advance_to_us`)."""

    def __init__(self, start_us: int = 0):
        self._now_us = int(start_us)

    def now_us(self) -> int:
        return self._now_us

    def sleep_until_us(self, stamp_us: int) -> None:
        self.advance_to_us(stamp_us)

    def advance_to_us(self, stamp_us: int) -> None:
        """Move the clock to stamp_us; time never runs backwards (an earlier stamp is a no-op)."""
        self._now_us = max(self._now_us, int(stamp_us))


class RealClock:
    """Wall-clock time since construction, from the monotonic clock (immune to clock steps)."""

    def __init__(self) -> None:
        self._origin_ns = time.monotonic_ns()

    def now_us(self) -> int:
        return (time.monotonic_ns() - self._origin_ns) // 1000

    def sleep_until_us(self, stamp_us: int) -> None:
        delay_s = (stamp_us - self.now_us()) / 1e6
        if delay_s > 0:
            time.sleep(delay_s)
