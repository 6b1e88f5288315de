"""Transports: in real time a peer that does not read costs one stall (a wait of WRITE_WAIT_S),
not one per write, and writes get through again as soon as it reads; in simulated time a pty
waits for an attached reader however slow (back-pressure) and drops only when nobody is attached."""

from __future__ import annotations

import contextlib
import os
import select
import threading
import time

import serial

from drivers.transport import WRITE_WAIT_S, PtyTransport, SerialTransport


def _drain(fd: int) -> bytes:
    """Everything readable from a non-blocking descriptor now."""
    out = b""
    while True:
        try:
            data = os.read(fd, 65536)
        except BlockingIOError:
            return out
        if not data:
            return out
        out += data


def test_a_pty_nobody_has_open_drops_at_once():
    pty = PtyTransport()
    try:
        assert not pty.attached
        pty.write(bytes(1000))
        assert pty.dropped_bytes == 1000 and pty.stall.count == 0  # no wait for nobody
        assert pty.read(0.0) == b""
    finally:
        pty.close()


def test_pty_with_a_peer_that_does_not_read_stalls_once_then_drops_at_once():
    pty = PtyTransport()
    peer = os.open(pty.peer_path, os.O_RDONLY | os.O_NONBLOCK | os.O_NOCTTY)
    try:
        assert pty.attached
        for _ in range(400):  # 400 kB into a buffer of a few tens of kB
            pty.write(bytes(1000))
        assert pty.stall.count == 1  # one wait of WRITE_WAIT_S, then drops without waiting
        assert pty.dropped_bytes > 300_000
        # the peer reads: writes get through again
        _drain(peer)
        before = pty.dropped_bytes
        pty.write(b"hello")
        assert pty.dropped_bytes == before
        seen, end = b"", time.monotonic() + 3.0
        while not seen.endswith(b"hello") and time.monotonic() < end:
            select.select([peer], [], [], 0.1)
            seen += _drain(peer)
        assert seen.endswith(b"hello")
        os.close(peer)
        assert not pty.attached
    finally:
        with contextlib.suppress(OSError):
            os.close(peer)
        pty.close()


def _slow_reader(path: str, pause_s: float, got: list[bytes], close_after_pause: bool = False) -> threading.Thread:
    """A peer that opens the slave, reads nothing for pause_s, then reads until hang-up (or closes)."""
    peer = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_NOCTTY)

    def read() -> None:
        time.sleep(pause_s)
        try:
            while not close_after_pause:
                select.select([peer], [], [], 0.2)
                try:
                    data = os.read(peer, 65536)
                except BlockingIOError:
                    continue
                except OSError:
                    return  # the master closed: EIO
                if not data:
                    return
                got.append(data)
        finally:
            os.close(peer)

    thread = threading.Thread(target=read)
    thread.start()
    return thread


def test_in_simulated_time_a_pty_waits_for_a_slow_reader_and_drops_nothing():
    """Back-pressure: the reader pauses longer than a real-time write would wait; every byte arrives."""
    pty = PtyTransport()
    pty.write_wait_s = None
    got: list[bytes] = []
    reader = _slow_reader(pty.peer_path, 2 * WRITE_WAIT_S, got)
    try:
        sent = bytes(range(256)) * 800  # 200 kB, several times what the pty holds
        for start in range(0, len(sent), 1000):
            pty.write(sent[start:start + 1000])
        assert pty.dropped_bytes == 0 and pty.stall.count == 0
        end = time.monotonic() + 10.0
        while sum(map(len, got)) < len(sent) and time.monotonic() < end:
            time.sleep(0.01)
    finally:
        pty.close()
        reader.join()
    assert b"".join(got) == sent


def test_in_simulated_time_a_write_ends_when_the_reader_lets_go():
    """Waiting for a reader lasts only while it is attached: one that closes does not hang the robot."""
    pty = PtyTransport()
    pty.write_wait_s = None
    reader = _slow_reader(pty.peer_path, 0.2, [], close_after_pause=True)
    try:
        for _ in range(200):
            pty.write(bytes(1000))
        assert pty.dropped_bytes > 100_000 and not pty.attached
    finally:
        pty.close()
        reader.join()


def test_a_full_loop_port_drops_whole_writes_without_waiting():
    port = serial.serial_for_url("loop://", baudrate=9600, timeout=0)
    t = SerialTransport(port, "loop://")
    for _ in range(200):
        t.write(bytes(1000))  # the loop buffer holds 4096 bytes; nobody reads
    assert t.stall.count == 0  # no write waited (a wait would be a tick lost every time)
    assert t.dropped_bytes == 196_000  # whole writes: what is in the queue are whole frames
    assert len(t.read(0.0)) == 4000
    t.write(bytes(1000))
    assert t.dropped_bytes == 196_000 and len(t.read(0.0)) == 1000
