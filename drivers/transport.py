"""Byte streams the link runs over: serial ports and pyserial URLs, a pty, UDP, TCP.

Every transport reads with a timeout (b"" when nothing came) and raises `LinkLost` when the
stream broke (EOF, unplugged device, socket error); the link then reopens it. Opening a
transport raises `EnvidError` with a message a user can act on.
"""

from __future__ import annotations

import contextlib
import errno
import os
import queue
import select
import socket
import time
import tty
from collections.abc import Callable
from typing import Protocol

import serial
from serial.urlhandler import protocol_loop

from agent.errors import EnvidError, LinkLost
from agent.ports import Clock

READ_CHUNK = 65536
#: How long a write may wait for a full output buffer (a peer that does not read) before the
#: rest is dropped, as bytes on a serial line are lost when nobody listens: the loop never stalls.
#: (In simulated time the emulator waits instead: see `PtyTransport.write_wait_s`.)
WRITE_WAIT_S = 0.25
#: Without a descriptor to poll, how long writes are dropped unwaited after a stall.
STALL_MEMORY_S = 1.0


class StallMemory:
    """After a write waited WRITE_WAIT_S in vain, later writes are dropped without waiting until
    the output is writable again. A peer that is gone costs one stall, not one per message,
    while a slow reader that is there keeps its back-pressure (a simulated-time emulator runs
    exactly as fast as its reader takes the bytes)."""

    def __init__(self, fileno: Callable[[], int] | None):
        self._fileno = fileno
        self._since: float | None = None
        self.count = 0  # writes that waited WRITE_WAIT_S in vain

    def stalled(self) -> bool:
        """True while the peer still does not read: drop this write at once."""
        if self._since is None:
            return False
        if self._fileno is not None:
            _, ready, _ = select.select([], [self._fileno()], [], 0)
            still = not ready
        else:
            still = time.monotonic() - self._since < STALL_MEMORY_S
        if not still:
            self._since = None
        return still

    def timed_out(self) -> None:
        self._since = time.monotonic()
        self.count += 1


class Transport(Protocol):
    description: str

    def read(self, timeout_s: float) -> bytes: ...

    def write(self, data: bytes) -> None: ...

    def close(self) -> None: ...


class SerialTransport:
    """A pyserial port: a device path with baud rate, or a URL (`loop://`, `socket://…`).

    `loop://` is a queue inside this process, so nobody can drain it while a write waits: a
    write that does not fit is dropped whole at once (a partial frame would only be noise),
    and one that fits never waits.
    """

    def __init__(self, port: serial.SerialBase, description: str):
        self.port = port
        self._loop = port if isinstance(port, protocol_loop.Serial) else None
        self.port.write_timeout = None if self._loop is not None else WRITE_WAIT_S
        self.description = description
        self.dropped_bytes = 0
        try:
            port.fileno()
            self.stall = StallMemory(port.fileno)
        except (AttributeError, NotImplementedError, OSError, serial.SerialException):
            self.stall = StallMemory(None)  # URL handlers (loop://, socket://) have no descriptor

    def read(self, timeout_s: float) -> bytes:
        try:
            self.port.timeout = max(0.0, timeout_s)
            first = self.port.read(1)
            if not first:
                return b""
            waiting = self.port.in_waiting
            return first + (self.port.read(waiting) if waiting else b"")
        except (serial.SerialException, OSError) as exc:
            raise LinkLost(f"{self.description}: read failed: {exc}") from exc

    def write(self, data: bytes) -> None:
        if self.stall.stalled() or (self._loop is not None and
                                    len(data) > self._loop.buffer_size - self._loop.out_waiting):
            self.dropped_bytes += len(data)
            return
        try:
            self.port.write(data)
        except (serial.SerialTimeoutException, queue.Full):
            # queue.Full: pyserial's loop:// buffer overflowed, its way of timing out
            self.dropped_bytes += len(data)
            self.stall.timed_out()
        except (serial.SerialException, OSError) as exc:
            raise LinkLost(f"{self.description}: write failed: {exc}") from exc

    def close(self) -> None:
        with contextlib.suppress(serial.SerialException, OSError):
            self.port.close()


_GONE = select.POLLHUP | select.POLLNVAL  # nobody has the slave open; the master was closed


class PtyTransport:
    """The master side of a new pseudo-terminal; the peer opens `peer_path` as a serial port.

    The peer may close and reopen the slave: while nobody has it open (`attached` is False)
    reads bring nothing and writes are dropped at once, as bytes on a serial line nobody
    listens to; peer loss otherwise shows as missing heartbeats.

    `write_wait_s` is how long a write waits for an attached peer that does not read before
    the rest is dropped; None waits as long as the peer stays attached: back-pressure, so that
    a simulated-time robot runs exactly as fast as its reader takes the bytes and loses none.
    """

    def __init__(self) -> None:
        self.master_fd, slave_fd = os.openpty()
        try:
            tty.setraw(slave_fd)  # the line settings outlive this descriptor
            self.peer_path = os.ttyname(slave_fd)
        finally:
            os.close(slave_fd)
        os.set_blocking(self.master_fd, False)
        self.description = f"pty {self.peer_path}"
        self.dropped_bytes = 0
        self.write_wait_s: float | None = WRITE_WAIT_S  # the owner may allow a slow reader longer
        self.stall = StallMemory(lambda: self.master_fd)

    def _events(self, mask: int, timeout_s: float | None) -> int:
        poller = select.poll()
        poller.register(self.master_fd, mask)
        ready = poller.poll(None if timeout_s is None else max(0.0, timeout_s) * 1e3)
        return ready[0][1] if ready else 0

    @property
    def attached(self) -> bool:
        """True while some process has the slave open (the master sees no hang-up)."""
        try:
            return not self._events(select.POLLOUT, 0.0) & _GONE
        except OSError:
            return False

    def read(self, timeout_s: float) -> bytes:
        try:
            events = self._events(select.POLLIN, timeout_s)
            if events & select.POLLIN:
                return os.read(self.master_fd, READ_CHUNK)
            if events & _GONE:
                time.sleep(max(0.0, timeout_s))  # nobody attached: poll would not wait
        except BlockingIOError:
            pass
        except OSError as exc:
            if exc.errno != errno.EIO:  # EIO: the slave was closed since the poll
                raise LinkLost(f"{self.description}: read failed: {exc}") from exc
        return b""

    def write(self, data: bytes) -> None:
        """Write, waiting for a slow reader (see `write_wait_s`); bytes that nobody attached
        drains are dropped (a serial line sends whether or not anyone listens). After one wait in
        vain, writes drop at once until the reader drains the pty again (StallMemory), so a
        robot with nobody listening runs on."""
        if self.stall.stalled():
            self.dropped_bytes += len(data)
            return
        view = memoryview(data)
        deadline = None if self.write_wait_s is None else time.monotonic() + self.write_wait_s
        try:
            while view:
                left_s = None if deadline is None else deadline - time.monotonic()
                events = self._events(select.POLLOUT, left_s)
                if events & _GONE or not events & select.POLLOUT:
                    self.dropped_bytes += len(view)
                    if not events & _GONE:
                        self.stall.timed_out()
                    return
                with contextlib.suppress(BlockingIOError):
                    view = view[os.write(self.master_fd, view):]
        except OSError as exc:
            raise LinkLost(f"{self.description}: write failed: {exc}") from exc

    def close(self) -> None:
        with contextlib.suppress(OSError):
            os.close(self.master_fd)


class UdpTransport:
    """UDP: `udpin` binds and answers whoever wrote last; `udpout` sends to a fixed peer;
    `udpbcast` (broadcast) sends to a broadcast address until a peer writes, then answers that
    peer (as mavutil's udpbcast does: the broadcast finds the peer, the replies go to it alone).

    Datagrams are read as a byte stream. UDP has no EOF: a silent peer is found by heartbeats.
    """

    def __init__(self, host: str, port: int, listen: bool, broadcast: bool = False):
        self.listen = listen
        self.broadcast = broadcast and not listen
        kind = "udpin" if listen else "udpbcast" if self.broadcast else "udpout"
        self.description = f"{kind}:{host}:{port}"
        try:
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            if self.broadcast:
                self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
            if listen:
                self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                self.sock.bind((host, port))
                self.peer: tuple[str, int] | None = None
            else:
                self.peer = (socket.gethostbyname(host), port)
        except OSError as exc:
            raise EnvidError(f"cannot open {self.description}: {exc.strerror or exc}") from exc
        self.sock.setblocking(False)

    def read(self, timeout_s: float) -> bytes:
        try:
            ready, _, _ = select.select([self.sock], [], [], max(0.0, timeout_s))
            if not ready:
                return b""
            data, sender = self.sock.recvfrom(READ_CHUNK)
        except (BlockingIOError, ConnectionRefusedError):
            return b""
        except OSError as exc:
            raise LinkLost(f"{self.description}: read failed: {exc}") from exc
        if self.listen or self.broadcast:
            self.peer = sender
            self.broadcast = False  # found: from now on, replies go to that peer alone
        return data

    def write(self, data: bytes) -> None:
        if self.peer is None:
            return  # nobody wrote to us yet: like a radio, bytes go nowhere
        try:
            for start in range(0, len(data), 1400):
                self.sock.sendto(data[start:start + 1400], self.peer)
        except (BlockingIOError, ConnectionRefusedError):
            pass  # a full buffer or an absent peer loses datagrams, as UDP does
        except OSError as exc:
            raise LinkLost(f"{self.description}: write failed: {exc}") from exc

    def close(self) -> None:
        self.sock.close()


class TcpTransport:
    """TCP: `tcp` connects to a server; `tcpin` listens and serves one client at a time.

    `write_wait_s` as for `PtyTransport`: None waits as long as the peer stays connected.
    """

    def __init__(self, host: str, port: int, listen: bool):
        self.description = f"{'tcpin' if listen else 'tcp'}:{host}:{port}"
        self.server: socket.socket | None = None
        self.sock: socket.socket | None = None
        self.dropped_bytes = 0
        self.write_wait_s: float | None = WRITE_WAIT_S
        # Asked only while a client is connected (write checks self.sock first).
        self.stall = StallMemory(lambda: self.sock.fileno() if self.sock is not None else -1)
        try:
            if listen:
                self.server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                self.server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                self.server.bind((host, port))
                self.server.listen(1)
                self.server.setblocking(False)
            else:
                self.sock = socket.create_connection((host, port), timeout=2.0)
                self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                self.sock.setblocking(False)
        except OSError as exc:
            self.close()
            raise EnvidError(f"cannot open {self.description}: {exc.strerror or exc}") from exc

    @property
    def attached(self) -> bool:
        """True while a peer is connected."""
        return self.sock is not None

    def _client(self, timeout_s: float) -> socket.socket | None:
        """The connected socket; a listening server accepts a waiting client first."""
        if self.sock is None and self.server is not None:
            ready, _, _ = select.select([self.server], [], [], max(0.0, timeout_s))
            if ready:
                with contextlib.suppress(BlockingIOError):
                    self.sock, _ = self.server.accept()
                    self.sock.setblocking(False)
        return self.sock

    def _drop(self, why: str) -> bytes:
        """Forget the client. A server keeps listening for the next one; a client has lost the link."""
        if self.sock is not None:
            self.sock.close()
            self.sock = None
        if self.server is None:
            raise LinkLost(f"{self.description}: {why}")
        return b""

    def read(self, timeout_s: float) -> bytes:
        try:
            sock = self._client(timeout_s)
            if sock is None:
                return b""
            ready, _, _ = select.select([sock], [], [], max(0.0, timeout_s))
            if not ready:
                return b""
            data = sock.recv(READ_CHUNK)
        except BlockingIOError:
            return b""
        except OSError as exc:
            return self._drop(f"read failed: {exc}")
        return data or self._drop("peer closed the connection")

    def write(self, data: bytes) -> None:
        if self.sock is None or self.stall.stalled():
            self.dropped_bytes += len(data)
            return
        try:
            self.sock.settimeout(self.write_wait_s)
            self.sock.sendall(data)
        except TimeoutError:
            self.dropped_bytes += len(data)  # a peer that does not read: see WRITE_WAIT_S
            self.stall.timed_out()
        except OSError as exc:
            self._drop(f"write failed: {exc}")
        finally:
            if self.sock is not None:
                self.sock.setblocking(False)

    def close(self) -> None:
        for s in (self.sock, self.server):
            if s is not None:
                s.close()
        self.sock = self.server = None


class CrossoverTransport:
    """Two one-way streams as one duplex stream: read from `rx`, write to `tx`.

    Two `loop://` ports crossed this way make an in-process null-modem cable: each end writes
    into the port the other end reads.
    """

    def __init__(self, rx: Transport, tx: Transport):
        self.rx, self.tx = rx, tx
        self.description = f"crossover({rx.description} / {tx.description})"

    def read(self, timeout_s: float) -> bytes:
        return self.rx.read(timeout_s)

    def write(self, data: bytes) -> None:
        self.tx.write(data)

    def close(self) -> None:
        self.rx.close()
        self.tx.close()


class PacedTransport:
    """Writes no faster than a serial line of `baud` carries them (10 bits per byte, 8N1).

    A write blocks, on the injected clock, until the line would have sent the bytes: the
    back-pressure of a real UART, for running a pty or socket at a serial link's speed.
    """

    def __init__(self, inner: Transport, baud: int, clock: Clock):
        self.inner = inner
        self.baud = baud
        self.clock = clock
        self.description = f"{inner.description} paced at {baud} baud"
        self._line_free_us = clock.now_us()

    @property
    def peer_path(self) -> str | None:
        return getattr(self.inner, "peer_path", None)

    @property
    def attached(self) -> bool | None:
        return getattr(self.inner, "attached", None)

    def read(self, timeout_s: float) -> bytes:
        return self.inner.read(timeout_s)

    def write(self, data: bytes) -> None:
        start_us = max(self._line_free_us, self.clock.now_us())
        self._line_free_us = start_us + len(data) * 10 * 1_000_000 // self.baud
        self.inner.write(data)
        self.clock.sleep_until_us(self._line_free_us)

    def close(self) -> None:
        self.inner.close()
