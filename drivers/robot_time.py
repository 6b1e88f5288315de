"""Robot time: run the agent loop on the clock of the messages instead of the wall clock.

`RobotTimeLink` wraps any RobotLink and is also the loop's Clock. Time is the newest message
stamp seen; `sleep_until_us(t)` reads the link until a message stamped AFTER t arrived, so
that `receive()` then hands out exactly the messages stamped up to t, in arrival order,
however the bytes were cut into reads. The loop ticks at its rate in the ROBOT's time, as fast
as the robot (an emulator in simulated time, a recorded log) produces data, and sees the same
messages per tick it would see live.

Robot time never runs away from the robot:
- `silence_s=None` (simulated time): silence never moves robot time; it waits for the robot,
  whose time stands still while it is busy. Nothing here reads the wall clock, so the same
  bytes give the same ticks, whatever else the machine is doing.
- `silence_s=S` (a robot whose own time passes): when the link brings no new time for S of
  wall time (silent, or only old stamps), robot time goes on at wall-clock pace until data
  comes again, so the loop still notices and reports the outage and keeps publishing.
- A stamp more than `max_jump_s` away from robot time (either way) does not move it: the
  message is handed out at once and counted (`stamp_jumps`). Only when the next such stamp
  lies within `max_jump_s` of it has the robot's clock really jumped: ahead (an outage in
  simulated time, a gap in a log) robot time follows it; behind (a reboot) it goes on from
  where it was, on the new stamps (`rebases`).
- When the robot's stream ends, robot time has no source any more: the robot powered off
  (its last HEARTBEAT says so) or the wrapped link's transport hung up (EOF: the robot is
  gone). `ended` says which; once the messages received before are handed out (`finished`),
  robot time goes at wall pace.
The wrapped link should run on the same time: give it `StampClock` (shared with this wrapper)
so its heartbeats and peer-lost detection count robot seconds too.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable

from agent.ports import Inbound, RobotLink
from agent.types import EnvEstimate, LinkHealth


class StampClock:
    """The current robot time, moved only by RobotTimeLink (`advance_to_us`).

    A wait on it (the wrapped link's, e.g. while its transport is down) lasts as long in wall
    time and does not move robot time: only the robot's stamps make robot time.
    """

    def __init__(self, sleep_s: Callable[[float], None] = time.sleep) -> None:
        self.t_us = 0
        self._sleep_s = sleep_s

    def now_us(self) -> int:
        return self.t_us

    def sleep_until_us(self, stamp_us: int) -> None:
        if stamp_us > self.t_us:
            self._sleep_s((stamp_us - self.t_us) * 1e-6)

    def advance_to_us(self, stamp_us: int) -> None:
        self.t_us = max(self.t_us, stamp_us)


class RobotTimeLink:
    """A RobotLink and Clock in one (see the module docstring). Times in seconds are wall time."""

    def __init__(self, link: RobotLink, clock: StampClock, wall_s: Callable[[], float],
                 silence_s: float | None = 1.0, poll_s: float = 0.05, max_jump_s: float = 3.0):
        self.link = link
        self.clock = clock
        self.wall_s = wall_s
        self.silence_s = silence_s
        self.poll_s = poll_s
        self.max_jump_us = int(max_jump_s * 1e6)
        self._started = False
        self._newest_us: int | None = None  # robot time of the newest stamp that followed it
        self._offset_us = 0  # stamp + offset = robot time; changes when the robot's clock jumps
        self._jumped_stamp_us: int | None = None  # the last stamp that did not follow robot time
        self._held: deque[tuple[int | None, Inbound]] = deque()  # (robot time or None: at once, message)
        self._silent = False
        health = link.health()
        self._ends_at_start = (health.transport_losses, health.peer_power_offs)
        self.ended: str | None = None
        self.silences = 0
        self.stamp_jumps = 0
        self.rebases = 0

    # -- Clock ------------------------------------------------------------------------------------
    def now_us(self) -> int:
        if not self._started:
            self._started = True
            if self._wait_for(None, self.silence_s):
                # Time starts at the OLDEST message: a log may arrive in one piece.
                self.clock.advance_to_us(min(t for t, _ in self._held if t is not None))
                self._wait_for(self.clock.now_us(), self.silence_s)  # every message of that time
        return self.clock.now_us()

    def sleep_until_us(self, stamp_us: int) -> None:
        now = self.now_us()
        if self.ended is not None:
            if self._newest_us is None or stamp_us > self._newest_us:
                self.clock.sleep_until_us(stamp_us)  # no robot: wall pace
        elif self.silence_s is None:
            self._wait_for(stamp_us, None)
        else:
            # Silent link: robot time goes at wall pace (wait as long as the step), else up to silence_s.
            step_s = max(0.0, (stamp_us - now) * 1e-6)
            heard = self._wait_for(stamp_us, step_s if self._silent else self.silence_s)
            if heard == self._silent:
                self._silent = not heard
                self.silences += int(self._silent)
        self.clock.advance_to_us(stamp_us)

    def _wait_for(self, until_us: int | None, limit_s: float | None) -> bool:
        """Read until a message stamped after `until_us` arrived (any message, when None), the
        stream ended, or (limit_s not None) limit_s of wall time brought no new time; True
        when that message came, or when the limit found robot time at `until_us` at least."""
        started = 0.0 if limit_s is None else self.wall_s()
        while True:
            if self._newest_us is not None and (until_us is None or self._newest_us > until_us):
                return True
            if self.ended is not None:
                return False
            before = self._newest_us
            self._take(self.link.receive(self.poll_s))
            # Silence is a read that brought no new time after the limit; a link that brings
            # time forward is never silent (a fast replay), one that brings none always is.
            if limit_s is not None and self._newest_us == before and self.wall_s() - started >= limit_s:
                return self._newest_us is not None and (until_us is None or self._newest_us >= until_us)

    def _take(self, messages: list[Inbound]) -> None:
        for message in messages:
            self._held.append((self._place(message.stamp_us), message))
        if self.ended is None:
            health = self.link.health()
            losses, power_offs = self._ends_at_start
            at = f"at robot time {(self._newest_us or 0) / 1e6:.1f} s; robot time has no source"
            if health.peer_power_offs > power_offs:
                self.ended = f"the robot powered off {at}"
            elif health.transport_losses > losses:
                self.ended = f"the link to the robot hung up {at}"

    def _place(self, stamp_us: int) -> int | None:
        """The robot time of a message stamp, or None for a stamp that jumped (hand it out at once)."""
        t_us = stamp_us + self._offset_us
        if self._newest_us is None or abs(t_us - self._newest_us) <= self.max_jump_us:
            self._newest_us = t_us if self._newest_us is None else max(self._newest_us, t_us)
            self._jumped_stamp_us = None
            return t_us
        jumped = self._jumped_stamp_us
        if jumped is not None and abs(stamp_us - jumped) <= self.max_jump_us:
            # Two stamps agree: the robot's clock did jump. Ahead, time passed while nothing got
            # through (an outage in simulated time, a gap in a log): follow it. Behind (a reboot):
            # robot time cannot go back, so it goes on from where it is, on the new stamps.
            if jumped + self._offset_us < self._newest_us:
                self._offset_us = self._newest_us - jumped
                self.rebases += 1
            self._newest_us = jumped + self._offset_us
            self._jumped_stamp_us = None
            return self._place(stamp_us)
        self._jumped_stamp_us = stamp_us
        self.stamp_jumps += 1
        return None

    @property
    def pending(self) -> int:
        """Messages received but not yet handed out (stamped after the current time)."""
        return len(self._held)

    @property
    def finished(self) -> bool:
        """The robot's stream ended (`ended`) and every message of it has been handed out."""
        return self.ended is not None and not self._held

    def stop_waiting(self, reason: str) -> None:
        """End robot time from outside (a signal handler): a wait for the robot returns."""
        if self.ended is None:
            self.ended = reason

    # -- RobotLink --------------------------------------------------------------------------------
    def receive(self, timeout_s: float = 0.0) -> list[Inbound]:
        """Held messages stamped up to now, in arrival order (a later one waits behind an earlier)."""
        now = self.now_us()
        if self.ended is None and (self._newest_us is None or self._newest_us <= now):
            # Read on only when nothing ahead of now is held: a log is never read far ahead.
            self._take(self.link.receive(0.0))
        out = []
        while self._held and (self._held[0][0] is None or self._held[0][0] <= now):
            out.append(self._held.popleft()[1])
        return out

    def send_estimate(self, estimate: EnvEstimate, stamp_us: int, n_mapped: int, db_revision: int) -> None:
        self.link.send_estimate(estimate, stamp_us, n_mapped, db_revision)

    def send_status(self, severity: int, text: str) -> None:
        self.link.send_status(severity, text)

    def health(self) -> LinkHealth:
        return self.link.health()

    def close(self) -> None:
        self.link.close()
