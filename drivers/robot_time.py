"""Robot time: run the agent loop on the clock of the messages instead of the wall clock.

`RobotTimeLink` wraps any RobotLink and is also the loop's Clock. Time is the newest message
stamp seen; `sleep_until_us(t)` reads the link until a message stamped at or after t arrived, and
`receive()` hands out only messages stamped before the current time. The loop then ticks at its
rate in the ROBOT's time, as fast as the robot (an emulator in simulated time, a recorded log)
produces data, and sees the same messages per tick it would see live. When the link stays
silent for `silence_s` of wall time, time advances anyway, so the loop still reports the
outage and keeps publishing.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable

from agent.ports import Inbound, RobotLink
from agent.types import EnvEstimate, LinkHealth


class RobotTimeLink:
    """A RobotLink and Clock in one (see the module docstring)."""

    def __init__(self, link: RobotLink, wall_s: Callable[[], float], silence_s: float = 1.0,
                 poll_s: float = 0.05):
        self.link = link
        self.wall_s = wall_s
        self.silence_s = silence_s
        self.poll_s = poll_s
        self._now_us: int | None = None
        self._newest_us: int | None = None
        self._held: deque[Inbound] = deque()
        self.silences = 0

    # -- Clock ------------------------------------------------------------------------------------
    def now_us(self) -> int:
        if self._now_us is None:
            self._fill(until_us=None)
        return self._now_us or 0

    def sleep_until_us(self, stamp_us: int) -> None:
        self._fill(until_us=stamp_us)
        self._now_us = max(self._now_us or 0, stamp_us)

    def _fill(self, until_us: int | None) -> None:
        """Read until a message at or after `until_us` arrived (any message when None), or silence."""
        started = self.wall_s()
        while True:
            if self._newest_us is not None and (until_us is None or self._newest_us >= until_us):
                if self._now_us is None:
                    self._now_us = self._newest_us
                return
            for message in self.link.receive(self.poll_s):
                self._held.append(message)
                stamp = getattr(message, "stamp_us", None)
                if stamp is not None and (self._newest_us is None or stamp > self._newest_us):
                    self._newest_us = stamp
            if self.wall_s() - started >= self.silence_s:
                self.silences += 1
                if self._now_us is None:
                    self._now_us = self._newest_us or 0
                return

    # -- RobotLink --------------------------------------------------------------------------------
    def receive(self, timeout_s: float = 0.0) -> list[Inbound]:
        """Held messages stamped up to now (in arrival order), then anything more already waiting."""
        for message in self.link.receive(0.0):
            self._held.append(message)
            stamp = getattr(message, "stamp_us", None)
            if stamp is not None and (self._newest_us is None or stamp > self._newest_us):
                self._newest_us = stamp
        now = self.now_us()
        out = []
        while self._held and getattr(self._held[0], "stamp_us", now) <= now:
            out.append(self._held.popleft())
        return out

    def send_estimate(self, estimate: EnvEstimate, stamp_us: int, n_mapped: int, db_revision: int) -> None:
        self.link.send_estimate(estimate, stamp_us, n_mapped, db_revision)

    def send_status(self, severity: int, text: str) -> None:
        self.link.send_status(severity, text)

    def health(self) -> LinkHealth:
        return self.link.health()

    def close(self) -> None:
        self.link.close()
