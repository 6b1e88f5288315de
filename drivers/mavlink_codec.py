"""MAVLink 2 codec of the envid dialect: bytes in → messages out, typed records ↔ messages.

Pure: no port, no clock, no file. `MavlinkCodec` finds frames in a byte stream and hands each
candidate to pymavlink's decoder (CRC, signature, unpacking); the typed translators below turn
decoded messages into `agent.types` records (agent side) or `IdentificationReport` /
`StatusReport` (firmware side), and typed records back into messages. Both ends of the link are
built on this one module.

Typed frames: given `records` (message name → `RecordDecoder`), the codec returns frames of those
types as `TypedFrame`s holding the record itself. On an unsigned link it reads such a frame
without pymavlink: the same CRC (with the type's crc_extra), the payload zero-padded or cut to
the type's size as pymavlink does, the dialect's struct and field order, and only the fields
the record needs — building a pymavlink message object costs more than the rest of the receive
path. Signed frames, and every frame on a signed link, take pymavlink's decoder (the signature
check lives there) and are translated from its message, so both ways give the same record.

Why our own frame search: pymavlink's parser consumes a whole declared frame length after a bad
candidate, so a stray 0xFD in line noise swallows the genuine frame that follows. Here a failed
candidate costs one byte and the search resumes right after its start byte.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from pymavlink.generator.mavcrc import x25crc

import firmware_proto
from agent.types import (
    EnvEstimate,
    EnvState,
    ExplorationStatus,
    HeadState,
    LinkCounters,
    Observation,
    OdometrySample,
    is_covariance,
)

MARKER_V2 = 0xFD
HEADER_LEN = 10
CRC_LEN = 2
SIGNATURE_LEN = 13
IFLAG_SIGNED = 0x01
#: Sequence numbers are 8 bits: a frame up to half the space behind a sender's newest is late
#: (reordered or duplicated), one ahead of it is new and what lies between was lost.
SEQ_WINDOW = 128

STATE_TO_WIRE: dict[EnvState, str] = {
    "undefined": "ENV_ID_STATE_UNDEFINED",
    "unknown": "ENV_ID_STATE_UNKNOWN",
    "identified": "ENV_ID_STATE_IDENTIFIED",
}


def _wire_constants() -> tuple[dict[EnvState, int], dict[int, EnvState]]:
    d = firmware_proto.dialect()
    to_wire = {state: getattr(d, name) for state, name in STATE_TO_WIRE.items()}
    return to_wire, {v: k for k, v in to_wire.items()}


@dataclass(frozen=True)
class SigningConfig:
    """MAVLink 2 signing. Timestamps are in 10 µs units since 2015-01-01 (the spec's).

    `clock_stamp` gives the sender's clock in those units (negative before 2015, as on a
    computer without a real-time clock that booted in 1970). Every signed frame carries
    max(previous + 1, clock_stamp(), newest valid timestamp received, 0): strictly increasing,
    never negative, and on time whenever the clock is right.
    """

    key: bytes
    link_id: int = 0
    initial_timestamp: int = 0
    clock_stamp: Callable[[], int] | None = None

    def __post_init__(self) -> None:
        if len(self.key) != 32:
            raise ValueError("a MAVLink 2 signing key is 32 bytes")


@dataclass(frozen=True)
class IdentificationReport:
    """ENV_IDENTIFICATION as the firmware receives it (scores `inf` where there is none).

    changed / n_changed: the identified environment fits its stored map except for n_changed
    landmarks; map_time_us: the robot time (µs) of the map the result answers (the MAVLink 2
    extension fields; False, 0 and 0 from a sender that predates them).
    """

    stamp_us: int
    state: EnvState
    env_id: int | None
    env_name: str
    confidence: float
    score: float
    second_score: float
    n_matched: int
    n_mapped: int
    db_revision: int
    changed: bool = False
    n_changed: int = 0
    map_time_us: int = 0


@dataclass(frozen=True)
class StatusReport:
    """STATUSTEXT: MAVLink severity (0 emergency .. 7 debug) and at most 50 ASCII characters."""

    severity: int
    text: str


@dataclass(frozen=True)
class RecordDecoder:
    """How one message type becomes a typed record: the fields it reads, by name, and the function
    of their values (in that order) that builds the record, or gives None for values that are no
    valid one."""

    fields: tuple[str, ...]
    build: Callable[..., Any]

    def from_message(self, msg: Any) -> Any:
        """The record of a pymavlink message."""
        return self.build(*[getattr(msg, name) for name in self.fields])


class TypedFrame:
    """A received frame of a type the codec was given a `RecordDecoder` for: its record (None when
    the payload holds no valid one), its bytes, and the header facts pymavlink's messages answer
    (get_type, get_srcSystem, get_srcComponent, get_seq, get_msgbuf)."""

    __slots__ = ("_component", "_msgbuf", "_seq", "_system", "_type", "record")

    def __init__(self, msg_type: str, system: int, component: int, seq: int, msgbuf: bytearray, record: Any):
        self._type, self._system, self._component, self._seq = msg_type, system, component, seq
        self._msgbuf, self.record = msgbuf, record

    @classmethod
    def of(cls, msg: Any, record: Any) -> TypedFrame:
        """A pymavlink message's frame with its record."""
        return cls(msg.get_type(), msg.get_srcSystem(), msg.get_srcComponent(), msg.get_seq(), msg.get_msgbuf(),
                   record)

    def get_type(self) -> str:
        return self._type

    def get_srcSystem(self) -> int:
        return self._system

    def get_srcComponent(self) -> int:
        return self._component

    def get_seq(self) -> int:
        return self._seq

    def get_msgbuf(self) -> bytearray:
        return self._msgbuf


class _PayloadReader:
    """Reads a record straight from the payload of one message type, as pymavlink's decoder reads it.

    From the dialect's message class: the fields in wire order (sorted by size), each one's struct
    code and array length, crc_extra, and for each field the record needs its position in the
    unpacked tuple, its length (arrays become lists) and whether it is a char array (a string cut
    at its first NUL, ASCII with replacement, as the generated message classes store it). A
    uint8_t array comes as bytes, which pymavlink gives as a list of ints: one slice instead of
    253 ints per image chunk, and `bytes()` of either is the same.
    """

    def __init__(self, msgtype: Any, decoder: RecordDecoder):
        self.name: str = msgtype.msgname
        self.crc_extra: int = msgtype.crc_extra
        codes = msgtype.native_format.decode("ascii")[1:]  # one struct code per field, wire order
        kinds: list[tuple[str, int]] = []  # (struct code, items in the unpacked tuple) per wire field
        for order, code in enumerate(codes):
            length = msgtype.array_lengths[order]
            if length and code in "cB":  # char and uint8_t arrays: one bytes item
                kinds.append((f"{length}s", 1))
            else:
                kinds.append((f"{length}{code}" if length else code, length or 1))
        self.unpacker = struct.Struct("<" + "".join(code for code, _ in kinds))
        if self.unpacker.size != msgtype.unpacker.size:
            raise ValueError(f"{self.name}: payload layout of {self.unpacker.size} bytes, "
                             f"pymavlink's is {msgtype.unpacker.size}")
        self.decoder = decoder
        self.picks: list[tuple[int, int, bool]] = []
        for name in decoder.fields:
            i = msgtype.fieldnames.index(name)
            order = msgtype.orders[i]
            self.picks.append((sum(items for _, items in kinds[:order]), kinds[order][1],
                               msgtype.fieldtypes[i] == "char"))

    def read(self, payload: bytearray) -> Any:
        """The record of a payload (MAVLink 2 drops trailing zero bytes: they are put back)."""
        missing = self.unpacker.size - len(payload)
        if missing > 0:
            payload.extend(bytes(missing))
        t = self.unpacker.unpack_from(payload)  # reads the type's size: a longer payload is cut
        values: list[Any] = []
        for at, length, text in self.picks:
            if text:
                values.append(t[at].split(b"\x00", 1)[0].decode("ascii", errors="replace"))
            else:
                values.append(t[at] if length == 1 else list(t[at:at + length]))
        return self.decoder.build(*values)


def _guarded_mavlink(dialect: Any) -> type:
    """The dialect's MAVLink class, with a signature check that cannot be poisoned."""

    class GuardedMAVLink(dialect.MAVLink):
        def check_signature(self, msgbuf: bytearray, src_system: int, src_component: int) -> bool:
            # pymavlink records a stream's timestamp before it verifies the signature: a forged
            # frame with a far-future timestamp would lock the genuine stream out. Roll it back.
            stamps = dict(self.signing.stream_timestamps)
            timestamp = self.signing.timestamp
            if super().check_signature(msgbuf, src_system, src_component):
                return True
            self.signing.stream_timestamps = stamps
            self.signing.timestamp = timestamp
            return False

    return GuardedMAVLink


class MavlinkCodec:
    """Frames, checks and counts MAVLink 2 traffic of the envid dialect.

    With `signing` set, outgoing frames are signed and incoming frames must carry a valid
    signature. Frames of ids the dialect does not know are counted and dropped; since their
    checksum cannot be verified, one counts as a frame only when the next frame starts right
    after it (otherwise it is treated as noise and the search continues inside it).
    With `peer_system_id` set (a link to one system), valid frames from any other system id,
    and echoes of our own system and component id, are counted as foreign and dropped;
    without it (a listener) every valid frame is returned. With `records`, frames of those
    message names come as `TypedFrame`s (module docstring); all others as pymavlink messages.
    """

    def __init__(self, system_id: int, component_id: int, signing: SigningConfig | None = None,
                 peer_system_id: int | None = None, records: Mapping[str, RecordDecoder] | None = None):
        self.dialect = firmware_proto.dialect()
        by_name = {msgtype.msgname: msgtype for msgtype in self.dialect.mavlink_map.values()}
        self._records = {by_name[name].id: decoder for name, decoder in (records or {}).items()}
        # Unsigned links read typed frames themselves; on a signed link pymavlink checks every frame.
        self._readers = {} if signing is not None else {
            by_name[name].id: _PayloadReader(by_name[name], decoder) for name, decoder in (records or {}).items()}
        self.mav = _guarded_mavlink(self.dialect)(None, system_id, component_id)
        self.counters = LinkCounters()
        self._buf = bytearray()
        self._streams: dict[tuple[int, int], SequenceTracker] = {}
        self._signature_refused = False
        self._peer_system_id = peer_system_id
        self._signing_clock = None if signing is None else signing.clock_stamp
        if signing is not None:
            self.mav.signing.secret_key = signing.key
            self.mav.signing.link_id = signing.link_id
            self.mav.signing.timestamp = max(0, signing.initial_timestamp)
            self.mav.signing.sign_outgoing = True
            self.mav.signing.allow_unsigned_callback = self._refuse_unsigned

    def _refuse_unsigned(self, _mav: Any, _msg_id: int) -> bool:
        # called by pymavlink for every frame whose signature it did not accept
        self._signature_refused = True
        return False

    def encode(self, msg: Any) -> bytes:
        """Pack one message (signed if signing is on); advances the sequence number."""
        if self._signing_clock is not None:
            # pymavlink signs with signing.timestamp and then adds 1 (see SigningConfig)
            self.mav.signing.timestamp = max(self.mav.signing.timestamp, self._signing_clock())
        buf = bytes(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256
        self.counters.messages_out += 1
        return buf

    def decode(self, data: bytes) -> list[Any]:
        """Feed received bytes; return every complete, valid message (in order).

        Partial frames are kept for the next call; at most one frame (≤ 280 bytes) is buffered
        beyond what a call consumes.
        """
        buf = self._buf
        buf.extend(data)
        out: list[Any] = []
        known = self.dialect.mavlink_map
        i = 0
        n = len(buf)
        while True:
            start = buf.find(MARKER_V2, i)
            if start < 0:
                i = n
                break
            if n - start < HEADER_LEN:
                i = start
                break
            length, incompat = buf[start + 1], buf[start + 2]
            if incompat & ~IFLAG_SIGNED:
                self.counters.bad_crc += 1
                i = start + 1
                continue
            end = start + HEADER_LEN + length + CRC_LEN + (SIGNATURE_LEN if incompat & IFLAG_SIGNED else 0)
            if end > n:
                i = start
                break
            msg_id = buf[start + 7] | (buf[start + 8] << 8) | (buf[start + 9] << 16)
            if msg_id not in known:
                if end == n:
                    i = start  # wait for one more byte to see whether a frame follows
                    break
                if buf[end] == MARKER_V2:
                    self.counters.unknown_ids += 1
                    i = end
                else:
                    i = start + 1
                continue
            reader = self._readers.get(msg_id)
            if reader is not None and not incompat & IFLAG_SIGNED:
                msg = self._read_frame(buf, start, end, reader)
            else:
                msg = self._decode_frame(buf[start:end])
                if msg is not None and msg_id in self._records:
                    msg = TypedFrame.of(msg, self._records[msg_id].from_message(msg))
            if msg is None:
                i = end if self._signature_refused else start + 1
                continue
            i = end
            if self._is_foreign(msg):
                self.counters.foreign_messages += 1
                continue
            self._count_sequence(msg)
            out.append(msg)
        del buf[:i]
        return out

    def _read_frame(self, buf: bytearray, start: int, end: int, reader: _PayloadReader) -> TypedFrame | None:
        """An unsigned frame buf[start:end] of a typed message, read without pymavlink (None: bad CRC)."""
        self._signature_refused = False
        checked = buf[start + 1:end - CRC_LEN]
        checked.append(reader.crc_extra)
        if x25crc(checked).crc != buf[end - 2] | (buf[end - 1] << 8):
            self.counters.bad_crc += 1
            return None
        self.counters.messages_in += 1
        return TypedFrame(reader.name, buf[start + 5], buf[start + 6], buf[start + 4], buf[start:end],
                          reader.read(buf[start + HEADER_LEN:end - CRC_LEN]))

    def _decode_frame(self, frame: bytearray) -> Any | None:
        self._signature_refused = False
        try:
            msg = self.mav.decode(frame)
        except Exception:
            # the generated decoder raises MAVError, struct.error or ValueError on hostile input
            if self._signature_refused:
                self.counters.rejected_signature += 1
            else:
                self.counters.bad_crc += 1
            return None
        self.counters.messages_in += 1
        return msg

    def _is_foreign(self, msg: Any) -> bool:
        if self._peer_system_id is None:
            return False
        source = (msg.get_srcSystem(), msg.get_srcComponent())
        return source[0] != self._peer_system_id or source == (self.mav.srcSystem, self.mav.srcComponent)

    def _count_sequence(self, msg: Any) -> None:
        key = (msg.get_srcSystem(), msg.get_srcComponent())
        stream = self._streams.get(key)
        if stream is None:
            self._streams[key] = SequenceTracker(msg.get_seq())
        else:
            stream.count(msg.get_seq(), self.counters)


class SequenceTracker:
    """One sender's 8-bit sequence numbers: losses, duplicates and reorders (into LinkCounters).

    A frame d ahead of the newest (1 ≤ d < SEQ_WINDOW) is new and the d − 1 numbers skipped are
    missing (seq_gaps); a frame behind it that fills a missing number arrived late (seq_reordered,
    and its gap is taken back); any other frame at or behind the newest is a duplicate. A number
    missing for SEQ_WINDOW frames is lost for good. So for an in-order stream seq_gaps is the
    number of frames dropped, as long as no SEQ_WINDOW or more are dropped in a row (8-bit
    numbers cannot tell such a run from a short one).
    """

    __slots__ = ("missing", "newest")

    def __init__(self, first: int):
        self.newest = first
        self.missing: set[int] = set()

    def count(self, seq: int, counters: LinkCounters) -> None:
        ahead = (seq - self.newest) % 256
        if 0 < ahead < SEQ_WINDOW:
            if ahead > 1:
                counters.seq_gaps += ahead - 1
                self.missing.update((self.newest + k) % 256 for k in range(1, ahead))
            self.newest = seq
            if self.missing:
                self.missing = {s for s in self.missing if (seq - s) % 256 < SEQ_WINDOW}
        elif seq in self.missing:
            self.missing.discard(seq)
            counters.seq_gaps -= 1
            counters.seq_reordered += 1
        else:
            counters.seq_duplicates += 1


# ---------------------------------------------------------------- geometry on the wire

def _quaternion_from_yaw_pitch(yaw_rad: float, pitch_rad: float) -> list[float]:
    """[w, x, y, z] of the Z-Y rotation (roll 0), as MAVLink quaternions are ordered.

    Non-finite angles give a NaN quaternion, MAVLink's "invalid", which receivers drop."""
    if not _finite(yaw_rad, pitch_rad):
        return [math.nan] * 4
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    return [cp * cy, -sp * sy, sp * cy, cp * sy]


def _yaw_pitch_from_quaternion(q: list[float]) -> tuple[float, float]:
    """(yaw, pitch) in rad; NaN for a quaternion that is not finite."""
    if not _finite(*q):
        return math.nan, math.nan
    w, x, y, z = q
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    return yaw, pitch


def _finite(*values: float) -> bool:
    return all(map(math.isfinite, values))


# ---------------------------------------------------------------- firmware → agent

def encode_odometry(mav: Any, sample: OdometrySample) -> Any:
    """ODOMETRY in MAV_FRAME_LOCAL_FLU (x forward, y left, yaw CCW: REP-103 as is); no twist."""
    d = firmware_proto.dialect()
    nan21 = [math.nan] * 21
    return mav.odometry_encode(
        sample.stamp_us, d.MAV_FRAME_LOCAL_FLU, d.MAV_FRAME_BODY_FRD,
        sample.x_m, sample.y_m, 0.0, _quaternion_from_yaw_pitch(sample.theta_rad, 0.0),
        0.0, 0.0, 0.0, 0.0, 0.0, 0.0, nan21, nan21,
    )


def _odometry(time_usec: int, frame_id: int, x: float, y: float, q: list[float]) -> OdometrySample | None:
    """Pose from ODOMETRY; z-down frames (NED, FRD) are mirrored into REP-103."""
    yaw, _ = _yaw_pitch_from_quaternion(q)
    x, y = float(x), float(y)
    if frame_id in _Z_DOWN_FRAMES:
        y, yaw = -y, -yaw
    if not _finite(x, y, yaw):
        return None
    return OdometrySample(stamp_us=int(time_usec), x_m=x, y_m=y, theta_rad=yaw)


_Z_DOWN_FRAMES = frozenset({firmware_proto.dialect().MAV_FRAME_LOCAL_NED, firmware_proto.dialect().MAV_FRAME_LOCAL_FRD})
ODOMETRY = RecordDecoder(("time_usec", "frame_id", "x", "y", "q"), _odometry)


def decode_odometry(msg: Any) -> OdometrySample | None:
    """Pose from ODOMETRY; z-down frames (NED, FRD) are mirrored into REP-103."""
    return ODOMETRY.from_message(msg)


def encode_head(mav: Any, head: HeadState) -> Any:
    """GIMBAL_DEVICE_ATTITUDE_STATUS in the vehicle frame (FRD: yaw right, pitch up positive).

    HeadState pans CCW and tilts positive looking down, so yaw = -pan and pitch = -tilt.
    time_boot_ms carries the stamp in milliseconds.
    """
    d = firmware_proto.dialect()
    q = _quaternion_from_yaw_pitch(-head.pan_rad, -head.tilt_rad)
    return mav.gimbal_device_attitude_status_encode(
        0, 0, (head.stamp_us // 1000) & 0xFFFFFFFF, d.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME, q,
        math.nan, math.nan, math.nan, 0, math.nan, math.nan, 0,
    )


def _head(time_boot_ms: int, q: list[float]) -> HeadState | None:
    yaw, pitch = _yaw_pitch_from_quaternion(q)
    if not _finite(yaw, pitch):
        return None
    return HeadState(stamp_us=int(time_boot_ms) * 1000, pan_rad=-yaw, tilt_rad=-pitch)


HEAD = RecordDecoder(("time_boot_ms", "q"), _head)


def decode_head(msg: Any) -> HeadState | None:
    return HEAD.from_message(msg)


def encode_observation(mav: Any, obs: Observation) -> Any:
    cov = np.asarray(obs.cov_rb, dtype=float)
    return mav.env_landmark_observation_encode(
        obs.stamp_us, obs.range_m, obs.bearing_rad, cov[0, 0], cov[1, 1], cov[0, 1],
        obs.landmark_id.encode("ascii", "replace")[:16],
        obs.class_id.encode("ascii", "replace")[:16], obs.facing_rad, obs.facing_var_rad2,
    )


def _observation(time_usec: int, range_m: float, bearing_rad: float, var_range: float, var_bearing: float,
                 cov_range_bearing: float, id_code: str, class_code: str, facing: float, var_facing: float
                 ) -> Observation | None:
    """None unless range ≥ 0, the covariance is finite and positive definite, and a facing (where
    measured) is finite with a finite positive variance. The extension fields of a sender that
    predates them read as zeros: no class of its own, facing not measured (var_facing 0)."""
    vr, vb, c = float(var_range), float(var_bearing), float(cov_range_bearing)
    r, b = float(range_m), float(bearing_rad)
    cov_rb = np.array([[vr, c], [c, vb]])
    if not (_finite(r, b) and r >= 0 and is_covariance(cov_rb)) or not id_code:
        return None
    facing_rad, facing_var = float(facing), float(var_facing)
    if math.isnan(facing_rad) or math.isnan(facing_var) or facing_var == 0:
        facing_rad = facing_var = math.nan  # not measured
    elif not (_finite(facing_rad, facing_var) and facing_var > 0):
        return None
    return Observation(landmark_id=id_code, range_m=r, bearing_rad=b, cov_rb=cov_rb, stamp_us=int(time_usec),
                       class_id="" if class_code == id_code else class_code, facing_rad=facing_rad,
                       facing_var_rad2=facing_var)


OBSERVATION = RecordDecoder(("time_usec", "range", "bearing", "var_range", "var_bearing", "cov_range_bearing",
                             "id_code", "class_code", "facing", "var_facing"), _observation)


def decode_observation(msg: Any) -> Observation | None:
    """None unless range ≥ 0, the covariance is finite and positive definite, and a measured
    facing is finite with a finite positive variance (`_observation`)."""
    return OBSERVATION.from_message(msg)


def encode_exploration(mav: Any, status: ExplorationStatus) -> Any:
    return mav.env_exploration_status_encode(status.stamp_us, int(status.finished), status.landmarks_seen)


def _exploration(time_usec: int, finished: int, landmarks_seen: int) -> ExplorationStatus:
    return ExplorationStatus(stamp_us=int(time_usec), finished=bool(finished), landmarks_seen=int(landmarks_seen))


EXPLORATION = RecordDecoder(("time_usec", "finished", "landmarks_seen"), _exploration)


def decode_exploration(msg: Any) -> ExplorationStatus:
    return EXPLORATION.from_message(msg)


class ImageChunk(NamedTuple):
    """ENCAPSULATED_DATA: the chunk's number within its frame and its bytes (drivers/image_transfer.py)."""

    seqnr: int
    data: bytes


def _image_chunk(seqnr: int, data: bytes | list[int]) -> ImageChunk:
    return ImageChunk(seqnr, bytes(data))  # pymavlink's message holds a list of ints


#: An image chunk's record: about 35 of them carry each 640×480 JPEG frame.
IMAGE_CHUNK = RecordDecoder(("seqnr", "data"), _image_chunk)

#: The typed records the agent reads from the robot, by message name (`MavlinkCodec(records=...)`).
AGENT_RECORDS: dict[str, RecordDecoder] = {
    "ODOMETRY": ODOMETRY,
    "GIMBAL_DEVICE_ATTITUDE_STATUS": HEAD,
    "ENV_LANDMARK_OBSERVATION": OBSERVATION,
    "ENV_EXPLORATION_STATUS": EXPLORATION,
    "ENCAPSULATED_DATA": IMAGE_CHUNK,
}


# ---------------------------------------------------------------- agent → firmware

def encode_estimate(mav: Any, estimate: EnvEstimate, stamp_us: int, n_mapped: int, db_revision: int) -> Any:
    to_wire, _ = _wire_constants()
    name = (estimate.env_name or "").encode("ascii", "replace")[:32]
    flags = firmware_proto.dialect().ENV_ID_FLAGS_CHANGED if estimate.changed else 0
    return mav.env_identification_encode(
        stamp_us, to_wire[estimate.state], -1 if estimate.env_id is None else estimate.env_id,
        estimate.confidence, estimate.score, estimate.second_score,
        min(estimate.n_matched, 0xFFFF), min(n_mapped, 0xFFFF), db_revision & 0xFFFFFFFF, name,
        flags, min(len(estimate.changed_landmarks), 0xFFFF), max(estimate.map_time_us or 0, 0),
    )


def decode_estimate(msg: Any) -> IdentificationReport | None:
    _, from_wire = _wire_constants()
    state = from_wire.get(msg.state)
    if state is None or not math.isfinite(msg.confidence):
        return None
    return IdentificationReport(
        stamp_us=int(msg.time_usec), state=state, env_id=None if msg.env_index < 0 else int(msg.env_index),
        env_name=msg.env_name, confidence=float(msg.confidence), score=float(msg.best_score),
        second_score=float(msg.second_score), n_matched=int(msg.n_matched), n_mapped=int(msg.n_mapped),
        db_revision=int(msg.db_revision),
        changed=bool(msg.flags & firmware_proto.dialect().ENV_ID_FLAGS_CHANGED), n_changed=int(msg.n_changed),
        map_time_us=int(msg.map_time_usec),
    )


def encode_status(mav: Any, severity: int, text: str) -> Any:
    """STATUSTEXT; text beyond the field's 50 characters is cut."""
    return mav.statustext_encode(max(0, min(7, severity)), text.encode("ascii", "replace")[:50])


def decode_status(msg: Any) -> StatusReport:
    return StatusReport(severity=int(msg.severity), text=msg.text)


def _system_status(system_status: int) -> int:
    return system_status


#: A HEARTBEAT's record: the sender's MAV_STATE (what a link needs of its peer's heartbeats).
HEARTBEAT = RecordDecoder(("system_status",), _system_status)


def encode_heartbeat(mav: Any, mav_type: int, autopilot: int, powering_off: bool = False) -> Any:
    """A HEARTBEAT; powering_off: the sender's last one (MAV_STATE_POWEROFF), nothing follows."""
    d = firmware_proto.dialect()
    return mav.heartbeat_encode(mav_type, autopilot, 0, 0, d.MAV_STATE_POWEROFF if powering_off else d.MAV_STATE_ACTIVE)
