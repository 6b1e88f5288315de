"""The pure codec: framing in fragmented streams, typed round trips, counters, signing."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.generator.mavcrc import x25crc

import firmware_proto
from agent.types import EnvEstimate, ExplorationStatus, HeadState, LinkCounters, Observation, OdometrySample
from drivers import mavlink_codec as mc

KEY = bytes(range(32))
HYPOTHESIS = settings(derandomize=True, max_examples=200, deadline=None)


def robot_codec(**kw) -> mc.MavlinkCodec:
    return mc.MavlinkCodec(1, 1, **kw)


def agent_codec(**kw) -> mc.MavlinkCodec:
    return mc.MavlinkCodec(1, 191, **kw)


def odometry_bytes(codec: mc.MavlinkCodec, stamps) -> bytes:
    return b"".join(codec.encode(mc.encode_odometry(codec.mav, OdometrySample(s, 0.5, 0.25, 0.1)))
                    for s in stamps)


def test_frames_split_at_every_byte_boundary_decode_once():
    tx = robot_codec()
    stream = odometry_bytes(tx, range(3))
    for cut in range(1, len(stream)):
        rx = agent_codec()
        msgs = rx.decode(stream[:cut]) + rx.decode(stream[cut:])
        assert [m.time_usec for m in msgs] == [0, 1, 2]
        assert rx.counters.bad_crc == 0 and rx.counters.messages_in == 3


def test_byte_by_byte_feeding_recovers_everything():
    tx, rx = robot_codec(), agent_codec()
    stream = odometry_bytes(tx, range(4))
    msgs = [m for b in stream for m in rx.decode(bytes([b]))]
    assert [m.time_usec for m in msgs] == [0, 1, 2, 3]


@HYPOTHESIS
@given(x=st.floats(-1e3, 1e3), y=st.floats(-1e3, 1e3), theta=st.floats(-math.pi + 1e-6, math.pi - 1e-6),
       stamp=st.integers(0, 2**63 - 1))
def test_odometry_round_trip(x, y, theta, stamp):
    tx, rx = robot_codec(), agent_codec()
    (msg,) = rx.decode(tx.encode(mc.encode_odometry(tx.mav, OdometrySample(stamp, x, y, theta))))
    got = mc.decode_odometry(msg)
    assert got.stamp_us == stamp
    # floats travel as float32: relative error ~6e-8, quaternion → yaw loses a little more
    assert got.x_m == pytest.approx(x, rel=1e-6, abs=1e-6)
    assert got.y_m == pytest.approx(y, rel=1e-6, abs=1e-6)
    assert math.remainder(got.theta_rad - theta, 2 * math.pi) == pytest.approx(0.0, abs=2e-6)


def test_odometry_in_a_z_down_frame_is_mirrored_into_rep103():
    d = firmware_proto.dialect()
    tx = robot_codec()
    q = [math.cos(0.25), 0.0, 0.0, math.sin(0.25)]  # yaw 0.5 rad clockwise seen from above (FRD)
    msg = tx.mav.odometry_encode(7, d.MAV_FRAME_LOCAL_FRD, d.MAV_FRAME_BODY_FRD, 1.0, 2.0, 0.0, q,
                                 0, 0, 0, 0, 0, 0, [math.nan] * 21, [math.nan] * 21)
    got = mc.decode_odometry(msg)
    assert (got.x_m, got.y_m) == (1.0, -2.0)
    assert got.theta_rad == pytest.approx(-0.5, abs=1e-9)


@HYPOTHESIS
@given(pan=st.floats(-2.5, 2.5), tilt=st.floats(-1.2, 1.2), stamp_ms=st.integers(0, 2**32 - 1))
def test_head_round_trip_through_gimbal_attitude(pan, tilt, stamp_ms):
    tx, rx = robot_codec(), agent_codec()
    (msg,) = rx.decode(tx.encode(mc.encode_head(tx.mav, HeadState(stamp_ms * 1000, pan, tilt))))
    assert msg.get_type() == "GIMBAL_DEVICE_ATTITUDE_STATUS"
    got = mc.decode_head(msg)
    assert got.stamp_us == stamp_ms * 1000
    assert got.pan_rad == pytest.approx(pan, abs=1e-5)
    assert got.tilt_rad == pytest.approx(tilt, abs=1e-5)


def test_observation_round_trip_and_invalid_covariances_rejected():
    tx, rx = robot_codec(), agent_codec()
    cov = np.array([[0.04, -0.002], [-0.002, 0.01]])
    obs = Observation("GYR", 2.5, 1.25, cov, 99)
    (msg,) = rx.decode(tx.encode(mc.encode_observation(tx.mav, obs)))
    got = mc.decode_observation(msg)
    assert (got.landmark_id, got.stamp_us, got.range_m, got.bearing_rad) == ("GYR", 99, 2.5, 1.25)
    np.testing.assert_allclose(got.cov_rb, cov, rtol=1e-6)
    for bad in ([[0.04, 0.1], [0.1, 0.01]], [[-1.0, 0], [0, 1.0]], [[math.nan, 0], [0, 1.0]]):
        m = mc.encode_observation(tx.mav, Observation("GYR", 2.5, 1.25, np.array(bad), 99))
        (decoded,) = rx.decode(tx.encode(m))
        assert mc.decode_observation(decoded) is None
    (decoded,) = rx.decode(tx.encode(mc.encode_observation(tx.mav, Observation("GYR", -1.0, 0, cov, 1))))
    assert mc.decode_observation(decoded) is None


def test_an_observation_without_the_extension_fields_decodes_as_before():
    """Firmware built before class_code, facing and var_facing sends the 44-byte payload of the
    base fields; the extensions leave the message's CRC_EXTRA as it was, so its frames still pass."""
    d = firmware_proto.dialect()
    assert d.MAVLink_env_landmark_observation_message.crc_extra == 163  # the value before the extensions
    old = struct.pack("<Qfffff16s", 99, 2.5, 1.25, 0.04, 0.01, -0.002, b"GYR")
    msg_id = d.MAVLINK_MSG_ID_ENV_LANDMARK_OBSERVATION
    header = struct.pack("<BBBBBBBHB", mc.MARKER_V2, len(old), 0, 0, 0, 1, 1, msg_id & 0xFFFF, msg_id >> 16)
    crc = x25crc(header[1:] + old + bytes([163])).crc
    for rx in (agent_codec(), agent_codec(records=mc.AGENT_RECORDS)):  # pymavlink's decode, the fast reader
        (msg,) = rx.decode(header + old + struct.pack("<H", crc))
        got = msg.record if isinstance(msg, mc.TypedFrame) else mc.decode_observation(msg)
        assert (got.landmark_id, got.stamp_us, got.range_m, got.bearing_rad) == ("GYR", 99, 2.5, 1.25)
        np.testing.assert_allclose(got.cov_rb, [[0.04, -0.002], [-0.002, 0.01]], rtol=1e-6)
        assert got.class_id == "" and math.isnan(got.facing_rad) and math.isnan(got.facing_var_rad2)


def test_observation_class_and_facing_round_trip_and_bad_facings_are_dropped():
    tx, rx = robot_codec(), agent_codec()
    cov = np.array([[0.04, -0.002], [-0.002, 0.01]])

    def sent(**extension) -> Observation | None:
        (msg,) = rx.decode(tx.encode(mc.encode_observation(tx.mav, Observation("Y#2", 2.5, 1.25, cov, 99,
                                                                                **extension))))
        return mc.decode_observation(msg)

    got = sent(class_id="Y", facing_rad=0.25, facing_var_rad2=0.0625)  # exact in float32
    assert (got.landmark_id, got.class_id, got.facing_rad, got.facing_var_rad2) == ("Y#2", "Y", 0.25, 0.0625)
    assert sent(class_id="Y#2").class_id == ""  # a class that is the id is no class of its own
    for unmeasured in ({}, {"facing_rad": 0.5}, {"facing_var_rad2": 0.1}, {"facing_rad": 0.5, "facing_var_rad2": 0.0}):
        got = sent(**unmeasured)
        assert math.isnan(got.facing_rad) and math.isnan(got.facing_var_rad2), unmeasured
    for bad in ({"facing_rad": math.inf, "facing_var_rad2": 0.1}, {"facing_rad": 0.5, "facing_var_rad2": -0.1},
                {"facing_rad": 0.5, "facing_var_rad2": math.inf}):
        assert sent(**bad) is None, bad


def test_exploration_and_status_round_trip():
    tx, rx = robot_codec(), agent_codec()
    (m1, m2) = rx.decode(tx.encode(mc.encode_exploration(tx.mav, ExplorationStatus(5, True, 6)))
                         + tx.encode(mc.encode_status(tx.mav, 9, "x" * 80)))
    assert mc.decode_exploration(m1) == ExplorationStatus(5, True, 6)
    assert mc.decode_status(m2) == mc.StatusReport(7, "x" * 50)  # severity clamped, text cut


@pytest.mark.parametrize("state", ["undefined", "unknown", "identified"])
def test_estimate_round_trip(state):
    tx, rx = agent_codec(), robot_codec()
    env_id = None if state != "identified" else 17
    est = EnvEstimate(state, env_id, "living-room" if env_id else None, 0.5, 1.5 if env_id else math.inf,
                      None, None, math.inf, 3, 8, "why")
    (msg,) = rx.decode(tx.encode(mc.encode_estimate(tx.mav, est, 123, 8, 4)))
    report = mc.decode_estimate(msg)
    assert report == mc.IdentificationReport(123, state, env_id, est.env_name or "", 0.5, est.score,
                                             math.inf, 3, 8, 4)


def test_a_changed_room_travels_as_a_flag_and_a_count():
    tx, rx = agent_codec(), robot_codec()
    est = EnvEstimate("identified", 3, "lab", 0.75, 1.5, 4, "hall", 40.0, 15, 16, "match",
                      changed_landmarks=("L07", "L11"))
    (msg,) = rx.decode(tx.encode(mc.encode_estimate(tx.mav, est, 5, 16, 2)))
    assert msg.flags == firmware_proto.dialect().ENV_ID_FLAGS_CHANGED
    report = mc.decode_estimate(msg)
    assert report == mc.IdentificationReport(5, "identified", 3, "lab", 0.75, 1.5, 40.0, 15, 16, 2,
                                             changed=True, n_changed=2)


# ENV_IDENTIFICATION's payload before <extensions/>: time_usec 8, env_index, confidence, best_score,
# second_score, db_revision 4 each, n_matched, n_mapped 2 each, state 1, env_name 32 (bytes).
BASE_PAYLOAD_LEN = 8 + 5 * 4 + 2 * 2 + 1 + 32


def without_extensions(frame: bytes, payload_len: int) -> bytes:
    """The frame as a sender built from the dialect before its extensions would send it:
    payload cut to `payload_len`, length and checksum (over header and payload, then CRC_EXTRA,
    which covers only the fields before the extensions) recomputed."""
    from pymavlink.generator.mavcrc import x25crc

    header = bytearray(frame[:mc.HEADER_LEN])
    header[1] = payload_len
    crc = x25crc(bytes(header[1:]) + frame[mc.HEADER_LEN:mc.HEADER_LEN + payload_len])
    crc.accumulate(bytes([firmware_proto.dialect().MAVLink_env_identification_message.crc_extra]))
    return bytes(header) + frame[mc.HEADER_LEN:mc.HEADER_LEN + payload_len] + crc.crc.to_bytes(2, "little")


def test_an_identification_without_the_extension_fields_decodes_with_defaults():
    """Firmware (or an agent) built before the extensions: nothing changed, and it still decodes."""
    tx, rx = agent_codec(), robot_codec()
    est = EnvEstimate("identified", 3, "lab", 0.9, 1.2, 4, "hall", 40.0, 15, 16, "match",
                      changed_landmarks=("L07",), map_time_us=4_000_000)
    frame = tx.encode(mc.encode_estimate(tx.mav, est, 5, 16, 2))
    assert frame[1] > BASE_PAYLOAD_LEN  # the extension fields are on the wire
    (msg,) = rx.decode(without_extensions(frame, BASE_PAYLOAD_LEN))
    assert rx.counters.bad_crc == 0
    report = mc.decode_estimate(msg)
    assert (report.state, report.env_id, report.env_name, report.n_matched) == ("identified", 3, "lab", 15)
    assert (report.changed, report.n_changed, report.map_time_us) == (False, 0, 0)


def test_an_identification_carries_the_robot_time_of_the_map_it_answered():
    tx, rx = agent_codec(), robot_codec()
    est = EnvEstimate("identified", 3, "lab", 0.9, 1.2, 4, "hall", 40.0, 15, 16, "match",
                      map_time_us=123_456_789_012)
    (msg,) = rx.decode(tx.encode(mc.encode_estimate(tx.mav, est, 123_600_000_000, 16, 2)))
    report = mc.decode_estimate(msg)
    assert (report.stamp_us, report.map_time_us) == (123_600_000_000, 123_456_789_012)


def test_unknown_ids_are_counted_only_when_framing_confirms_them():
    tx, rx = robot_codec(), agent_codec()
    frame = bytearray(tx.encode(tx.mav.heartbeat_encode(0, 0, 0, 0, 0)))
    frame[7:10] = (4_000_000).to_bytes(3, "little")
    tail = odometry_bytes(tx, [1])
    assert [m.time_usec for m in rx.decode(bytes(frame) + tail)] == [1]
    assert rx.counters.unknown_ids == 1
    # an unknown frame is not trusted until the next byte shows a frame follows it
    rx2 = agent_codec()
    assert rx2.decode(bytes(frame)) == [] and rx2.counters.unknown_ids == 0
    assert [m.time_usec for m in rx2.decode(tail)] == [1] and rx2.counters.unknown_ids == 1


def test_sequence_gaps_are_counted_per_sender():
    tx, other, rx = robot_codec(), mc.MavlinkCodec(2, 1), agent_codec()
    data = odometry_bytes(tx, [0])
    tx.mav.seq = (tx.mav.seq + 4) % 256
    data += odometry_bytes(other, [5]) + odometry_bytes(tx, [1])
    assert len(rx.decode(data)) == 3
    assert rx.counters.seq_gaps == 4


def test_sequence_wraps_without_a_gap():
    tx, rx = robot_codec(), agent_codec()
    tx.mav.seq = 254
    assert len(rx.decode(odometry_bytes(tx, range(4)))) == 4
    assert rx.counters.seq_gaps == 0


def frames_in_order(codec: mc.MavlinkCodec, n: int) -> list[bytes]:
    return [codec.encode(mc.encode_odometry(codec.mav, OdometrySample(i, 0.0, 0.0, 0.0))) for i in range(n)]


def test_one_reordered_frame_or_one_duplicate_is_not_a_loss():
    frames = frames_in_order(robot_codec(), 6)
    swapped, doubled = agent_codec(), agent_codec()
    assert len(swapped.decode(b"".join(frames[i] for i in (0, 1, 3, 2, 4, 5)))) == 6
    assert len(doubled.decode(b"".join(frames[i] for i in (0, 1, 2, 2, 3, 4, 5)))) == 7
    assert (swapped.counters.seq_gaps, swapped.counters.seq_reordered, swapped.counters.seq_duplicates) == (0, 1, 0)
    assert (doubled.counters.seq_gaps, doubled.counters.seq_reordered, doubled.counters.seq_duplicates) == (0, 0, 1)


def test_one_percent_adjacent_swaps_over_ten_thousand_frames_lose_nothing():
    frames = frames_in_order(robot_codec(), 10_000)
    rng = np.random.default_rng(12)
    order = list(range(len(frames)))
    swaps = 0
    for i in range(0, len(order) - 1, 2):  # disjoint neighbour pairs, each swapped with p = 2 %
        if rng.random() < 0.02:
            order[i], order[i + 1] = order[i + 1], order[i]
            swaps += 1
    assert 60 <= swaps <= 140  # about 1 % of the frames arrive out of order
    rx = agent_codec()
    assert len(rx.decode(b"".join(frames[i] for i in order))) == len(frames)
    assert rx.counters.seq_gaps == 0 and rx.counters.seq_reordered == swaps and rx.counters.seq_duplicates == 0


@st.composite
def lossy_shuffled_streams(draw):
    """(frames as they arrive, numbered as sent 0, 1, 2 …; frames dropped; neighbour swaps).
    Frame 0 opens the stream and the last one closes it; runs of drops stay below the window;
    swaps are of disjoint neighbours in arrival order."""
    n = draw(st.integers(3, 1200))
    dropped = draw(st.sets(st.integers(1, n - 2), max_size=n // 3))
    run = 0
    for i in range(n):
        run = run + 1 if i in dropped else 0
        if run >= mc.SEQ_WINDOW - 2:
            dropped.discard(i)
            run = 0
    arrival = [i for i in range(n) if i not in dropped]
    last_pair = (len(arrival) - 3) // 2  # pair k swaps arrivals 2k + 1 and 2k + 2
    pairs = draw(st.sets(st.integers(0, last_pair), max_size=len(arrival) // 4)) if last_pair >= 0 else set()
    for k in pairs:
        arrival[2 * k + 1], arrival[2 * k + 2] = arrival[2 * k + 2], arrival[2 * k + 1]
    return arrival, len(dropped), len(pairs)


@HYPOTHESIS
@given(lossy_shuffled_streams(), st.integers(0, 255))
def test_gaps_count_the_frames_dropped_and_swaps_count_as_reorders(stream, first_seq):
    arrival, dropped, swaps = stream
    counters = LinkCounters()
    tracker = mc.SequenceTracker(first_seq)
    for i in arrival[1:]:
        tracker.count((first_seq + i) % 256, counters)
    assert (counters.seq_gaps, counters.seq_reordered, counters.seq_duplicates) == (dropped, swaps, 0)


def test_bad_crc_is_counted_and_the_next_frame_survives():
    tx, rx = robot_codec(), agent_codec()
    good = odometry_bytes(tx, [1, 2])
    first_len = len(good) // 2
    broken = bytearray(good)
    broken[first_len - 3] ^= 0x40  # inside the first frame's payload
    assert [m.time_usec for m in rx.decode(bytes(broken))] == [2]
    assert rx.counters.bad_crc >= 1


# ---------------------------------------------------------------- signing

def signed(**kw) -> mc.SigningConfig:
    return mc.SigningConfig(KEY, **kw)


def test_signed_stream_is_accepted_and_unsigned_rejected():
    tx_signed = robot_codec(signing=signed(initial_timestamp=1000))
    tx_plain = robot_codec()
    rx = agent_codec(signing=signed())
    assert len(rx.decode(odometry_bytes(tx_signed, [1, 2]))) == 2
    assert rx.decode(odometry_bytes(tx_plain, [3])) == []
    assert rx.counters.rejected_signature == 1 and rx.counters.bad_crc == 0


def test_forged_signature_rejected():
    rx = agent_codec(signing=signed())
    forger = robot_codec(signing=mc.SigningConfig(bytes(32), initial_timestamp=5000))
    assert rx.decode(odometry_bytes(forger, [1])) == []
    assert rx.counters.rejected_signature == 1


def test_far_future_forgery_does_not_lock_out_the_genuine_stream():
    genuine = robot_codec(signing=signed(initial_timestamp=10_000))
    rx = agent_codec(signing=signed())
    assert len(rx.decode(odometry_bytes(genuine, [1]))) == 1
    # same sender ids and link id, wrong key, timestamp years ahead
    forger = robot_codec(signing=mc.SigningConfig(bytes(32), initial_timestamp=2**47))
    assert rx.decode(odometry_bytes(forger, [666])) == []
    assert [m.time_usec for m in rx.decode(odometry_bytes(genuine, [2, 3]))] == [2, 3]
    assert rx.mav.signing.timestamp < 2**40
    assert rx.counters.rejected_signature == 1


def test_replayed_signed_frame_rejected():
    genuine = robot_codec(signing=signed(initial_timestamp=10_000))
    rx = agent_codec(signing=signed())
    frame = odometry_bytes(genuine, [1])
    assert len(rx.decode(frame)) == 1
    assert rx.decode(frame) == []
    assert rx.counters.rejected_signature == 1


def signing_timestamp(frame: bytes) -> int:
    """The 48-bit timestamp of a signed MAVLink 2 frame (link id, timestamp, signature at its end)."""
    return int.from_bytes(frame[-12:-6], "little")


@HYPOTHESIS
@given(st.integers(-2**47, 2**40), st.lists(st.integers(-2**47, 2**40), min_size=1, max_size=30))
def test_signing_timestamps_increase_and_follow_the_clock_never_below_zero(initial, clock_stamps):
    """Any clock, even one before 2015 or one that steps back: what is sent is
    max(previous + 1, clock, 0), and the receiver accepts every frame."""
    clock = iter(clock_stamps)
    tx = robot_codec(signing=signed(initial_timestamp=initial, clock_stamp=lambda: next(clock)))
    rx = agent_codec(signing=signed())
    previous = max(initial, 0) - 1
    for reading in clock_stamps:
        frame = tx.encode(tx.mav.heartbeat_encode(6, 8, 0, 0, 4))
        assert signing_timestamp(frame) == max(previous + 1, reading, 0)
        previous = signing_timestamp(frame)
        assert len(rx.decode(frame)) == 1


def test_signing_key_must_be_32_bytes():
    with pytest.raises(ValueError, match="32 bytes"):
        mc.SigningConfig(b"short")


def test_non_finite_robot_values_are_dropped_and_counted_by_the_link():
    from drivers.link import open_link
    from tests.link_fakes import ManualClock, Replay

    tx = robot_codec()
    data = b"".join(tx.encode(m) for m in (
        mc.encode_odometry(tx.mav, OdometrySample(1, math.nan, 0.0, 0.0)),
        mc.encode_head(tx.mav, HeadState(2000, math.inf, 0.0)),
        mc.encode_odometry(tx.mav, OdometrySample(3, 1.0, 0.0, 0.0)),
    ))
    link = open_link(lambda: Replay(data), ManualClock())
    assert [m.stamp_us for m in link.receive(0.0)] == [3]
    assert link.counters.malformed == 2
