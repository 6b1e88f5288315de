"""Frame-level faults of the emulated camera: frames lost before sending, or sent corrupt.

In observation mode a dropped capture loses all the smart camera's observations of it.

Byte-level faults of the link itself (byte loss, corruption, latency, outages) live in
`drivers.faults`; these act on whole encoded frames, the way a camera or its DMA fails.
A corrupt frame keeps its JPEG header but a random span of its entropy-coded data is
overwritten, so it arrives intact on the link and fails (or decodes to garbage) in vision.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_HEADER_BYTES = 64  # never touch the SOI marker and the first segment headers


@dataclass(frozen=True)
class FrameFaults:
    """drop_pct / corrupt_pct: percent of frames dropped / corrupted (each in [0, 100]);
    corrupt_span: fraction of the frame's bytes overwritten in a corrupt frame."""

    drop_pct: float = 0.0
    corrupt_pct: float = 0.0
    corrupt_span: float = 0.2

    def __post_init__(self) -> None:
        for name in ("drop_pct", "corrupt_pct"):
            value = getattr(self, name)
            if not 0.0 <= value <= 100.0:
                raise ValueError(f"{name} must be in [0, 100], got {value}")
        if not 0.0 < self.corrupt_span <= 1.0:
            raise ValueError(f"corrupt_span must be in (0, 1], got {self.corrupt_span}")


class FrameFaultInjector:
    """Applies FrameFaults to each encoded frame with its own seeded random stream.

    Counters `dropped` and `corrupted` say what was done.
    """

    def __init__(self, faults: FrameFaults, rng: np.random.Generator):
        self.faults = faults
        self.rng = rng
        self.dropped = 0
        self.corrupted = 0

    def drop(self) -> bool:
        """Whether this capture is lost (counted); also used for smart-camera observation batches."""
        if self.faults.drop_pct <= 0.0 or self.rng.random() * 100.0 >= self.faults.drop_pct:
            return False
        self.dropped += 1
        return True

    def apply(self, encoded: bytes) -> bytes | None:
        """The frame to send, possibly corrupted, or None when it is dropped."""
        if self.drop():
            return None
        if self.faults.corrupt_pct <= 0.0 or len(encoded) <= _HEADER_BYTES + 1:
            return encoded
        if self.rng.random() * 100.0 >= self.faults.corrupt_pct:
            return encoded
        self.corrupted += 1
        body = len(encoded) - _HEADER_BYTES
        span = max(1, int(body * self.faults.corrupt_span))
        start = _HEADER_BYTES + int(self.rng.integers(0, body - span + 1))
        data = bytearray(encoded)
        data[start:start + span] = self.rng.integers(0, 256, span, dtype=np.uint8).tobytes()
        return bytes(data)
