"""The line console's port: `tcpin:HOST:PORT` for several TCP clients at once, or a serial
device, a pty or another stream address for one peer (UDP, which has no connections, is refused).

Bytes in, text lines out to a handler, reply lines back. Lines end with LF (a CR before it is
dropped); replies end with CRLF, as serial terminals expect, and a reply line stays one line
whatever the handler returned (control characters in it are escaped). A line longer than
`max_line` or one that is not UTF-8 text is answered with `ERR` and never reaches the handler.

Every connection has its own session, and a new connection starts a new, unauthenticated one.
`tcpin` serves up to `max_clients` clients at once (one more is told so and closed) and closes
a client that sent no command for `idle_timeout_s`; on a pty or serial line (one peer, nothing
to close) the idle timeout ends an authenticated session instead. A broken stream (an unplugged
adapter) is reopened at a later poll. Each poll answers at most one line per connection, and a
TCP client that does not read its replies is not read either: no client can lengthen a tick
beyond one command or make the agent's memory grow.

A console reachable over the network (anything but a loopback address, a pty, a serial device
or loop://) refuses to start unless a token guards it.
"""

from __future__ import annotations

import contextlib
import ipaddress
import logging
import socket
from collections.abc import Callable

from agent.errors import EnvidError, LinkLost
from agent.ports import MAX_LINE_CHARS, Clock, ConsoleCounters, ConsoleHandler, ConsoleSession
from drivers.address import Address, AddressError, open_transport, parse_address
from drivers.transport import READ_CHUNK, Transport

log = logging.getLogger("envid.console")

REOPEN_EVERY_POLLS = 30  # about once a second from a 30 Hz loop
LOCAL_URLS = ("loop://",)  # pyserial URLs that never leave the process


def reachable_over_network(address: Address) -> bool:
    """True unless the address is a pty, a serial device, an in-process URL or a loopback host
    (a host name counts as reachable: it may resolve to anything)."""
    if address.kind in ("pty", "serial"):
        return False
    if address.kind == "url":
        return not address.target.startswith(LOCAL_URLS)
    if address.target == "localhost":
        return False
    try:
        return not ipaddress.ip_address(address.target).is_loopback
    except ValueError:
        return True


class ConsolePort:
    """Serves console lines; call `poll()` from the loop (never blocks).

    clock: times the idle timeout. guarded: a console token is configured (required for an
    address reachable over the network). counters: shared with the command set, for `stats`.
    """

    def __init__(self, address: str, handler: ConsoleHandler, clock: Clock, *, max_clients: int,
                 idle_timeout_s: float, guarded: bool, counters: ConsoleCounters | None = None,
                 max_line: int = MAX_LINE_CHARS, opener: Callable[[], Transport] | None = None):
        parsed = parse_address(address)
        if parsed.kind in ("udpin", "udpout", "udpbcast"):
            raise AddressError(f"console {address}: UDP has no connections to give each client its own "
                               "session; use tcpin:HOST:PORT, a pty or a serial port")
        if not guarded and reachable_over_network(parsed):
            raise AddressError(f"console {address} is reachable over the network: set console.token "
                               "in the config first, or serve it on 127.0.0.1, a pty or a serial port")
        self.address = address
        self.handler = handler
        self.clock = clock
        self.max_clients = max_clients
        self.idle_us = int(idle_timeout_s * 1e6)
        self.max_line = max_line
        self.counters = counters if counters is not None else ConsoleCounters()
        self.connections: list[_Connection] = []
        self._wait_polls = 0
        self._server: socket.socket | None = None
        if parsed.kind == "tcpin" and opener is None:
            self._server = _listen(parsed, backlog=max_clients)
            self._open: Callable[[], Transport] | None = None
        else:
            self._open = opener or (lambda: open_transport(parsed))
            self._add(self._open())  # errors at start-up go to the user

    @property
    def peer_path(self) -> str | None:
        """The slave path to open when the console is on a new pty."""
        return getattr(self.connections[0].stream, "peer_path", None) if self.connections else None

    def poll(self) -> None:
        """Take new clients (or reopen a broken stream), then answer one line per connection."""
        now_us = self.clock.now_us()
        if self._server is not None:
            self._accept(self._server, now_us)
        elif not self.connections:
            self._reopen()
        for conn in list(self.connections):
            try:
                self._serve(conn, now_us)
            except LinkLost as exc:
                self._lost(conn, exc)

    def close(self) -> None:
        for conn in self.connections:
            conn.stream.close()
        self.connections.clear()
        if self._server is not None:
            self._server.close()
            self._server = None

    # -- connections ---------------------------------------------------------------------------
    def _add(self, stream: Transport) -> None:
        self.counters.connections += 1
        self.connections.append(_Connection(stream, self.clock.now_us()))

    def _accept(self, server: socket.socket, now_us: int) -> None:
        # The backlog holds at most max_clients waiting clients (the kernel may add one).
        for _ in range(self.max_clients + 1):
            try:
                sock, peer = server.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                log.warning("console cannot accept a client: %s", exc)
                return
            client = _ClientSocket(sock, f"console client {peer[0]}:{peer[1]}")
            if len(self.connections) >= self.max_clients:
                self.counters.refused_clients += 1
                _say_and_close(client, f"ERR too many console clients ({self.max_clients}); try later")
            else:
                self._add(client)

    def _serve(self, conn: _Connection, now_us: int) -> None:
        if conn.replies_sent():
            if b"\n" not in conn.buffer:
                conn.buffer += conn.stream.read(0.0)
            reply = self._next_reply(conn)
            if reply is not None:
                self.counters.lines += 1
                conn.heard_us = now_us
                conn.stream.write(frame(reply))
                return
        if now_us - conn.heard_us > self.idle_us:
            self._idle(conn, now_us)

    def _next_reply(self, conn: _Connection) -> list[str] | None:
        """The reply to the next complete line in the buffer; None while there is none."""
        while True:
            end = conn.buffer.find(b"\n")
            if end < 0:
                if len(conn.buffer) <= self.max_line:
                    return None
                conn.buffer.clear()
                if conn.discarding:
                    return None
                conn.discarding = True
                self.counters.bad_lines += 1
                return [f"ERR line longer than {self.max_line} characters"]
            raw = bytes(conn.buffer[:end]).rstrip(b"\r")
            del conn.buffer[: end + 1]
            if not conn.discarding:
                break
            conn.discarding = False  # the tail of an overlong line
        try:
            line = raw.decode("utf-8")
        except UnicodeDecodeError:
            self.counters.bad_lines += 1
            return ["ERR not a text command"]
        return self.handler(line, conn.session)

    def _idle(self, conn: _Connection, now_us: int) -> None:
        if isinstance(conn.stream, _ClientSocket):
            self.counters.idle_closed += 1
            self.connections.remove(conn)
            _say_and_close(conn.stream, f"ERR no command for {self.idle_us / 1e6:g} s; closing")
        elif conn.session.authenticated:  # one fixed peer: end its session, keep the line
            self.counters.idle_closed += 1
            conn.session = ConsoleSession()
        conn.heard_us = now_us

    def _lost(self, conn: _Connection, exc: LinkLost) -> None:
        """A client went away, or the device broke (reopened at a later poll)."""
        log.info("console connection lost: %s", exc)
        conn.stream.close()
        self.connections.remove(conn)
        if self._open is not None:
            self._wait_polls = REOPEN_EVERY_POLLS

    def _reopen(self) -> None:
        if self._open is None:  # a TCP server takes clients instead
            return
        if self._wait_polls > 0:
            self._wait_polls -= 1
            return
        try:
            self._add(self._open())
        except EnvidError as exc:
            log.warning("console cannot reopen %s: %s", self.address, exc)
            self._wait_polls = REOPEN_EVERY_POLLS


class _Connection:
    """One peer: its stream, its session, the bytes of its next lines, when it last sent one."""

    def __init__(self, stream: Transport, now_us: int):
        self.stream = stream
        self.session = ConsoleSession()
        self.buffer = bytearray()
        self.discarding = False  # inside an overlong line, until its newline
        self.heard_us = now_us

    def replies_sent(self) -> bool:
        """False while earlier replies still wait to go out: a client that does not read its
        replies is not read either."""
        return not isinstance(self.stream, _ClientSocket) or self.stream.flush()


class _ClientSocket:
    """One accepted TCP client, never blocking: what the kernel cannot take yet waits in `pending`."""

    def __init__(self, sock: socket.socket, description: str):
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock = sock
        self.description = description
        self.pending = bytearray()

    def read(self, timeout_s: float) -> bytes:
        try:
            data = self.sock.recv(READ_CHUNK)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError as exc:
            raise LinkLost(f"{self.description}: read failed: {exc}") from exc
        if not data:
            raise LinkLost(f"{self.description}: closed the connection")
        return data

    def write(self, data: bytes) -> None:
        self.pending += data
        self.flush()

    def flush(self) -> bool:
        """Send what waits; True when nothing is left."""
        try:
            while self.pending:
                del self.pending[: self.sock.send(self.pending)]
        except (BlockingIOError, InterruptedError):
            pass
        except OSError as exc:
            raise LinkLost(f"{self.description}: write failed: {exc}") from exc
        return not self.pending

    def close(self) -> None:
        self.sock.close()


def frame(lines: list[str]) -> bytes:
    """Reply lines on the wire: CRLF after each, control characters escaped (`\\n`, `\\x1b`)."""
    return "".join(f"{_printable(line)}\r\n" for line in lines).encode("utf-8")


def _printable(text: str) -> str:
    if text.isprintable():
        return text
    return "".join(ch if ch.isprintable() else ch.encode("unicode_escape").decode("ascii") for ch in text)


def _say_and_close(client: _ClientSocket, text: str) -> None:
    """Best effort: a last line to a client being turned away, then close."""
    with contextlib.suppress(LinkLost):
        client.write(frame([text]))
    client.close()


def _listen(address: Address, backlog: int) -> socket.socket:
    family = socket.AF_INET6 if ":" in address.target else socket.AF_INET
    try:
        server = socket.create_server((address.target, address.port), family=family, backlog=backlog)
    except OSError as exc:
        raise AddressError(f"cannot open console {address}: {exc.strerror or exc}") from exc
    server.setblocking(False)
    return server
