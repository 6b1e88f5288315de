"""The endpoint under load and at its edges: floods, heartbeat-only liveness, sends while down."""

from __future__ import annotations

from agent.types import OdometrySample
from drivers import mavlink_codec as mc
from drivers.link import MAX_READ_BYTES, open_link
from tests.link_fakes import ManualClock, Replay


def odometry_stream(n: int) -> bytes:
    tx = mc.MavlinkCodec(1, 1)
    return b"".join(tx.encode(mc.encode_odometry(tx.mav, OdometrySample(i, 0.0, 0.0, 0.0))) for i in range(n))


def test_a_flood_larger_than_one_poll_loses_nothing():
    data = odometry_stream(12_000)
    assert len(data) > 2 * MAX_READ_BYTES
    replay = Replay(data)
    link = open_link(lambda: replay, ManualClock())
    stamps, polls = [], 0
    while replay.unread or polls == 0:
        got = link.receive(0.0)
        polls += 1
        stamps += [m.stamp_us for m in got]
    assert stamps == list(range(12_000))
    assert polls >= 3  # each poll stops after MAX_READ_BYTES, so the loop keeps its rate


def test_only_heartbeats_keep_the_peer_alive():
    tx = mc.MavlinkCodec(1, 1)
    clock = ManualClock()
    replay = Replay(odometry_stream(5))
    link = open_link(lambda: replay, clock)
    link.receive(0.0)
    assert not link.health().peer_alive and link.state == "peer-lost"
    replay.feed(tx.encode(tx.mav.heartbeat_encode(10, 0, 0, 0, 4)))
    link.receive(0.0)
    assert link.health().peer_alive
    clock.t_us += 3_000_001
    assert not link.health().peer_alive


def test_heartbeat_goes_out_at_once_and_then_every_second():
    clock = ManualClock()
    replay = Replay(b"")
    link = open_link(lambda: replay, clock)
    rx = mc.MavlinkCodec(1, 1)
    beats = []
    for _ in range(35):  # 3.4 s in 0.1 s steps
        link.receive(0.0)
        beats += [clock.t_us for m in rx.decode(replay.written) if m.get_type() == "HEARTBEAT"]
        replay.written = b""
        clock.t_us += 100_000
    assert beats == [0, 1_000_000, 2_000_000, 3_000_000]


def heartbeat_from(system_id: int, component_id: int) -> bytes:
    codec = mc.MavlinkCodec(system_id, component_id)
    return codec.encode(codec.mav.heartbeat_encode(6, 8, 0, 0, 4))


def test_only_the_robots_heartbeat_keeps_it_alive():
    replay = Replay()
    link = open_link(lambda: replay, ManualClock())
    replay.feed(heartbeat_from(255, 190) + heartbeat_from(1, 100))  # a ground station; a camera of the robot
    link.receive(0.0)
    health = link.health()
    assert not health.peer_alive
    assert health.foreign_messages == 1 and health.ignored_heartbeats == 1
    replay.feed(heartbeat_from(1, 1))
    link.receive(0.0)
    assert link.health().peer_alive


def test_another_systems_data_is_dropped_and_counted():
    stranger = mc.MavlinkCodec(255, 1)
    replay = Replay(stranger.encode(mc.encode_odometry(stranger.mav, OdometrySample(7, 1.0, 0.0, 0.0))))
    link = open_link(lambda: replay, ManualClock())
    assert link.receive(0.0) == []
    assert link.health().foreign_messages == 1 and link.health().seq_gaps == 0


def test_on_loop_the_agent_does_not_hear_itself():
    clock = ManualClock()
    link = open_link("loop://", clock)
    for _ in range(5):
        link.receive(0.0)  # the first call sends a heartbeat; loop:// hands it back
        clock.advance_s(1.0)
    health = link.health()
    assert health.messages_out >= 5 and health.foreign_messages >= 4
    assert not health.peer_alive and link.state == "peer-lost"
