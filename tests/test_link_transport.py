"""Transports: a peer that does not read costs one stall, not one per write; back-pressure
comes back as soon as it reads again."""

from __future__ import annotations

import os
import time

import serial

from drivers.transport import WRITE_WAIT_S, PtyTransport, SerialTransport


def test_pty_with_nobody_reading_stalls_once_then_drops_at_once():
    pty = PtyTransport()
    try:
        t0 = time.monotonic()
        for _ in range(400):  # 400 kB into a buffer of a few tens of kB
            pty.write(bytes(1000))
        elapsed = time.monotonic() - t0
        assert WRITE_WAIT_S * 0.9 < elapsed < WRITE_WAIT_S * 4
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
            time.sleep(0.05)
            assert os.read(peer, 65536).endswith(b"hello")
        finally:
            os.close(peer)
    finally:
        pty.close()


def test_loop_port_overflow_is_dropped_not_raised():
    port = serial.serial_for_url("loop://", baudrate=921600, timeout=0)
    t = SerialTransport(port, "loop://")
    t0 = time.monotonic()
    for _ in range(20):
        t.write(bytes(1000))  # the loop buffer holds 4096 bytes
    assert time.monotonic() - t0 < WRITE_WAIT_S * 4
    assert t.dropped_bytes >= 15_000
    assert len(t.read(0.0)) == 4096
