"""The serial line console's port: any link address (a serial device, a pty, `tcpin:HOST:PORT`, …).

Bytes in, text lines out to a handler, reply lines back. Lines end with LF (a CR before it is
dropped); replies end with CRLF, as serial terminals expect. A line longer than `max_line` or
one that is not UTF-8 text is answered with `ERR` and never reaches the handler as a command.
A broken connection (a client that went away, an unplugged adapter) is reopened at the next
poll; a new connection starts a new, unauthenticated session.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

from agent.errors import EnvidError, LinkLost
from agent.ports import MAX_LINE_CHARS, ConsoleHandler, ConsoleSession
from drivers.address import open_transport, parse_address
from drivers.transport import Transport

log = logging.getLogger("envid.console")

REOPEN_EVERY_POLLS = 30  # about once a second from a 30 Hz loop


class ConsolePort:
    """Serves console lines on one transport; call `poll()` from the loop (never blocks)."""

    def __init__(self, address: str, handler: ConsoleHandler, max_line: int = MAX_LINE_CHARS,
                 opener: Callable[[], Transport] | None = None):
        parsed = parse_address(address)
        self.address = address
        self.handler = handler
        self.max_line = max_line
        self._open = opener or (lambda: open_transport(parsed))
        self.transport: Transport | None = self._open()  # errors at start-up go to the user
        self.session = ConsoleSession()
        self._buffer = bytearray()
        self._discarding = False
        self._wait_polls = 0
        self.lines = 0
        self.reconnects = 0

    @property
    def peer_path(self) -> str | None:
        """The slave path to open when the console is on a new pty."""
        return getattr(self.transport, "peer_path", None)

    def poll(self) -> None:
        """Answer every complete line that arrived."""
        if self.transport is None:
            self._reopen()
            if self.transport is None:
                return
        try:
            data = self.transport.read(0.0)
        except LinkLost as exc:
            self._lost(exc)
            return
        if data:
            self._buffer += data
            self._answer_lines()

    def _answer_lines(self) -> None:
        while True:
            end = self._buffer.find(b"\n")
            if end < 0:
                if len(self._buffer) > self.max_line:
                    self._buffer.clear()
                    if not self._discarding:
                        self._reply([f"ERR line longer than {self.max_line} characters"])
                    self._discarding = True
                return
            raw = bytes(self._buffer[:end]).rstrip(b"\r")
            del self._buffer[: end + 1]
            if self._discarding:
                self._discarding = False  # the tail of an overlong line
                continue
            self.lines += 1
            try:
                line = raw.decode("utf-8")
            except UnicodeDecodeError:
                self._reply(["ERR not a text command"])
                continue
            self._reply(self.handler(line, self.session))

    def _reply(self, lines: list[str]) -> None:
        try:
            if self.transport is not None:
                self.transport.write("".join(f"{line}\r\n" for line in lines).encode("utf-8"))
        except LinkLost as exc:
            self._lost(exc)

    def _lost(self, exc: LinkLost) -> None:
        """A client went away (a listening TCP port takes the next one) or the device broke."""
        log.warning("console connection lost: %s", exc)
        self.session = ConsoleSession()
        self._buffer.clear()
        self._discarding = False
        if getattr(self.transport, "server", None) is None and self.transport is not None:
            self.transport.close()
            self.transport = None
            self._wait_polls = REOPEN_EVERY_POLLS

    def _reopen(self) -> None:
        if self._wait_polls > 0:
            self._wait_polls -= 1
            return
        try:
            self.transport = self._open()
            self.reconnects += 1
        except EnvidError as exc:
            log.warning("console cannot reopen %s: %s", self.address, exc)
            self._wait_polls = REOPEN_EVERY_POLLS

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()
            self.transport = None
