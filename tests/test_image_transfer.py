"""Chunking and reassembly of frames over image transfer (pure, simulated arrival times)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers import mavlink_codec as mc
from drivers.image_transfer import CHUNK_BYTES, FrameReassembler, TransferLimits, frame_messages


def wire(msgs, records=None):
    """The messages as the receiver sees them: encoded and decoded again (chunks as typed frames
    given the agent's `records`, as AgentLink reads them; pymavlink's messages without)."""
    tx, rx = mc.MavlinkCodec(1, 1), mc.MavlinkCodec(1, 191, records=records)
    return rx.decode(b"".join(tx.encode(m) for m in msgs))


def payload(n: int, seed: int = 0) -> bytes:
    return np.random.default_rng(seed).integers(0, 256, n, dtype=np.uint8).tobytes()


def make(n: int, stamp_us: int = 777, seed: int = 0, records=None):
    mav = mc.MavlinkCodec(1, 1).mav
    data = payload(n, seed)
    return data, wire(frame_messages(mav, data, stamp_us, 3, 176, 144, 80), records)


@pytest.mark.parametrize("records", [None, mc.AGENT_RECORDS], ids=["pymavlink", "typed"])
@pytest.mark.parametrize("n", [1, CHUNK_BYTES - 1, CHUNK_BYTES, CHUNK_BYTES + 1, 5000])
def test_round_trip_keeps_bytes_and_the_capture_stamp(n, records):
    data, msgs = make(n, records=records)
    assert len(msgs) == 2 + -(-n // CHUNK_BYTES)
    chunk_type = mc.TypedFrame if records else object
    assert all(isinstance(m, chunk_type) for m in msgs if m.get_type() == "ENCAPSULATED_DATA")
    r = FrameReassembler()
    frames = [f for m in msgs if (f := r.accept(m, now_us=10)) is not None]
    assert len(frames) == 1
    assert frames[0].encoded == data and frames[0].stamp_us == 777
    assert r.counters.frames_ok == 1 and r.counters.frames_incomplete == 0


def test_chunks_in_any_order_and_duplicates():
    data, msgs = make(3000)
    head, chunks = msgs[:2], msgs[2:]
    order = np.random.default_rng(1).permutation(len(chunks))
    r = FrameReassembler()
    out = [r.accept(m, 0) for m in head + [chunks[i] for i in order] + [chunks[0]]]
    frames = [f for f in out if f is not None]
    assert [f.encoded for f in frames] == [data]
    assert r.counters.chunks_ignored == 1  # the late duplicate


def test_without_a_stamp_the_arrival_time_is_used():
    _data, msgs = make(600)
    r = FrameReassembler()
    frames = [f for m in msgs[1:] if (f := r.accept(m, now_us=4242)) is not None]
    assert frames[0].stamp_us == 4242


def test_a_stalled_frame_times_out_and_the_next_one_arrives():
    _, first = make(2000, seed=1)
    data, second = make(900, stamp_us=900, seed=2)
    r = FrameReassembler(TransferLimits(timeout_us=100_000))
    for m in first[:-1]:  # last chunk never comes
        assert r.accept(m, 0) is None
    r.expire(100_001)
    assert r.counters.frames_incomplete == 1
    assert r.accept(first[-1], 100_002) is None  # the straggler belongs to no frame
    frames = [f for m in second if (f := r.accept(m, 200_000)) is not None]
    assert [f.encoded for f in frames] == [data]


def test_a_new_handshake_abandons_the_unfinished_frame():
    _, first = make(2000, seed=1)
    data, second = make(700, seed=2)
    r = FrameReassembler()
    for m in first[:4]:
        r.accept(m, 0)
    frames = [f for m in second if (f := r.accept(m, 1)) is not None]
    assert [f.encoded for f in frames] == [data]
    assert r.counters.frames_incomplete == 1


def test_declared_size_over_the_cap_is_rejected_and_its_chunks_ignored():
    _, msgs = make(5000)
    r = FrameReassembler(TransferLimits(max_size_bytes=4096))
    assert all(r.accept(m, 0) is None for m in msgs)
    assert r.counters.frames_rejected == 1 and r.counters.frames_ok == 0
    assert r.counters.chunks_ignored == len(msgs) - 2


def test_inconsistent_handshakes_are_rejected():
    d = mc.MavlinkCodec(1, 1)
    mav = d.mav
    dialect = d.dialect
    bad = [
        mav.data_transmission_handshake_encode(dialect.MAVLINK_DATA_STREAM_IMG_JPEG, 1000, 0, 0, 2, 253, 80),
        mav.data_transmission_handshake_encode(dialect.MAVLINK_DATA_STREAM_IMG_JPEG, 1000, 0, 0, 4, 0, 80),
        mav.data_transmission_handshake_encode(dialect.MAVLINK_DATA_STREAM_IMG_JPEG, 0, 0, 0, 0, 253, 80),
        mav.data_transmission_handshake_encode(dialect.MAVLINK_DATA_STREAM_IMG_PNG, 1000, 0, 0, 4, 253, 80),
    ]
    r = FrameReassembler()
    for m in wire(bad):
        r.accept(m, 0)
    assert r.counters.frames_rejected == 4


def test_a_frame_too_large_for_the_sequence_field_is_refused():
    with pytest.raises(ValueError, match="packets"):
        frame_messages(mc.MavlinkCodec(1, 1).mav, bytes(CHUNK_BYTES * 0x10000), 0, 0)


@settings(derandomize=True, max_examples=60, deadline=None)
@given(n=st.integers(1, 4000), seed=st.integers(0, 2**31 - 1))
def test_any_size_in_any_chunk_order_comes_back_whole(n, seed):
    data, msgs = make(n, seed=seed)
    rng = np.random.default_rng(seed)
    chunks = [msgs[2 + i] for i in rng.permutation(len(msgs) - 2)]
    r = FrameReassembler()
    frames = [f for m in msgs[:2] + chunks if (f := r.accept(m, 0)) is not None]
    assert [f.encoded for f in frames] == [data]
