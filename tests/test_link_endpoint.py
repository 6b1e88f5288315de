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
