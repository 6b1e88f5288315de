"""The codec's own payload reader gives exactly the records pymavlink's decoder gives."""

from __future__ import annotations

import math
import struct

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.generator.mavcrc import x25crc

import firmware_proto
from agent.types import HeadState, Observation, OdometrySample
from drivers import mavlink_codec as mc

HYPOTHESIS = settings(derandomize=True, max_examples=300, deadline=None)
RECORDS = {**mc.AGENT_RECORDS, "HEARTBEAT": mc.HEARTBEAT}
TYPES = {t.msgname: t for t in firmware_proto.dialect().mavlink_map.values()}


def frame(name: str, payload: bytes, seq: int = 7, system: int = 1, component: int = 1) -> bytes:
    """An unsigned MAVLink 2 frame of message `name` with a valid checksum, whatever the payload."""
    msg_id = TYPES[name].id
    header = struct.pack("<BBBBBBBHB", mc.MARKER_V2, len(payload), 0, 0, seq, system, component,
                         msg_id & 0xFFFF, msg_id >> 16)
    crc = x25crc(header[1:] + payload + bytes([TYPES[name].crc_extra])).crc
    return header + payload + struct.pack("<H", crc)


def comparable(record: object) -> object:
    """A record as something == compares (an Observation's covariance is an array)."""
    if isinstance(record, Observation):
        return (record.landmark_id, record.range_m, record.bearing_rad, record.cov_rb.tolist(), record.stamp_us,
                record.class_id, repr(record.facing_rad), repr(record.facing_var_rad2))  # repr: NaN == NaN
    return record


def both_ways(data: bytes) -> tuple[list, list]:
    """(the typed frames the fast reader gives, the records of pymavlink's decode) of one stream."""
    fast = mc.MavlinkCodec(1, 191, records=RECORDS).decode(data)
    plain = mc.MavlinkCodec(1, 191).decode(data)
    return fast, [RECORDS[m.get_type()].from_message(m) for m in plain]


def assert_same(fast: list, records: list, plain_stream: bytes) -> None:
    assert [comparable(f.record) for f in fast] == [comparable(r) for r in records]
    plain = mc.MavlinkCodec(1, 191).decode(plain_stream)
    assert [(f.get_type(), f.get_srcSystem(), f.get_srcComponent(), f.get_seq(), bytes(f.get_msgbuf()))
            for f in fast] == [(m.get_type(), m.get_srcSystem(), m.get_srcComponent(), m.get_seq(),
                                bytes(m.get_msgbuf())) for m in plain]


@HYPOTHESIS
@given(name=st.sampled_from(sorted(RECORDS)), payload=st.binary(min_size=0, max_size=255),
       seq=st.integers(0, 255), component=st.integers(0, 255))
def test_any_payload_reads_as_pymavlink_reads_it(name, payload, seq, component):
    """Any bytes: short payloads (MAVLink 2 cuts trailing zeros), long ones (newer senders), NaN,
    infinities, strings without NUL or with bytes beyond ASCII."""
    data = frame(name, payload, seq, component=component)
    fast, records = both_ways(data)
    assert len(fast) == len(records) == 1 and isinstance(fast[0], mc.TypedFrame)
    assert_same(fast, records, data)


floats = st.floats(width=32, allow_nan=True, allow_infinity=True)


@HYPOTHESIS
@given(x=floats, y=floats, theta=floats, pan=floats, tilt=floats, r=floats, b=floats, vr=floats, vb=floats,
       c=floats, stamp=st.integers(0, 2**63 - 1), code=st.text(max_size=20))
def test_encoded_field_values_read_as_pymavlink_reads_them(x, y, theta, pan, tilt, r, b, vr, vb, c, stamp, code):
    tx = mc.MavlinkCodec(1, 1)
    cov = np.array([[vr, c], [c, vb]])
    msgs = [mc.encode_odometry(tx.mav, OdometrySample(stamp, x, y, theta)),
            mc.encode_head(tx.mav, HeadState(stamp, pan, tilt)),
            tx.mav.env_landmark_observation_encode(stamp, r, b, vr, vb, c, code.encode("utf-8")[:16]),
            mc.encode_observation(tx.mav, Observation(code or "A", r, b, cov, stamp)),
            mc.encode_observation(tx.mav, Observation(code or "A", r, b, cov, stamp, class_id=code[::-1],
                                                      facing_rad=x, facing_var_rad2=y)),
            mc.encode_heartbeat(tx.mav, 10, 0, powering_off=math.isnan(x))]
    data = b"".join(tx.encode(m) for m in msgs)
    fast, records = both_ways(data)
    assert len(fast) == 6
    assert_same(fast, records, data)


def test_a_bad_checksum_is_counted_and_the_next_frame_survives_on_the_fast_path():
    good = frame("ENV_EXPLORATION_STATUS", bytes(range(11)))
    bad = bytearray(good)
    bad[-1] ^= 0xFF
    codec = mc.MavlinkCodec(1, 191, records=RECORDS)
    out = codec.decode(bytes(bad) + good)
    assert [f.get_type() for f in out] == ["ENV_EXPLORATION_STATUS"]
    assert codec.counters.bad_crc == 1 and codec.counters.messages_in == 1


def test_a_signed_link_reads_typed_frames_through_pymavlink_and_gives_the_same_records():
    key = mc.SigningConfig(bytes(range(32)))
    tx = mc.MavlinkCodec(1, 1, key)
    data = tx.encode(mc.encode_odometry(tx.mav, OdometrySample(5, 1.0, 2.0, 0.5)))
    signed = mc.MavlinkCodec(1, 191, key, records=RECORDS)
    (got,) = signed.decode(data)
    (plain,) = mc.MavlinkCodec(1, 191, key).decode(data)
    assert isinstance(got, mc.TypedFrame) and got.record == mc.decode_odometry(plain)
    assert mc.MavlinkCodec(1, 191, mc.SigningConfig(bytes(32)), records=RECORDS).decode(data) == []  # wrong key
