"""Robot time: run the agent loop on the clock of the messages instead of the wall clock.

`RobotTimeLink` wraps any RobotLink and is also the loop's Clock. Time is the newest message
stamp seen; `sleep_until_us(t)` reads the link until a message stamped at or after t arrived, and
`receive()` hands out only messages stamped up to the current time. The loop then ticks at its
rate in the ROBOT's time, as fast as the robot (an emulator in simulated time, a recorded log)
produces data, and sees the same messages per tick it would see live.

When the link stays silent for `silence_s` of wall time, robot time goes on at wall-clock pace
until data comes again, so the loop still notices and reports the outage and keeps publishing.
The wrapped link should run on the same time: give it `StampClock` (shared with this wrapper)
so its heartbeats and peer-lost detection count robot seconds too.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable

from agent.ports import Inbound, RobotLink
from agent.types import EnvEstimate, LinkHealth


class StampClock:
    """The current robot time, advanced by RobotTimeLink; a Clock that never blocks."""

    def __init__(self) -> None:
        self.t_us = 0

    def now_us(self) -> int:
        return self.t_us

    def sleep_until_us(self, stamp_us: int) -> None:
        self.t_us = max(self.t_us, stamp_us)


class RobotTimeLink:
    """A RobotLink and Clock in one (see the module docstring)."""

    def __init__(self, link: RobotLink, clock: StampClock, wall_s: Callable[[], float],
                 silence_s: float = 1.0, poll_s: float = 0.05):
        self.link = link
        self.clock = clock
        self.wall_s = wall_s
        self.silence_s = silence_s
        self.poll_s = poll_s
        self._started = False
        self._newest_us: int | None = None
        self._held: deque[Inbound] = deque()
        self._silent = False
        self.silences = 0

    # -- Clock ------------------------------------------------------------------------------------
    def now_us(self) -> int:
        if not self._started:
            self._started = True
            if self._wait_for(None, self.silence_s):
                # Time starts at the OLDEST message: a log may arrive in one piece.
                self.clock.t_us = min(m.stamp_us for m in self._held if hasattr(m, "stamp_us"))
        return self.clock.now_us()

    def sleep_until_us(self, stamp_us: int) -> None:
        now = self.now_us()
        # Silent link: robot time goes at wall pace (wait as long as the step), else up to silence_s.
        limit_s = max(0.0, (stamp_us - now) * 1e-6) if self._silent else self.silence_s
        heard = self._wait_for(stamp_us, limit_s)
        if heard == self._silent:
            self._silent = not heard
            self.silences += int(self._silent)
        self.clock.sleep_until_us(stamp_us)

    def _wait_for(self, until_us: int | None, limit_s: float) -> bool:
        """Read until a message stamped at or after `until_us` came (any, when None); False on timeout."""
        started = self.wall_s()
        while True:
            if self._newest_us is not None and (until_us is None or self._newest_us >= until_us):
                return True
            messages = self.link.receive(self.poll_s)
            self._take(messages)
            # Silence is a read that brought nothing after the limit; a busy link is never silent.
            if not messages and self.wall_s() - started >= limit_s:
                return self._newest_us is not None and (until_us is None or self._newest_us >= until_us)

    def _take(self, messages: list[Inbound]) -> None:
        for message in messages:
            self._held.append(message)
            stamp = getattr(message, "stamp_us", None)
            if stamp is not None and (self._newest_us is None or stamp > self._newest_us):
                self._newest_us = stamp

    @property
    def pending(self) -> int:
        """Messages received but not yet handed out (stamped after the current time)."""
        return len(self._held)

    # -- RobotLink --------------------------------------------------------------------------------
    def receive(self, timeout_s: float = 0.0) -> list[Inbound]:
        """Held messages stamped up to now, in arrival order (a later one waits behind an earlier)."""
        self._take(self.link.receive(0.0))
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
