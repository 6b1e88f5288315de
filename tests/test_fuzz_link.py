"""Fuzzing the link's receive path: random bytes, valid-CRC frames with random payloads, bit
flips, and valid frames buried in garbage. 10⁴ cases by default, 10⁶ under `-m slow`.

The agent end is a real `AgentLink` over a transport that replays the fuzz bytes, so the
framing, the typed translation and frame reassembly are all exercised.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from agent.types import CameraFrame, ExplorationStatus, HeadState, Observation, OdometrySample
from drivers import mavlink_codec as mc
from drivers.image_transfer import frame_messages
from drivers.link import SIGNING_EPOCH_S, open_link
from tests.link_fakes import ManualClock, Replay

N_DEFAULT = 10_000
N_SLOW = 1_000_000
KEY = bytes(range(100, 132))
SIZES = [pytest.param(N_DEFAULT, id="1e4"), pytest.param(N_SLOW, id="1e6", marks=pytest.mark.slow)]


def agent(signing_key=None, tmp_path=None):
    replay, clock = Replay(step=1 << 20), ManualClock()
    key_path = None
    if signing_key is not None:
        key_path = tmp_path / "link.key"
        key_path.write_bytes(signing_key)
    return open_link(lambda: replay, clock, signing_key=key_path), replay, clock


def feed(link, replay, data: bytes, rng) -> list:
    """Deliver data in random-size pieces, the way a serial driver hands bytes over."""
    got, i = [], 0
    while i < len(data):
        step = int(rng.integers(1, 512))
        replay.feed(data[i:i + step])
        i += step
        got += link.receive(0.0)
    return got


def sample_messages(mav, rng) -> list:
    """One of every message the robot sends, with random but valid contents."""
    cov = np.array([[0.01, 0.0], [0.0, 0.02]])
    t = int(rng.integers(0, 2**40))
    return [
        mc.encode_odometry(mav, OdometrySample(t, *rng.normal(size=3))),
        mc.encode_head(mav, HeadState(t, *rng.uniform(-1, 1, 2))),
        mc.encode_observation(mav, Observation("RGB", float(rng.uniform(0, 5)), 0.1, cov, t)),
        mc.encode_exploration(mav, ExplorationStatus(t, bool(rng.integers(2)), int(rng.integers(9)))),
        mav.heartbeat_encode(10, 0, 0, 0, 4),
        *frame_messages(mav, rng.integers(0, 256, 300, dtype=np.uint8).tobytes(), t, 1),
    ]


def well_formed(item) -> bool:
    if isinstance(item, OdometrySample):
        return all(math.isfinite(v) for v in (item.x_m, item.y_m, item.theta_rad))
    if isinstance(item, HeadState):
        return math.isfinite(item.pan_rad) and math.isfinite(item.tilt_rad)
    if isinstance(item, Observation):
        return item.range_m >= 0 and bool(np.all(np.linalg.eigvalsh(item.cov_rb) > 0))
    if isinstance(item, CameraFrame):
        return item.encoded is not None and len(item.encoded) <= 1 << 20
    return isinstance(item, ExplorationStatus)


@pytest.mark.parametrize("n", SIZES)
def test_random_bytes_never_raise_and_deliver_nothing_unchecked(n):
    rng = np.random.default_rng(1)
    link, replay, _ = agent()
    data = rng.integers(0, 256, n * 64, dtype=np.uint8)
    data[rng.random(data.size) < 0.02] = mc.MARKER_V2  # many frame starts, to work the framer
    got = feed(link, replay, data.tobytes(), rng)
    assert all(well_formed(item) for item in got)
    # a random candidate passes a 16-bit CRC about once in 65536 tries
    assert len(got) <= 1 + n * 64 * 0.02 / 65536 * 20


@pytest.mark.parametrize("n", SIZES)
def test_valid_crc_random_payloads_are_translated_or_dropped_never_raise(n):
    rng = np.random.default_rng(2)
    tx = mc.MavlinkCodec(1, 1)
    link, replay, _ = agent()
    templates = sample_messages(tx.mav, rng)
    pieces = []
    for i in range(n):
        msg = templates[i % len(templates)]
        # rewrite the payload with random bytes and let pymavlink compute a valid CRC for it
        length = len(msg.pack(tx.mav)) - mc.HEADER_LEN - mc.CRC_LEN
        payload = rng.integers(0, 256, length, dtype=np.uint8).tobytes()
        frame = bytearray(msg.pack(tx.mav))
        frame[mc.HEADER_LEN:mc.HEADER_LEN + length] = payload
        crc = _crc(frame, msg.crc_extra)
        frame[-2:] = crc.to_bytes(2, "little")
        pieces.append(bytes(frame))
    got = feed(link, replay, b"".join(pieces), rng)
    assert all(well_formed(item) for item in got)
    assert link.health().bad_crc == 0
    assert link.health().messages_in == n


def _crc(frame: bytearray, crc_extra: int) -> int:
    from pymavlink.generator.mavcrc import x25crc

    crc = x25crc(frame[1:-2])
    crc.accumulate([crc_extra])
    return crc.crc


@pytest.mark.parametrize("n", SIZES)
def test_bit_flipped_frames_are_rejected(n):
    rng = np.random.default_rng(3)
    tx = mc.MavlinkCodec(1, 1)
    link, replay, _ = agent()
    templates = [bytes(tx.encode(m)) for m in sample_messages(tx.mav, rng)]
    accepted_payload_flips = 0
    accepted_framing_flips = 0
    for i in range(n):
        frame = bytearray(templates[i % len(templates)])
        positions = rng.choice(len(frame) * 8, size=int(rng.integers(1, 3)), replace=False)
        for p in positions:
            frame[p // 8] ^= 1 << (p % 8)
        # a flip in the length, flags or message id makes another candidate (other bytes, other
        # CRC extra), which a 16-bit CRC only catches with probability 1 - 2⁻¹⁶
        framing = any(p // 8 in (1, 2, 7, 8, 9) for p in positions)
        before = link.health().messages_in
        # a trailing marker byte closes the frame, so an unknown-id mutation is decided now
        replay.feed(bytes(frame) + b"\xfd")
        got = link.receive(0.0)
        link.endpoint.codec.decode(b"\x00" * 300)  # flush the marker and any partial candidate
        accepted = link.health().messages_in - before
        assert all(well_formed(item) for item in got)
        if framing:
            accepted_framing_flips += accepted
        else:
            accepted_payload_flips += accepted
    # CRC-16 (x25) detects every 1- and 2-bit error of a frame of fixed length and type
    assert accepted_payload_flips == 0
    assert accepted_framing_flips <= max(1, n // 2000)


@pytest.mark.parametrize("n", SIZES)
def test_valid_frames_between_garbage_are_recovered(n):
    rng = np.random.default_rng(4)
    tx = mc.MavlinkCodec(1, 1)
    link, replay, _ = agent()
    pieces = []
    for i in range(n):
        pieces.append(rng.integers(0, 256, int(rng.integers(0, 64)), dtype=np.uint8).tobytes())
        pieces.append(tx.encode(mc.encode_odometry(tx.mav, OdometrySample(i, 0.0, 0.0, 0.0))))
    got = feed(link, replay, b"".join(pieces) + bytes(300), rng)
    stamps = {m.stamp_us for m in got if isinstance(m, OdometrySample) and m.stamp_us < n}
    assert len(stamps) >= 0.99 * n


@pytest.mark.parametrize("n", SIZES)
def test_with_signing_no_unsigned_or_forged_frame_is_acted_on(n, tmp_path):
    rng = np.random.default_rng(5)
    link, replay, _ = agent(KEY, tmp_path)
    plain = mc.MavlinkCodec(1, 1)
    now = int((time.time() - SIGNING_EPOCH_S) * 1e5)  # a genuine sender's clock: the wall clock
    forger = mc.MavlinkCodec(1, 1, mc.SigningConfig(bytes(32), initial_timestamp=now + 10**12))
    genuine = mc.MavlinkCodec(1, 1, mc.SigningConfig(KEY, initial_timestamp=now))
    # The genuine stream opens now, on time (a new stream's first stamp must be within a minute of
    # the receiver's clock); its later frames need only newer stamps, so they may arrive after a
    # build of the rest that takes minutes on a busy machine.
    opening = genuine.encode(mc.encode_odometry(genuine.mav, OdometrySample(0, 0.0, 0.0, 0.0)))
    got = feed(link, replay, opening, rng)
    pieces, n_genuine = [], 1
    for i in range(n):
        kind = i % 4
        if kind == 3:
            pieces.append(genuine.encode(mc.encode_odometry(genuine.mav, OdometrySample(i, 0.0, 0.0, 0.0))))
            n_genuine += 1
        else:
            sender = plain if kind == 0 else forger
            pieces.append(sender.encode(mc.encode_odometry(sender.mav, OdometrySample(10**9, 9.0, 9.0, 0.0))))
            if kind == 2:
                pieces.append(rng.integers(0, 256, int(rng.integers(1, 40)), dtype=np.uint8).tobytes())
    got += feed(link, replay, b"".join(pieces) + bytes(300), rng)
    assert all(isinstance(m, OdometrySample) and m.x_m == 0.0 for m in got)
    assert len(got) >= 0.99 * n_genuine
    assert link.health().rejected_signature >= (n - n_genuine) * 0.99
