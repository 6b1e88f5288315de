"""One suite of link behaviour, run unchanged over a real pty, over loop:// and over UDP on
loopback. The robot's end is `FirmwareLink`; each parameter of `pair` is one way to join them.

Time is a manual clock shared by both ends; transports still move bytes in real time, so
`collect` polls until the expected messages are in (or a generous real-time limit passes).
"""

from __future__ import annotations

import socket
import time
from dataclasses import dataclass

import numpy as np
import pytest
import serial

from agent.types import (
    CameraFrame,
    EnvEstimate,
    ExplorationStatus,
    HeadState,
    Observation,
    OdometrySample,
)
from drivers.link import AgentLink, FirmwareLink, open_firmware_link, open_link
from drivers.mavlink_codec import IdentificationReport, StatusReport
from drivers.transport import CrossoverTransport, SerialTransport


class ManualClock:
    def __init__(self, start_us: int = 1_000_000):
        self.t_us = start_us

    def now_us(self) -> int:
        return self.t_us

    def sleep_until_us(self, stamp_us: int) -> None:
        self.t_us = max(self.t_us, stamp_us)

    def advance_s(self, dt_s: float) -> None:
        self.t_us += int(dt_s * 1e6)


@dataclass
class Pair:
    agent: AgentLink
    robot: FirmwareLink
    clock: ManualClock


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _join_pty(clock: ManualClock) -> Pair:
    agent = open_link("pty", clock)
    return Pair(agent, open_firmware_link(f"{agent.peer_path}:921600", clock), clock)


def _loop_port(name: str) -> SerialTransport:
    port = serial.serial_for_url("loop://", baudrate=921600, timeout=0, do_not_open=True)
    port.buffer_size = 1 << 20  # room for a whole frame: both ends run in this one thread
    port.open()
    return SerialTransport(port, name)


def _join_loop(clock: ManualClock) -> Pair:
    a_to_r, r_to_a = _loop_port("loop://a"), _loop_port("loop://b")
    agent = open_link(lambda: CrossoverTransport(rx=r_to_a, tx=a_to_r), clock)
    return Pair(agent, open_firmware_link(lambda: CrossoverTransport(rx=a_to_r, tx=r_to_a), clock), clock)


def _join_udp(clock: ManualClock) -> Pair:
    port = _free_udp_port()
    agent = open_link(f"udpin:127.0.0.1:{port}", clock)
    return Pair(agent, open_firmware_link(f"udpout:127.0.0.1:{port}", clock), clock)


JOINS = {"pty": _join_pty, "loop": _join_loop, "udp": _join_udp}


@pytest.fixture(params=sorted(JOINS))
def pair(request):
    p = JOINS[request.param](ManualClock())
    # first heartbeats both ways (over UDP the robot's tells the listening agent where it is)
    p.robot.receive(0.0)
    collect(p.agent, lambda got: p.agent.health().peer_alive)
    p.clock.advance_s(1.0)
    p.agent.receive(0.0)
    p.robot.receive(0.0)  # both ends' next heartbeats are now due one second from here
    collect(p.agent, lambda got: False, limit_s=0.1)
    collect(p.robot, lambda got: False, limit_s=0.1)
    collect(p.robot, lambda got: p.robot.health().peer_alive)
    assert p.agent.health().peer_alive and p.robot.health().peer_alive
    yield p
    p.robot.close()
    p.agent.close()


def collect(link, done, limit_s: float = 3.0) -> list:
    """receive() until done(got) is true or limit_s of real time passed."""
    got: list = []
    end = time.monotonic() + limit_s
    while not done(got) and time.monotonic() < end:
        got += link.receive(0.01)
    return got


def _of(kind, got):
    return [m for m in got if isinstance(m, kind)]


def _small_image() -> np.ndarray:
    yy, xx = np.mgrid[0:144, 0:176]
    return np.dstack([xx * 255 // 175, yy * 255 // 143, (xx + yy) % 256]).astype(np.uint8)


def test_every_robot_message_arrives_typed(pair):
    cov = np.array([[0.02, 0.001], [0.001, 0.003]])
    pair.robot.send_odometry(OdometrySample(10_000, 1.25, -0.5, 2.0))
    pair.robot.send_head(HeadState(12_000, 0.4, 0.1))
    pair.robot.send_observation(Observation("RGB", 1.7, -0.3, cov, 13_000))
    pair.robot.send_exploration(ExplorationStatus(14_000, True, 4))
    pair.robot.send_frame(CameraFrame(15_000, image=_small_image()), frame_index=7)
    got = collect(pair.agent, lambda g: len(_of(CameraFrame, g)) == 1)

    (odo,) = _of(OdometrySample, got)
    assert (odo.stamp_us, odo.x_m, odo.y_m) == (10_000, 1.25, -0.5)
    assert odo.theta_rad == pytest.approx(2.0, abs=1e-6)
    (head,) = _of(HeadState, got)
    assert head.stamp_us == 12_000
    assert (head.pan_rad, head.tilt_rad) == pytest.approx((0.4, 0.1), abs=1e-6)
    (obs,) = _of(Observation, got)
    assert obs.landmark_id == "RGB" and obs.stamp_us == 13_000
    assert (obs.range_m, obs.bearing_rad) == pytest.approx((1.7, -0.3), abs=1e-6)
    np.testing.assert_allclose(obs.cov_rb, cov, rtol=1e-6)
    (expl,) = _of(ExplorationStatus, got)
    assert expl == ExplorationStatus(14_000, True, 4)
    (frame,) = _of(CameraFrame, got)
    assert frame.stamp_us == 15_000 and frame.encoded[:2] == b"\xff\xd8"
    import cv2

    decoded = cv2.imdecode(np.frombuffer(frame.encoded, np.uint8), cv2.IMREAD_COLOR)
    assert decoded.shape == (144, 176, 3)
    # JPEG is lossy; a smooth gradient comes back within a few grey levels
    assert np.abs(decoded.astype(int) - _small_image()).mean() < 4


def test_estimate_and_status_reach_the_robot(pair):
    estimate = EnvEstimate("identified", 3, "kitchen", 0.875, 0.25, 1, "hall", 2.5, 6, 9, "ok")
    pair.agent.send_estimate(estimate, stamp_us=55_000, n_mapped=9, db_revision=12)
    pair.agent.send_status(4, "map saved")
    got = collect(pair.robot, lambda g: len(g) >= 2)
    (report,) = _of(IdentificationReport, got)
    assert report == IdentificationReport(55_000, "identified", 3, "kitchen", 0.875, 0.25, 2.5, 6, 9, 12)
    assert _of(StatusReport, got) == [StatusReport(4, "map saved")]


def test_heartbeats_once_per_second_and_peer_lost_after_three(pair):
    for _ in range(5):  # the robot's last heartbeat goes out at the last step
        pair.clock.advance_s(1.0)
        pair.robot.receive(0.0)
        collect(pair.agent, lambda g: False, limit_s=0.03)
    assert pair.agent.health().peer_alive
    before = pair.agent.health().messages_in
    pair.clock.advance_s(2.9)
    collect(pair.agent, lambda g: False, limit_s=0.05)
    assert pair.agent.health().peer_alive and pair.agent.state == "alive"
    pair.clock.advance_s(0.2)
    pair.agent.receive(0.0)
    assert not pair.agent.health().peer_alive and pair.agent.state == "peer-lost"
    pair.robot.receive(0.0)  # the robot's next heartbeat is overdue: it goes out now
    collect(pair.agent, lambda g: pair.agent.health().peer_alive)
    assert pair.agent.health().peer_alive
    heartbeats = pair.agent.health().messages_in - before
    assert heartbeats == 1


def test_heartbeat_rate_is_one_hertz(pair):
    start = pair.agent.health().messages_in
    for _ in range(40):  # 4 s in 0.1 s steps
        pair.clock.advance_s(0.1)
        pair.robot.receive(0.0)
    collect(pair.agent, lambda g: pair.agent.health().messages_in - start >= 4, limit_s=1.0)
    assert pair.agent.health().messages_in - start == 4


def test_counters_count_both_ways_and_sequence_gaps(pair):
    a0, r0 = pair.agent.health(), pair.robot.health()
    for i in range(5):
        pair.robot.send_odometry(OdometrySample(i, 0.0, 0.0, 0.0))
    pair.robot.mav.seq = (pair.robot.mav.seq + 3) % 256  # three messages "lost" on the way
    pair.robot.send_odometry(OdometrySample(9, 0.0, 0.0, 0.0))
    got = collect(pair.agent, lambda g: len(g) >= 6)
    assert [m.stamp_us for m in got] == [0, 1, 2, 3, 4, 9]
    a1, r1 = pair.agent.health(), pair.robot.health()
    assert r1.messages_out - r0.messages_out == 6
    assert a1.messages_in - a0.messages_in == 6
    assert a1.seq_gaps - a0.seq_gaps == 3
    assert a1.bad_crc == a0.bad_crc and a1.unknown_ids == a0.unknown_ids


def test_garbage_and_unknown_ids_are_counted_and_skipped(pair):
    rng = np.random.default_rng(5)
    raw = pair.robot.endpoint.transport
    codec = pair.robot.endpoint.codec
    unknown = bytearray(codec.encode(codec.mav.heartbeat_encode(0, 0, 0, 0, 0)))
    unknown[7:10] = (4_000_000).to_bytes(3, "little")  # an id no dialect of ours knows
    for i in range(6):
        raw.write(rng.integers(0, 256, 40, dtype=np.uint8).tobytes().replace(b"\xfd", b"\x00"))
        raw.write(bytes(unknown))
        pair.robot.send_odometry(OdometrySample(100 + i, float(i), 0.0, 0.0))
    raw.write(b"\xfd\x05\x00" + bytes(40))  # a frame start with a wrong checksum
    pair.robot.send_exploration(ExplorationStatus(200, False, 1))
    got = collect(pair.agent, lambda g: len(g) >= 7)
    assert [m.stamp_us for m in got] == [100, 101, 102, 103, 104, 105, 200]
    health = pair.agent.health()
    assert health.unknown_ids == 6
    assert health.bad_crc >= 1
