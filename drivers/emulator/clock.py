"""Clocks for the emulator; both implement `agent.ports.Clock` (time in integer microseconds).

`SimClock` is simulated time: `sleep_until_us` jumps the clock forward at once, so a run goes
as fast as the CPU allows and is reproducible. Real time is `drivers.clock.MonotonicClock`
(with `from_zero=True`, the firmware's "time since boot").
"""

from __future__ import annotations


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
