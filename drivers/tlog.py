"""MAVLink telemetry logs (.tlog, the format MAVProxy and ground stations write).

A tlog is a sequence of records: an 8-byte big-endian timestamp (microseconds since the Unix
epoch) followed by one raw MAVLink message. `TlogRecorder` writes one; `TlogTransport` plays
one back as a byte stream, so the link's own codec decodes a replay exactly as it decoded the
live stream.
"""

from __future__ import annotations

import struct
import time
from collections.abc import Iterator
from pathlib import Path

from agent.errors import EnvidError

_STAMP = struct.Struct(">Q")
_V1_MAGIC, _V2_MAGIC = 0xFE, 0xFD
_V2_SIGNED = 0x01


class TlogRecorder:
    """Appends received messages to a tlog file; flushes at most every `flush_every` messages."""

    def __init__(self, path: str | Path, flush_every: int = 64):
        try:
            self.file = Path(path).open("wb")
        except OSError as exc:
            raise EnvidError(f"cannot write the log {path}: {exc.strerror or exc}") from exc
        self.path = str(path)
        self.flush_every = flush_every
        self.records = 0

    def __call__(self, msgbuf: bytes, stamp_us: int | None = None) -> None:
        stamp = int(time.time() * 1e6) if stamp_us is None else stamp_us
        self.file.write(_STAMP.pack(stamp) + bytes(msgbuf))
        self.records += 1
        if self.records % self.flush_every == 0:
            self.file.flush()

    def close(self) -> None:
        self.file.close()


def frame_length(header: bytes) -> int | None:
    """Length of the MAVLink frame whose first 3 bytes are `header` (v1 or v2, signature
    included), or None when it is not the start of a frame."""
    if len(header) < 3:
        return None
    magic, payload = header[0], header[1]
    if magic == _V2_MAGIC:
        return 12 + payload + (13 if header[2] & _V2_SIGNED else 0)
    if magic == _V1_MAGIC:
        return 8 + payload
    return None


def read_tlog(path: str | Path) -> Iterator[tuple[int, bytes]]:
    """(timestamp µs, message bytes) of every whole record, streamed; a truncated tail is dropped."""
    try:
        file = Path(path).open("rb")
    except OSError as exc:
        raise EnvidError(f"cannot read the log {path}: {exc.strerror or exc}") from exc
    with file:
        while True:
            stamp = file.read(_STAMP.size)
            header = file.read(3)
            length = frame_length(header)
            if len(stamp) < _STAMP.size or length is None:
                return
            rest = file.read(length - 3)
            if len(rest) < length - 3:
                return
            yield _STAMP.unpack(stamp)[0], header + rest


class TlogTransport:
    """A read-only Transport that yields a tlog's messages, `chunk` messages per read."""

    def __init__(self, path: str | Path, chunk: int = 32):
        self.description = f"tlog {path}"
        self._records = read_tlog(path)
        self.chunk = chunk
        self.messages = 0
        self.exhausted = False

    def read(self, timeout_s: float) -> bytes:
        out = bytearray()
        for _ in range(self.chunk):
            record = next(self._records, None)
            if record is None:
                self.exhausted = True
                break
            out += record[1]
            self.messages += 1
        return bytes(out)

    def write(self, data: bytes) -> None:
        """A replay answers nobody: what the agent sends is dropped."""

    def close(self) -> None:
        self.exhausted = True
