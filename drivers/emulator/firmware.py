"""The firmware side of the link, as the emulator plays it.

The messages themselves (HEARTBEAT at 1 Hz, ODOMETRY, head state, frames by image transfer,
landmark observations, exploration status; see firmware_proto/PROTOCOL.md) are encoded by
`drivers.link.FirmwareLink`, the same driver real robot-side code uses, so the emulator can
only send what a firmware could. On an address (serial, pty, UDP, TCP,
pyserial URL) the link is `drivers.link.open_firmware_link`; `firmware_link_on` opens it on
any already open `drivers.transport.Transport`, such as an in-memory wire.
`IdentificationLog.poll(link)` reads what the agent sends back (ENV_IDENTIFICATION and
STATUSTEXT), logs it and keeps the last `keep` of each.
Nothing the agent sends changes what the robot does.
"""

from __future__ import annotations

import logging
from collections import deque

from agent.ports import Clock
from drivers import mavlink_codec as mc
from drivers.faults import FaultSpec, FaultyTransport
from drivers.link import (
    FIRMWARE_COMPONENT_ID,
    FirmwareLink,
    LinkOptions,
    MavlinkEndpoint,
)
from drivers.transport import Transport

log = logging.getLogger("envid.emulator")


def firmware_link_on(transport: Transport, clock: Clock, options: LinkOptions,
                     faults: FaultSpec | None = None, fault_seed: int = 0) -> FirmwareLink:
    """A FirmwareLink over an already open transport (byte faults optional)."""
    codec = mc.MavlinkCodec(options.system_id, FIRMWARE_COMPONENT_ID)
    d = codec.dialect
    inner = transport if faults is None else FaultyTransport(transport, faults, clock, fault_seed)
    endpoint = MavlinkEndpoint(
        lambda: inner, codec, clock,
        lambda: mc.encode_heartbeat(codec.mav, d.MAV_TYPE_GROUND_ROVER, d.MAV_AUTOPILOT_GENERIC), options)
    return FirmwareLink(endpoint)


class IdentificationLog:
    """What the agent told the robot: identification results and status lines."""

    def __init__(self, keep: int = 1000):
        self.identifications: deque[mc.IdentificationReport] = deque(maxlen=keep)
        self.status_texts: deque[mc.StatusReport] = deque(maxlen=keep)

    def poll(self, link: FirmwareLink) -> None:
        for report in link.receive(0.0):
            if isinstance(report, mc.IdentificationReport):
                self.identifications.append(report)
                log.info("identification: state=%s env=%s (%s) confidence=%.2f score=%.4g "
                         "matched=%d mapped=%d", report.state, report.env_id, report.env_name,
                         report.confidence, report.score, report.n_matched, report.n_mapped)
            else:
                self.status_texts.append(report)
                log.info("agent says (severity %d): %s", report.severity, report.text)
