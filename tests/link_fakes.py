"""Test doubles for link tests: a manual clock, a replaying transport, a loop:// cable."""

from __future__ import annotations

import serial

from drivers.transport import CrossoverTransport, SerialTransport
from tests.fake_link import SteppedClock


class ManualClock(SteppedClock):
    """Simulated time that tests move by hand."""

    def advance_s(self, dt_s: float) -> None:
        self.t_us += int(dt_s * 1e6)


class Replay:
    """A transport that hands out fed bytes, at most `step` per read, and records writes."""

    description = "replay"

    def __init__(self, data: bytes = b"", step: int = 4096):
        self.unread = bytearray(data)  # deleting from the front of a bytearray is cheap
        self.step = step
        self.written = b""

    def feed(self, data: bytes) -> None:
        self.unread += data

    def read(self, timeout_s: float) -> bytes:
        chunk = bytes(self.unread[:self.step])
        del self.unread[:self.step]
        return chunk

    def write(self, data: bytes) -> None:
        self.written += data

    def close(self) -> None:
        pass


def loop_port(name: str) -> SerialTransport:
    """A loop:// port with room for whole frames (both ends of a test run in one thread)."""
    port = serial.serial_for_url("loop://", baudrate=921600, timeout=0, do_not_open=True)
    port.buffer_size = 1 << 20
    port.open()
    return SerialTransport(port, name)


class LoopCable:
    """Two loop:// ports crossed: `agent_end()` / `robot_end()` open the two ends."""

    def __init__(self):
        self.to_agent, self.to_robot = loop_port("loop://to-agent"), loop_port("loop://to-robot")

    def agent_end(self) -> CrossoverTransport:
        return CrossoverTransport(rx=self.to_agent, tx=self.to_robot)

    def robot_end(self) -> CrossoverTransport:
        return CrossoverTransport(rx=self.to_robot, tx=self.to_agent)
