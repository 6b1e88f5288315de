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
from tests.link_fakes import LoopCable, ManualClock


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


def _join_loop(clock: ManualClock) -> Pair:
    cable = LoopCable()
    return Pair(open_link(cable.agent_end, clock), open_firmware_link(cable.robot_end, clock), clock)


def _join_udp(clock: ManualClock) -> Pair:
    port = _free_udp_port()
    agent = open_link(f"udpin:127.0.0.1:{port}", clock)
    return Pair(agent, open_firmware_link(f"udpout:127.0.0.1:{port}", clock), clock)


JOINS = {"pty": _join_pty, "loop": _join_loop, "udp": _join_udp}


@pytest.fixture(params=sorted(JOINS))
def pair(request):
    p = JOINS[request.param](ManualClock(1_000_000))
    # first heartbeats both ways (over UDP the robot's tells the listening agent where it is)
    p.robot.receive(0.0)
    collect(p.agent, lambda got: p.agent.health().peer_alive)
    p.clock.advance_s(1.0)
    p.agent.receive(0.0)
    p.robot.receive(0.0)  # both ends' next heartbeats are now due one second from here
    # wait for both heartbeats of each end (over UDP the agent's first went nowhere); a loaded
    # machine may hand pty bytes over late, so wait for counts, not for a time
    collect(p.agent, lambda got: p.agent.health().messages_in >= 2)
    robot_expects = 1 if request.param == "udp" else 2
    collect(p.robot, lambda got: p.robot.health().messages_in >= robot_expects)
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
    pair.robot.send_observation(Observation("Y#3", 2.0, 0.5, cov, 13_500, class_id="Y", facing_rad=-0.75,
                                            facing_var_rad2=0.125))
    pair.robot.send_exploration(ExplorationStatus(14_000, True, 4))
    pair.robot.send_frame(CameraFrame(15_000, image=_small_image()), frame_index=7)
    got = collect(pair.agent, lambda g: len(_of(CameraFrame, g)) == 1)

    (odo,) = _of(OdometrySample, got)
    assert (odo.stamp_us, odo.x_m, odo.y_m) == (10_000, 1.25, -0.5)
    assert odo.theta_rad == pytest.approx(2.0, abs=1e-6)
    (head,) = _of(HeadState, got)
    assert head.stamp_us == 12_000
    assert (head.pan_rad, head.tilt_rad) == pytest.approx((0.4, 0.1), abs=1e-6)
    obs, classed = _of(Observation, got)
    assert obs.landmark_id == "RGB" and obs.stamp_us == 13_000
    assert (obs.range_m, obs.bearing_rad) == pytest.approx((1.7, -0.3), abs=1e-6)
    np.testing.assert_allclose(obs.cov_rb, cov, rtol=1e-6)
    assert obs.class_id == "" and np.isnan(obs.facing_rad) and np.isnan(obs.facing_var_rad2)
    assert (classed.landmark_id, classed.class_id, classed.facing_rad, classed.facing_var_rad2) == (
        "Y#3", "Y", -0.75, 0.125)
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
        heard = pair.agent.health().messages_in
        pair.robot.receive(0.0)
        collect(pair.agent, lambda g, heard=heard: pair.agent.health().messages_in > heard)
    assert pair.agent.health().peer_alive
    before = pair.agent.health().messages_in
    pair.clock.advance_s(2.9)
    pair.agent.receive(0.0)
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
    collect(pair.agent, lambda g: pair.agent.health().messages_in - start >= 4)
    collect(pair.agent, lambda g: False, limit_s=0.05)  # and nothing more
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


def test_the_emulator_as_the_robot(pair):
    """The software robot on the robot's end of each transport: its stream arrives typed and
    at its rates, and it hears the agent's identification."""
    from agent.models.robot_profile import load_robot_profile
    from agent.models.world import load_world
    from drivers.emulator.runner import Emulator
    from drivers.emulator.scenario import EmulatorConfig
    from tests.conftest import REPO

    world = load_world(REPO / "configs" / "worlds" / "aibo_place_a.yaml")
    emu = Emulator(world, load_robot_profile(world.robot), EmulatorConfig(seed=3), pair.robot, pair.clock)
    start_us = pair.clock.now_us()
    got: list = []
    for k in range(1, 51):  # one second in 20 ms slices, the agent reading in between
        emu.step(start_us + k * 20_000)
        got += pair.agent.receive(0.0)
    got += collect(pair.agent, lambda g: len(_of(OdometrySample, got + g)) >= 51
                   and len(_of(CameraFrame, got + g)) >= 24)
    got += collect(pair.agent, lambda g: False, limit_s=0.05)
    odometry = _of(OdometrySample, got)
    assert len(odometry) == 51  # t = 0 .. 1 s at 50 Hz
    assert set(np.diff([o.stamp_us for o in odometry])) == {20_000}
    assert len(_of(HeadState, got)) == 51
    frames = _of(CameraFrame, got)
    assert 24 <= len(frames) <= 26  # 25 Hz
    import cv2

    assert cv2.imdecode(np.frombuffer(frames[-1].encoded, np.uint8), cv2.IMREAD_COLOR).shape[:2] == (144, 176)
    assert _of(ExplorationStatus, got) and pair.agent.health().bad_crc == 0
    estimate = EnvEstimate("identified", 1, "aibo-place-a", 0.9, 0.01, 2, "aibo-place-b", 0.5, 4, 4, "ok")
    pair.agent.send_estimate(estimate, stamp_us=pair.clock.now_us(), n_mapped=4, db_revision=1)
    end = time.monotonic() + 2.0
    while not emu.agent_log.identifications and time.monotonic() < end:
        emu.step(pair.clock.now_us() + 20_000)
    (report,) = emu.agent_log.identifications
    assert (report.state, report.env_id, report.env_name) == ("identified", 1, "aibo-place-a")
