"""The MAVLink link: agent side (`AgentLink`, an `agent.ports.RobotLink`) and firmware side
(`FirmwareLink`, what the emulator and tests play the robot with), both on one endpoint.

`MavlinkEndpoint` owns the transport and the codec separately, so a read error or EOF only
costs the transport: it is closed, reported, and reopened with exponential backoff while the
parser state and counters live on. No threads: heartbeats (1 Hz), peer-lost detection and
reconnects happen inside the owner's calls to `receive`/`send_*`, against the injected clock.
The peer is one system and component id (the protocol's for the other end): only its
heartbeats keep it alive, and frames of other systems never get past the codec.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

import firmware_proto
from agent.errors import EnvidError, LinkLost
from agent.ports import Clock, Inbound
from agent.types import (
    CameraFrame,
    EnvEstimate,
    ExplorationStatus,
    HeadState,
    LinkCounters,
    LinkHealth,
    Observation,
    OdometrySample,
)
from drivers import mavlink_codec as mc
from drivers.address import open_transport as open_address_transport
from drivers.address import parse_address
from drivers.clock import MonotonicClock
from drivers.faults import FaultSpec, FaultyTransport
from drivers.image_transfer import FrameReassembler, TransferLimits, frame_messages
from drivers.transport import Transport

log = logging.getLogger("envid.link")

SIGNING_EPOCH_S = 1420070400  # 2015-01-01T00:00:00Z, the MAVLink 2 signing epoch
AGENT_COMPONENT_ID = 191  # MAV_COMP_ID_ONBOARD_COMPUTER
FIRMWARE_COMPONENT_ID = 1  # MAV_COMP_ID_AUTOPILOT1
_POWEROFF = firmware_proto.dialect().MAV_STATE_POWEROFF
MAX_READ_BYTES = 1 << 20  # one poll decodes at most this much, so a flood cannot starve the loop


@dataclass(frozen=True)
class LinkOptions:
    """Timing of a link; times in seconds."""

    peer_timeout_s: float = 3.0
    heartbeat_period_s: float = 1.0
    backoff_min_s: float = 0.25
    backoff_max_s: float = 8.0
    system_id: int = 1
    transfer: TransferLimits = field(default_factory=TransferLimits)


def load_signing_key(path: str | Path) -> bytes:
    """A 32-byte signing key from a file: 32 raw bytes, or 64 hex digits. Raises EnvidError."""
    try:
        raw = Path(path).read_bytes()
    except OSError as exc:
        raise EnvidError(f"cannot read signing key file {path}: {exc.strerror or exc}") from exc
    text = raw.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    if len(raw) == 32:
        return raw
    raise EnvidError(f"signing key file {path}: expected 32 raw bytes or 64 hex digits, got {len(raw)} bytes")


def signing_clock_stamp() -> int:
    """The wall clock in signing units (10 µs since 2015-01-01); negative on a clock before 2015."""
    return int((time.time() - SIGNING_EPOCH_S) * 1e5)


def signing_config(key_path: str | Path | None, link_id: int = 0) -> mc.SigningConfig | None:
    if key_path is None:
        return None
    # the spec keeps the outgoing timestamp on wall-clock time so that a restarted sender
    # is not taken for a replay; the codec keeps it increasing and never negative
    return mc.SigningConfig(load_signing_key(key_path), link_id=link_id,
                            initial_timestamp=signing_clock_stamp(), clock_stamp=signing_clock_stamp)


class MavlinkEndpoint:
    """A transport that comes back after failures, a codec, heartbeats and peer liveness.

    `peer` is the (system id, component id) whose heartbeats keep the peer alive (its last one,
    MAV_STATE_POWEROFF, ends that at once and counts in `peer_power_offs`); the codec gives
    heartbeats as `TypedFrame`s of `mavlink_codec.HEARTBEAT` (their record: the MAV_STATE);
    `heartbeat(powering_off)` encodes ours; `recorder` gets the raw bytes of every message
    received and every message written (a tlog holds both directions, as a ground station's does).
    """

    def __init__(self, opener: Callable[[], Transport], codec: mc.MavlinkCodec, clock: Clock,
                 heartbeat: Callable[..., Any], options: LinkOptions, peer: tuple[int, int],
                 recorder: Callable[[bytes], None] | None = None):
        self.codec = codec
        self.clock = clock
        self.options = options
        self.peer = peer
        self.recorder = recorder
        self._opener = opener
        self._heartbeat = heartbeat
        self.transport: Transport | None = opener()  # a bad address fails here, loudly
        self.description = self.transport.description
        self.reconnects = 0
        self.transport_losses = 0
        self.peer_power_offs = 0
        self._backoff_s = options.backoff_min_s
        self._retry_at_us = 0
        self._next_heartbeat_us = clock.now_us()
        self._peer_heartbeat_us: int | None = None
        self._peer_was_alive = False

    # --------------------------------------------------------------- state

    @property
    def peer_alive(self) -> bool:
        last = self._peer_heartbeat_us
        return last is not None and self.clock.now_us() - last <= self.options.peer_timeout_s * 1e6

    @property
    def state(self) -> str:
        """"reconnecting" (transport down), "alive" (peer heartbeats fresh) or "peer-lost"."""
        if self.transport is None:
            return "reconnecting"
        return "alive" if self.peer_alive else "peer-lost"

    def health(self) -> LinkHealth:
        return LinkHealth(**vars(self.codec.counters), peer_alive=self.peer_alive, reconnects=self.reconnects,
                          transport_losses=self.transport_losses, peer_power_offs=self.peer_power_offs)

    # --------------------------------------------------------------- I/O

    def poll(self, timeout_s: float, quiet: bool = False) -> list[Any]:
        """Decoded messages that arrived; waits at most timeout_s for the first bytes.

        The transport waits in real time; with a simulated clock, pass 0 and advance the clock.
        quiet: send no heartbeat now (to let the peer speak first).
        """
        self._service(quiet)
        if self.transport is None:
            if timeout_s > 0:
                now_us = self.clock.now_us()
                self.clock.sleep_until_us(min(now_us + int(timeout_s * 1e6), max(self._retry_at_us, now_us)))
                self._service(quiet)
            return []
        chunks: list[bytes] = []
        total = 0
        try:
            data = self.transport.read(timeout_s)
            while data:
                chunks.append(data)
                total += len(data)
                if total >= MAX_READ_BYTES:
                    break
                data = self.transport.read(0.0)
        except LinkLost as exc:
            self._lost(exc)
        msgs = self.codec.decode(b"".join(chunks)) if chunks else []
        for msg in msgs:
            if self.recorder is not None:
                self.recorder(msg.get_msgbuf())
            if msg.get_type() != "HEARTBEAT":
                continue
            if (msg.get_srcSystem(), msg.get_srcComponent()) != self.peer:
                self.codec.counters.ignored_heartbeats += 1
            elif msg.record == _POWEROFF:
                self.peer_power_offs += 1
                self._peer_heartbeat_us = None  # gone, not lost: it said so
            else:
                self._peer_heartbeat_us = self.clock.now_us()
        self._report_peer()
        return msgs

    def send(self, msg: Any) -> None:
        """Encode and write one message; dropped (not queued) while the transport is down."""
        self._service()
        self._write(msg)

    def send_power_off(self) -> None:
        """Our last HEARTBEAT (`heartbeat(powering_off=True)`): the peer knows nothing follows."""
        self._write(self._heartbeat(powering_off=True))

    def _write(self, msg: Any) -> None:
        if self.transport is None:
            return
        data = self.codec.encode(msg)
        try:
            self.transport.write(data)
        except LinkLost as exc:
            self._lost(exc)
            return
        if self.recorder is not None:
            self.recorder(data)

    def _service(self, quiet: bool = False) -> None:
        now_us = self.clock.now_us()
        if self.transport is None and now_us >= self._retry_at_us:
            self._reopen(now_us)
        if self.transport is not None and not quiet and now_us >= self._next_heartbeat_us:
            self._next_heartbeat_us = now_us + int(self.options.heartbeat_period_s * 1e6)
            self._write(self._heartbeat())

    def _lost(self, exc: Exception) -> None:
        log.warning("link %s lost (%s); reconnecting", self.description, exc)
        self.transport_losses += 1
        if self.transport is not None:
            self.transport.close()
        self.transport = None
        self._retry_at_us = self.clock.now_us() + int(self._backoff_s * 1e6)

    def _reopen(self, now_us: int) -> None:
        try:
            self.transport = self._opener()
        except EnvidError as exc:
            self._backoff_s = min(self._backoff_s * 2, self.options.backoff_max_s)
            self._retry_at_us = now_us + int(self._backoff_s * 1e6)
            log.info("link %s: reopen failed (%s); next try in %.2f s",
                     self.description, exc, self._backoff_s)
            return
        self.reconnects += 1
        self._backoff_s = self.options.backoff_min_s
        self._next_heartbeat_us = now_us
        log.warning("link %s reopened", self.description)

    def _report_peer(self) -> None:
        alive = self.peer_alive
        if alive != self._peer_was_alive:
            log.log(logging.INFO if alive else logging.WARNING, "link %s: peer %s", self.description,
                    "alive" if alive else "lost")
            self._peer_was_alive = alive

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()
            self.transport = None
        self._retry_at_us = 2**62  # never reopen


class _LinkSide:
    """What both ends share: the endpoint, health, pty path, close."""

    def __init__(self, endpoint: MavlinkEndpoint):
        self.endpoint = endpoint
        self.mav = endpoint.codec.mav

    @property
    def peer_path(self) -> str | None:
        """The slave device of a `pty` link, for the peer to open; else None."""
        return getattr(self.endpoint.transport, "peer_path", None)

    @property
    def peer_attached(self) -> bool | None:
        """Whether a peer holds the other end (a pty's slave open, a TCP client connected); None
        when the transport cannot tell (UDP, serial lines) or is down."""
        return getattr(self.endpoint.transport, "attached", None)

    @property
    def state(self) -> str:
        return self.endpoint.state

    @property
    def counters(self) -> LinkCounters:
        return self.endpoint.codec.counters

    def health(self) -> LinkHealth:
        return self.endpoint.health()

    def send_status(self, severity: int, text: str) -> None:
        self.endpoint.send(mc.encode_status(self.mav, severity, text))

    def close(self) -> None:
        self.endpoint.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


_IMAGE_TRANSFER = frozenset({"ENV_FRAME_STAMP", "DATA_TRANSMISSION_HANDSHAKE", "ENCAPSULATED_DATA"})


class AgentLink(_LinkSide):
    """The agent's end (`agent.ports.RobotLink`): typed robot data in, estimates and status out."""

    def __init__(self, endpoint: MavlinkEndpoint, transfer: TransferLimits):
        super().__init__(endpoint)
        self.frames = FrameReassembler(transfer)

    def receive(self, timeout_s: float = 0.0) -> list[Inbound]:
        out: list[Inbound] = []
        for msg in self.endpoint.poll(timeout_s):
            kind = msg.get_type()
            if kind in _IMAGE_TRANSFER:
                frame = self.frames.accept(msg, self.endpoint.clock.now_us())
                if frame is not None:
                    out.append(frame)
            elif kind in mc.AGENT_RECORDS:  # a TypedFrame: the codec built the record
                typed = msg.record
                if typed is None:
                    self.counters.malformed += 1
                else:
                    out.append(typed)
        self.frames.expire(self.endpoint.clock.now_us())
        return out

    def send_estimate(self, estimate: EnvEstimate, stamp_us: int, n_mapped: int, db_revision: int) -> None:
        self.endpoint.send(mc.encode_estimate(self.mav, estimate, stamp_us, n_mapped, db_revision))


_FIRMWARE_DECODERS: dict[str, Callable[[Any], Any]] = {
    "ENV_IDENTIFICATION": mc.decode_estimate,
    "STATUSTEXT": mc.decode_status,
}


class FirmwareLink(_LinkSide):
    """The robot's end: sends odometry, head state, frames, observations and exploration status;
    receives `IdentificationReport` and `StatusReport`."""

    def receive(self, timeout_s: float = 0.0, quiet: bool = False
                ) -> list[mc.IdentificationReport | mc.StatusReport]:
        """What the agent sent; quiet: send no heartbeat meanwhile (see `MavlinkEndpoint.poll`)."""
        out = []
        for msg in self.endpoint.poll(timeout_s, quiet):
            decoder = _FIRMWARE_DECODERS.get(msg.get_type())
            if decoder is None:
                continue
            typed = decoder(msg)
            if typed is None:
                self.counters.malformed += 1
            else:
                out.append(typed)
        return out

    def send_power_off(self) -> None:
        """The robot's last HEARTBEAT (MAV_STATE_POWEROFF): everything it sent is out, nothing follows."""
        self.endpoint.send_power_off()

    def send_odometry(self, sample: OdometrySample) -> None:
        self.endpoint.send(mc.encode_odometry(self.mav, sample))

    def send_head(self, head: HeadState) -> None:
        self.endpoint.send(mc.encode_head(self.mav, head))

    def send_observation(self, obs: Observation) -> None:
        self.endpoint.send(mc.encode_observation(self.mav, obs))

    def send_exploration(self, status: ExplorationStatus) -> None:
        self.endpoint.send(mc.encode_exploration(self.mav, status))

    def send_frame(self, frame: CameraFrame, frame_index: int, jpeg_quality: int = 80) -> None:
        """Send one frame by image transfer; a raw `image` is JPEG-encoded first."""
        encoded, height, width = frame.encoded, 0, 0
        if frame.image is not None:
            height, width = frame.image.shape[:2]
            if encoded is None:
                ok, buf = cv2.imencode(".jpg", frame.image, [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
                if not ok:
                    raise ValueError("the frame's image cannot be JPEG-encoded")
                encoded = np.asarray(buf).tobytes()
        if encoded is None:
            raise ValueError("a CameraFrame needs an image or encoded bytes")
        msgs = frame_messages(self.mav, encoded, frame.stamp_us, frame_index, width, height, jpeg_quality)
        for msg in msgs:
            self.endpoint.send(msg)


Opener = Callable[[], Transport]


def _open_endpoint(address: str | Opener, clock: Clock | None, signing_key: str | Path | None,
                   options: LinkOptions, ids: tuple[int, int], heartbeat_type: tuple[str, str],
                   faults: FaultSpec | None, fault_seed: int,
                   recorder: Callable[[bytes], None] | None = None,
                   records: Mapping[str, mc.RecordDecoder] | None = None) -> MavlinkEndpoint:
    """`ids`: (our component id, the peer's); both ends are system `options.system_id`;
    `records`: the typed records this side reads (heartbeats' always)."""
    clock = clock or MonotonicClock()
    component_id, peer_component_id = ids
    codec = mc.MavlinkCodec(options.system_id, component_id, signing_config(signing_key),
                            peer_system_id=options.system_id, records={**(records or {}), "HEARTBEAT": mc.HEARTBEAT})
    if isinstance(address, str):
        parsed = parse_address(address)

        def base() -> Transport:
            return open_address_transport(parsed)
    else:
        base = address

    def opener() -> Transport:
        transport = base()
        return transport if faults is None else FaultyTransport(transport, faults, clock, fault_seed)

    d = firmware_proto.dialect()
    mav_type, autopilot = (getattr(d, name) for name in heartbeat_type)

    def heartbeat(powering_off: bool = False) -> Any:
        return mc.encode_heartbeat(codec.mav, mav_type, autopilot, powering_off)

    return MavlinkEndpoint(opener, codec, clock, heartbeat,
                           options, (options.system_id, peer_component_id), recorder)


def open_link(address: str | Opener, clock: Clock | None = None, *, signing_key: str | Path | None = None,
              options: LinkOptions | None = None, faults: FaultSpec | None = None,
              fault_seed: int = 0, recorder: Callable[[bytes], None] | None = None) -> AgentLink:
    """Open the agent's end of the link; raises EnvidError.

    `address` is an address string (see drivers.address) or a function that opens a transport
    (called again on every reconnect). `signing_key` is the path of a key file; `faults`
    wraps the transport in seeded byte-level fault injection; `recorder` gets the raw bytes of
    every message received from the robot and every message sent (a tlog recorder).
    """
    options = options or LinkOptions()
    endpoint = _open_endpoint(address, clock, signing_key, options, (AGENT_COMPONENT_ID, FIRMWARE_COMPONENT_ID),
                              ("MAV_TYPE_ONBOARD_CONTROLLER", "MAV_AUTOPILOT_INVALID"), faults, fault_seed,
                              recorder, mc.AGENT_RECORDS)
    return AgentLink(endpoint, options.transfer)


def open_firmware_link(address: str | Opener, clock: Clock | None = None, *,
                       signing_key: str | Path | None = None, options: LinkOptions | None = None,
                       faults: FaultSpec | None = None, fault_seed: int = 0) -> FirmwareLink:
    """Open the robot's end of the link (arguments as `open_link`); raises EnvidError."""
    endpoint = _open_endpoint(address, clock, signing_key, options or LinkOptions(),
                              (FIRMWARE_COMPONENT_ID, AGENT_COMPONENT_ID),
                              ("MAV_TYPE_GROUND_ROVER", "MAV_AUTOPILOT_GENERIC"), faults, fault_seed)
    return FirmwareLink(endpoint)
