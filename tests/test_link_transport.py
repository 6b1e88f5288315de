"""Transports: a peer that does not read costs one stall (a wait of WRITE_WAIT_S), not one per
write; writes get through again as soon as it reads."""

from __future__ import annotations

import contextlib
import os
import select
import time

import serial

from drivers.transport import PtyTransport, SerialTransport


def test_pty_with_nobody_reading_stalls_once_then_drops_at_once():
    pty = PtyTransport()
    try:
        for _ in range(400):  # 400 kB into a buffer of a few tens of kB
            pty.write(bytes(1000))
        assert pty.stall.count == 1  # one wait of WRITE_WAIT_S, then drops without waiting
        assert pty.dropped_bytes > 300_000
        # the peer opens the slave and reads: writes get through again
        peer = os.open(pty.peer_path, os.O_RDONLY | os.O_NONBLOCK)
        try:
            while True:
                try:
                    if not os.read(peer, 65536):
                        break
                except BlockingIOError:
                    break
            before = pty.dropped_bytes
            pty.write(b"hello")
            assert pty.dropped_bytes == before
            seen, end = b"", time.monotonic() + 3.0
            while not seen.endswith(b"hello") and time.monotonic() < end:
                select.select([peer], [], [], 0.1)
                with contextlib.suppress(BlockingIOError):
                    seen += os.read(peer, 65536)
            assert seen.endswith(b"hello")
        finally:
            os.close(peer)
    finally:
        pty.close()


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
