"""An in-memory RobotLink for unit tests of the loop (the real links pass the contract suite)."""

from __future__ import annotations

from agent.types import LinkHealth


class FakeLink:
    """Hands out queued inbound messages and records what the agent sent."""

    def __init__(self):
        self.inbox: list = []
        self.estimates: list = []
        self.statuses: list[tuple[int, str]] = []
        self.alive = True

    def receive(self, timeout_s: float = 0.0) -> list:
        out, self.inbox = self.inbox, []
        return out

    def send_estimate(self, estimate, stamp_us, n_mapped, db_revision) -> None:
        self.estimates.append((stamp_us, estimate, n_mapped, db_revision))

    def send_status(self, severity: int, text: str) -> None:
        self.statuses.append((severity, text))

    def health(self) -> LinkHealth:
        return LinkHealth(peer_alive=self.alive)

    def close(self) -> None:
        pass


class SteppedClock:
    """Simulated time that advances only when the loop sleeps."""

    def __init__(self, start_us: int = 0):
        self.t_us = start_us

    def now_us(self) -> int:
        return self.t_us

    def sleep_until_us(self, stamp_us: int) -> None:
        self.t_us = max(self.t_us, stamp_us)
