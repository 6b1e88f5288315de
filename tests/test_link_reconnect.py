"""A link that dies mid-run is reported and reopened with backoff; it never raises."""

from __future__ import annotations

import itertools
import time

from agent.errors import EnvidError, LinkLost
from agent.types import OdometrySample
from drivers.link import open_firmware_link, open_link
from drivers.transport import CrossoverTransport
from tests.link_fakes import ManualClock, loop_port


class Unplug:
    """A null-modem cable of loop:// ports that can be unplugged (reads raise) and whose
    reopening can be refused."""

    def __init__(self):
        self.to_agent, self.to_robot = loop_port("to-agent"), loop_port("to-robot")
        self.plugged = True
        self.opens = 0
        self.refuse_opens = 0

    def open(self):
        self.opens += 1
        if self.refuse_opens > 0:
            self.refuse_opens -= 1
            raise EnvidError("device not there")
        return Flaky(self)


class Flaky(CrossoverTransport):
    def __init__(self, owner: Unplug):
        super().__init__(rx=owner.to_agent, tx=owner.to_robot)
        self.owner = owner

    def read(self, timeout_s):
        if not self.owner.plugged:
            raise LinkLost("flaky: unplugged")
        return super().read(timeout_s)

    def close(self):
        pass  # the cable lives on, as a device node does


def test_read_error_reconnects_with_backoff_and_keeps_counters(caplog):
    clock, device = ManualClock(), Unplug()
    link = open_link(device.open, clock)
    robot = open_firmware_link(lambda: CrossoverTransport(rx=device.to_robot, tx=device.to_agent), clock)
    robot.send_odometry(OdometrySample(1, 0.0, 0.0, 0.0))
    assert [m.stamp_us for m in link.receive(0.05)] == [1]
    device.plugged, device.refuse_opens = False, 2
    assert link.receive(0.0) == [] and link.state == "reconnecting"
    assert "lost" in caplog.text
    attempts = []
    for _ in range(40):  # 4 s of simulated time in 0.1 s steps
        clock.t_us += 100_000
        before = device.opens
        link.receive(0.0)
        if device.opens > before:
            attempts.append(clock.t_us)
        if device.opens == 2:
            device.plugged = True
    # first retry after 0.25 s, then 0.5 s, then 1 s later: exponential backoff
    gaps = [b - a for a, b in itertools.pairwise(attempts)]
    assert len(attempts) == 3 and gaps == [500_000, 1_000_000]
    assert link.health().reconnects == 1 and link.state != "reconnecting"
    robot.send_odometry(OdometrySample(2, 0.0, 0.0, 0.0))
    assert [m.stamp_us for m in link.receive(0.05)] == [2]
    # counted across the outage: (heartbeat + odometry) before it and after it
    assert link.health().messages_in == 4


def test_serial_peer_of_a_closed_pty_keeps_retrying_without_raising():
    clock = ManualClock()
    agent = open_link("pty", clock)
    robot = open_firmware_link(f"{agent.peer_path}:115200", clock)
    robot.send_odometry(OdometrySample(1, 0.0, 0.0, 0.0))
    agent.close()
    for _ in range(20):
        clock.t_us += 500_000
        robot.receive(0.0)
        robot.send_odometry(OdometrySample(2, 0.0, 0.0, 0.0))
    assert robot.state == "reconnecting" and not robot.health().peer_alive
    robot.close()


def test_tcp_client_reconnects_after_the_server_drops_it():
    import socket

    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    clock = ManualClock()
    robot = open_firmware_link(f"tcpin:127.0.0.1:{port}", clock)
    agent = open_link(f"tcp:127.0.0.1:{port}", clock)

    def exchange(limit_s=2.0):
        got, end = [], time.monotonic() + limit_s
        while not got and time.monotonic() < end:
            robot.receive(0.01)
            robot.send_odometry(OdometrySample(clock.t_us, 0.0, 0.0, 0.0))
            got = agent.receive(0.01)
        return got

    assert exchange()
    robot.endpoint.transport.sock.close()  # the server side hangs up on the client
    robot.endpoint.transport.sock = None
    end = time.monotonic() + 3.0
    while agent.state != "reconnecting" and time.monotonic() < end:
        agent.receive(0.01)
    assert agent.state == "reconnecting"
    clock.t_us += 300_000
    assert exchange()
    assert agent.health().reconnects == 1
    agent.close()
    robot.close()
