"""The small interfaces the agent loop depends on. Drivers and the emulator implement them.

Inbound messages are the typed records of agent.types; nothing else crosses into the agent.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

from agent.types import (
    CameraFrame,
    EnvEstimate,
    ExplorationStatus,
    HeadState,
    LinkHealth,
    Observation,
    OdometrySample,
)

Inbound = OdometrySample | HeadState | CameraFrame | Observation | ExplorationStatus

#: Longest console line, in characters; the port answers a longer one with ERR itself.
MAX_LINE_CHARS = 256


@dataclass
class AuthBackoff:
    """Failed `auth` tries in a row and the lock they earned (one connection's, or all together)."""

    failures: int = 0
    locked_until_us: int = 0  # console clock time before which `auth` is refused unexamined


@dataclass
class ConsoleSession:
    """One console connection's state: a new connection starts unauthenticated, with no failures."""

    authenticated: bool = False
    backoff: AuthBackoff = field(default_factory=AuthBackoff)


@dataclass
class ConsoleCounters:
    """What the console served, refused and ended, shown by `stats` (the port and the command
    set both count into the one instance)."""

    connections: int = 0      # TCP clients accepted, or pty/serial streams (re)opened
    refused_clients: int = 0  # TCP clients turned away because max_clients were connected
    idle_closed: int = 0      # connections closed (TCP) or sessions ended (pty, serial) when idle
    lines: int = 0            # command lines answered
    bad_lines: int = 0        # lines refused before parsing: too long or not UTF-8 text
    auth_ok: int = 0
    auth_failed: int = 0      # wrong tokens
    auth_locked: int = 0      # `auth` tries refused unexamined during a back-off
    unauthorised: int = 0     # state-changing commands refused for want of `auth`


#: The console's command set as the port sees it: one line and its session in, reply lines out
#: (the last one `OK` or `ERR <reason>`).
ConsoleHandler = Callable[[str, ConsoleSession], list[str]]


class RobotLink(Protocol):
    """The link to the robot's firmware (or the emulator)."""

    def receive(self, timeout_s: float = 0.0) -> list[Inbound]:
        """Every typed message that arrived since the last call; waits at most timeout_s for one."""
        ...

    def send_estimate(self, estimate: EnvEstimate, stamp_us: int, n_mapped: int,
                      db_revision: int) -> None:
        """Publish the identification result (ENV_IDENTIFICATION)."""
        ...

    def send_status(self, severity: int, text: str) -> None:
        """Publish a STATUSTEXT line (MAVLink severity, 0 emergency .. 7 debug)."""
        ...

    def health(self) -> LinkHealth: ...

    def close(self) -> None: ...


class FrameSource(Protocol):
    """A camera: the newest frame, or None when nothing new arrived. skipped: the frames it
    dropped itself since it opened (unreadable, too large), never handed on."""

    skipped: int

    def latest(self) -> CameraFrame | None: ...

    def close(self) -> None: ...


class Clock(Protocol):
    """Injected time: real (monotonic) or simulated."""

    def now_us(self) -> int: ...

    def sleep_until_us(self, stamp_us: int) -> None: ...
