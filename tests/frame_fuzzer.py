"""A seeded fuzzer of the robot's MAVLink frames, built from the genuine frames it is shown.

`FrameFuzzer.learn(data)` takes the bytes of one genuine frame (as the robot writes them) and
keeps it as the template of its message type. `mutate()` then makes one hostile frame from a
template of a type drawn at random, in one of two ways:

- byte level: bits flipped, bytes overwritten, inserted or deleted, the frame cut short or a
  piece of it repeated. The CRC then almost always fails, and a changed length byte makes the
  receiver's frame search run into the genuine frame that follows.
- field level: the frame is decoded, one to three of its fields are set to nonsense the wire can
  carry (NaN, ±inf, 1e30, negative variances, ids of random bytes, stamps years ahead or behind,
  finished=1, ...) and it is packed again with a VALID CRC, sometimes under a random system or
  component id.

Now and then (`burst`) it sends the image transfer of a whole genuine camera frame with one of
its messages mutated, so that corrupt JPEGs and nonsense frame headers reach reassembly and
detection. Everything draws from one `numpy` generator: a seed fixes every byte.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

import firmware_proto

#: Messages the robot sends the agent (firmware_proto/PROTOCOL.md).
INBOUND_TYPES = ("ODOMETRY", "GIMBAL_DEVICE_ATTITUDE_STATUS", "ENV_LANDMARK_OBSERVATION",
                 "ENV_EXPLORATION_STATUS", "HEARTBEAT", "ENV_FRAME_STAMP", "DATA_TRANSMISSION_HANDSHAKE",
                 "ENCAPSULATED_DATA")
_INT_RANGES = {"uint8_t": (0, 2**8 - 1), "int8_t": (-(2**7), 2**7 - 1), "uint16_t": (0, 2**16 - 1),
               "int16_t": (-(2**15), 2**15 - 1), "uint32_t": (0, 2**32 - 1), "int32_t": (-(2**31), 2**31 - 1),
               "uint64_t": (0, 2**64 - 1), "int64_t": (-(2**63), 2**63 - 1)}
# Floats a float32 field can carry that no sensor sends: non-finite, huge, tiny, negative.
_NONSENSE_FLOATS = (math.nan, math.inf, -math.inf, 1e30, -1e30, 1e24, 1e18, 3.4e38, -3.4e38, 1e-30,
                    -1e-30, -1.0, 0.0, 1e6, -1e6)
_YEAR_US = 365 * 86400 * 10**6


@dataclass
class FuzzCounts:
    """What the fuzzer made: mutated frames by kind and type, and replayed genuine ones (bursts)."""

    byte_level: int = 0
    field_level: int = 0
    foreign_ids: int = 0
    replayed: int = 0
    bursts: int = 0
    by_type: dict[str, int] = field(default_factory=dict)

    @property
    def mutated(self) -> int:
        return self.byte_level + self.field_level


class FrameFuzzer:
    """See the module docstring. `burst_every`: one camera-frame burst per that many mutations."""

    def __init__(self, rng: np.random.Generator, field_share: float = 0.5, foreign_share: float = 0.1,
                 burst_every: int = 2000):
        self.rng = rng
        self.field_share = field_share
        self.foreign_share = foreign_share
        self.burst_every = burst_every
        self.counts = FuzzCounts()
        dialect = firmware_proto.dialect()
        self._reader = dialect.MAVLink(None, 0, 0)
        self._reader.robust_parsing = True
        self._writer = dialect.MAVLink(None, 1, 1)
        self.templates: dict[str, tuple[bytes, Any]] = {}
        self.camera_transfer: list[bytes] = []

    # -- what genuine traffic looks like ----------------------------------------------------------
    def learn(self, frame: bytes) -> None:
        """Keep one genuine frame (its bytes) as the template of its message type."""
        msg = self._reader.decode(bytearray(frame))
        if msg.get_type() in INBOUND_TYPES:
            self.templates[msg.get_type()] = (bytes(frame), msg)

    def learn_camera_transfer(self, frames: list[bytes]) -> None:
        """The frames that carry one genuine camera frame (stamp, handshake, data), for bursts."""
        self.camera_transfer = list(frames)
        for frame in frames[:3]:
            self.learn(frame)

    # -- hostile traffic ------------------------------------------------------------------------------
    def frames(self, n: int) -> list[bytes]:
        """n mutated frames, plus the genuine rest of any camera-frame burst among them."""
        out: list[bytes] = []
        for _ in range(n):
            if self.camera_transfer and self.rng.integers(self.burst_every) == 0:
                out += self._burst()
            else:
                out.append(self.mutate())
        return out

    def mutate(self, kind: str | None = None) -> bytes:
        """One mutated frame of a learned type (`kind`, or drawn at random)."""
        if kind is None:
            kinds = sorted(self.templates)
            kind = kinds[int(self.rng.integers(len(kinds)))]
        raw, msg = self.templates[kind]
        self.counts.by_type[kind] = self.counts.by_type.get(kind, 0) + 1
        if self.rng.random() < self.field_share:
            self.counts.field_level += 1
            return self._field_level(msg)
        self.counts.byte_level += 1
        return self._byte_level(raw)

    def _burst(self) -> list[bytes]:
        """A genuine camera frame's transfer with one message mutated (either way)."""
        self.counts.bursts += 1
        transfer = list(self.camera_transfer)
        if "ODOMETRY" in self.templates:  # stamped now, as a live camera's frame would be
            stamp = self._reader.decode(bytearray(transfer[0]))
            stamp.time_usec = self.templates["ODOMETRY"][1].time_usec
            self._writer.srcSystem, self._writer.srcComponent = 1, 1
            transfer[0] = bytes(stamp.pack(self._writer))
        victim = int(self.rng.integers(len(transfer)))
        out = []
        for i, raw in enumerate(transfer):
            if i == victim:
                msg = self._reader.decode(bytearray(raw))
                self.counts.by_type[msg.get_type()] = self.counts.by_type.get(msg.get_type(), 0) + 1
                if self.rng.random() < self.field_share:
                    self.counts.field_level += 1
                    out.append(self._field_level(msg))
                else:
                    self.counts.byte_level += 1
                    out.append(self._byte_level(raw))
            else:
                self.counts.replayed += 1
                out.append(raw)
        return out

    def _byte_level(self, raw: bytes) -> bytes:
        rng = self.rng
        frame = bytearray(raw)
        for _ in range(int(rng.integers(1, 5))):
            if not frame:
                break
            op = int(rng.integers(6))
            at = int(rng.integers(len(frame)))
            if op == 0:
                frame[at] ^= 1 << int(rng.integers(8))
            elif op == 1:
                frame[at] = int(rng.integers(256))
            elif op == 2:
                frame[at:at] = rng.integers(0, 256, int(rng.integers(1, 8)), dtype=np.uint8).tobytes()
            elif op == 3:
                del frame[at:at + int(rng.integers(1, 8))]
            elif op == 4:
                del frame[at:]
            else:
                frame[at:at] = frame[at:at + int(rng.integers(1, 32))]
        return bytes(frame)

    def _field_level(self, msg: Any) -> bytes:
        rng = self.rng
        names, types = msg.fieldnames, msg.fieldtypes
        wire_lengths = dict(zip(msg.ordered_fieldnames, msg.array_lengths, strict=True))  # wire order
        lengths = [wire_lengths[n] for n in names]
        values = [getattr(msg, f"_{n}_raw") if t == "char" else getattr(msg, n)
                  for n, t in zip(names, types, strict=True)]
        for i in rng.choice(len(names), size=min(len(names), int(rng.integers(1, 4))), replace=False):
            values[i] = self._nonsense(names[i], types[i], lengths[i], values[i])
        writer = self._writer
        writer.srcSystem, writer.srcComponent = 1, 1
        if rng.random() < self.foreign_share:
            self.counts.foreign_ids += 1
            if rng.random() < 0.5:
                writer.srcSystem = int(rng.integers(256))
            else:
                writer.srcComponent = int(rng.integers(256))
        writer.seq = int(rng.integers(256))
        return bytes(type(msg)(*values).pack(writer))

    def _nonsense(self, name: str, wire_type: str, length: int, value: Any) -> Any:
        """A value the field's wire type can carry and a sane robot would not send."""
        rng = self.rng
        if wire_type == "char":
            choice = int(rng.integers(4))
            n = int(rng.integers(0, length + 1))
            if choice == 0:
                return rng.integers(0, 256, n, dtype=np.uint8).tobytes()
            if choice == 1:
                return bytes(rng.integers(32, 127, n, dtype=np.uint8))
            if choice == 2:  # colour letters, as genuine ids are made of, in any number
                return bytes(rng.choice(list(b"RGBYCMWK"), size=max(n, 1)))
            return b""
        if wire_type == "float":
            if length:
                out = list(value)
                for j in rng.choice(length, size=int(rng.integers(1, length + 1)), replace=False):
                    out[j] = self._float()
                return out
            return self._float()
        lo, hi = _INT_RANGES[wire_type]
        if length:  # a byte array (image data): a random stretch of random bytes
            out = list(value)
            start = int(rng.integers(length))
            for j in range(start, min(length, start + int(rng.integers(1, 64)))):
                out[j] = int(rng.integers(lo, hi + 1))
            return out
        if name == "finished":
            return 1
        if name.startswith("time_"):
            unit = 1000 if name.endswith("_ms") else 1
            offset = int(rng.choice([_YEAR_US, -_YEAR_US, 86400 * 10**6, -(86400 * 10**6), 10**8, -(10**8),
                                     int(rng.integers(-(10**7), 10**7))])) // unit
            candidates = [lo, hi, value + offset]
            return int(min(hi, max(lo, candidates[int(rng.integers(3))])))
        return [lo, hi, _uniform_int(rng, lo, hi)][int(rng.integers(3))]

    def _float(self) -> float:
        rng = self.rng
        if rng.random() < 0.7:
            return float(_NONSENSE_FLOATS[int(rng.integers(len(_NONSENSE_FLOATS)))])
        return float(rng.uniform(-20.0, 20.0))  # plausible-looking, but not what the robot measured


def _uniform_int(rng: np.random.Generator, lo: int, hi: int) -> int:
    """A uniform integer in [lo, hi], also for 64-bit ranges numpy cannot draw from directly."""
    return lo + int(rng.integers(0, 2**62)) * (hi - lo) // (2**62 - 1)
