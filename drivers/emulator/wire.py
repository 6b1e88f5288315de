"""An in-memory byte wire: two connected `drivers.transport.Transport` ends, no OS involved.

What one end writes, the other reads, in order. Reads never wait (there is no other thread
to wait for: in-process runs are stepped on a simulated clock), so `read(timeout_s)` returns
at once with everything that arrived, or b"". A closed end raises `LinkLost` like a broken
port. Used to run the emulator and an agent in one process (tests, the agent loop's
simulated runs).
"""

from __future__ import annotations

from agent.errors import LinkLost


class WireEnd:
    def __init__(self, inbox: bytearray, outbox: bytearray, description: str):
        self._inbox = inbox
        self._outbox = outbox
        self.description = description
        self.closed = False

    def read(self, timeout_s: float = 0.0) -> bytes:
        if self.closed:
            raise LinkLost(f"{self.description}: closed")
        data = bytes(self._inbox)
        self._inbox.clear()
        return data

    def write(self, data: bytes) -> None:
        if self.closed:
            raise LinkLost(f"{self.description}: closed")
        self._outbox.extend(data)

    def close(self) -> None:
        self.closed = True


def wire_pair(name: str = "wire") -> tuple[WireEnd, WireEnd]:
    """(robot end, agent end) of a new wire."""
    robot_to_agent, agent_to_robot = bytearray(), bytearray()
    return (WireEnd(agent_to_robot, robot_to_agent, f"{name} (robot end)"),
            WireEnd(robot_to_agent, agent_to_robot, f"{name} (agent end)"))
