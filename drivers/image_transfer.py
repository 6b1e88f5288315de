"""Camera frames over MAVLink image transfer: chunking and reassembly (pure).

A frame is ENV_FRAME_STAMP (capture time), then DATA_TRANSMISSION_HANDSHAKE (declared size,
packet count, payload per packet, image size, JPEG quality), then `packets` ENCAPSULATED_DATA
chunks numbered 0..packets-1 (253 bytes each, the last one zero-padded). A new handshake
abandons an unfinished frame; a frame without chunks for `timeout_us` is abandoned too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import firmware_proto
from agent.types import CameraFrame
from drivers.mavlink_codec import TypedFrame

CHUNK_BYTES = 253  # the data field of ENCAPSULATED_DATA
MAX_PACKETS = 0xFFFF  # seqnr is 16 bits


@dataclass(frozen=True)
class TransferLimits:
    """max_size_bytes caps what a handshake may declare; timeout_us ends a stalled frame."""

    max_size_bytes: int = 1 << 20
    timeout_us: int = 500_000


@dataclass
class TransferCounters:
    frames_ok: int = 0
    frames_incomplete: int = 0
    frames_rejected: int = 0
    chunks_ignored: int = 0


def frame_messages(mav: Any, encoded: bytes, stamp_us: int, frame_index: int,
                   width: int = 0, height: int = 0, jpeg_quality: int = 0) -> list[Any]:
    """The messages that carry one encoded frame, in sending order."""
    d = firmware_proto.dialect()
    packets = max(1, math.ceil(len(encoded) / CHUNK_BYTES))
    if packets > MAX_PACKETS:
        raise ValueError(f"frame of {len(encoded)} bytes needs more than {MAX_PACKETS} packets")
    msgs = [
        mav.env_frame_stamp_encode(stamp_us, frame_index & 0xFFFFFFFF),
        mav.data_transmission_handshake_encode(d.MAVLINK_DATA_STREAM_IMG_JPEG, len(encoded), width, height,
                                               packets, CHUNK_BYTES, jpeg_quality),
    ]
    for seq in range(packets):
        chunk = encoded[seq * CHUNK_BYTES:(seq + 1) * CHUNK_BYTES]
        msgs.append(mav.encapsulated_data_encode(seq, chunk.ljust(CHUNK_BYTES, b"\0")))
    return msgs


class FrameReassembler:
    """Rebuilds frames from image-transfer messages; `accept` one message at a time."""

    def __init__(self, limits: TransferLimits | None = None, source: str = "mavlink"):
        self.limits = limits or TransferLimits()
        self.counters = TransferCounters()
        self.source = source
        self._stamp_us: int | None = None
        self._chunks: dict[int, bytes] | None = None
        self._size = 0
        self._packets = 0
        self._payload = CHUNK_BYTES
        self._frame_stamp_us = 0
        self._last_chunk_us = 0

    def accept(self, msg: Any, now_us: int) -> CameraFrame | None:
        """Take one ENV_FRAME_STAMP, handshake or data message; return a frame once complete."""
        self.expire(now_us)
        kind = msg.get_type()
        if kind == "ENV_FRAME_STAMP":
            self._stamp_us = int(msg.time_usec)
        elif kind == "DATA_TRANSMISSION_HANDSHAKE":
            self._start(msg, now_us)
        elif kind == "ENCAPSULATED_DATA":  # a typed frame holds the chunk (an ImageChunk) as its record
            chunk = msg.record if isinstance(msg, TypedFrame) else msg
            return self._add(int(chunk.seqnr), chunk.data, now_us)
        return None

    def expire(self, now_us: int) -> None:
        """Abandon the frame in progress if no chunk came for `timeout_us`."""
        if self._chunks is not None and now_us - self._last_chunk_us > self.limits.timeout_us:
            self._abandon()

    def _abandon(self) -> None:
        self._chunks = None
        self.counters.frames_incomplete += 1

    def _start(self, msg: Any, now_us: int) -> None:
        if self._chunks is not None:
            self._abandon()
        stamp_us, self._stamp_us = self._stamp_us, None
        d = firmware_proto.dialect()
        size, packets, payload = int(msg.size), int(msg.packets), int(msg.payload)
        consistent = (msg.type == d.MAVLINK_DATA_STREAM_IMG_JPEG and 0 < payload <= CHUNK_BYTES
                      and 0 < size <= self.limits.max_size_bytes and packets == math.ceil(size / payload))
        if not consistent:
            self.counters.frames_rejected += 1
            return
        self._chunks = {}
        self._size, self._packets, self._payload = size, packets, payload
        self._frame_stamp_us = now_us if stamp_us is None else stamp_us
        self._last_chunk_us = now_us

    def _add(self, seq: int, data: bytes | list[int], now_us: int) -> CameraFrame | None:
        if self._chunks is None or seq >= self._packets or seq in self._chunks:
            self.counters.chunks_ignored += 1
            return None
        self._chunks[seq] = bytes(data[:self._payload])
        self._last_chunk_us = now_us
        if len(self._chunks) < self._packets:
            return None
        encoded = b"".join(self._chunks[i] for i in range(self._packets))[:self._size]
        self._chunks = None
        self.counters.frames_ok += 1
        return CameraFrame(stamp_us=self._frame_stamp_us, encoded=encoded, source=self.source)
