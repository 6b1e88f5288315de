"""The firmware side of the link, as the emulator plays it.

The messages themselves (HEARTBEAT at 1 Hz, ODOMETRY, head state, frames by image transfer,
landmark observations, exploration status; see firmware_proto/PROTOCOL.md) are encoded by
`drivers.link.FirmwareLink`, the same driver real robot-side code uses, so the emulator can
only send what a firmware could. `open_robot_link` opens it for an emulator config: on a
link address (serial, pty, UDP, TCP, pyserial URL) or a function returning a transport (an
in-memory wire), with the config's heartbeat rate, system id and byte faults.
`IdentificationLog.poll(link)` reads what the agent sends back (ENV_IDENTIFICATION and
STATUSTEXT), logs it and keeps the last `keep` of each. Nothing the agent sends changes
what the robot does.
"""

from __future__ import annotations

import logging
from collections import deque

import numpy as np

from agent.ports import Clock
from drivers import mavlink_codec as mc
from drivers.address import open_transport, parse_address
from drivers.emulator.scenario import EmulatorConfig
from drivers.faults import FaultSpec
from drivers.link import FirmwareLink, LinkOptions, Opener, open_firmware_link
from drivers.transport import Transport

log = logging.getLogger("envid.emulator")


def open_robot_link(address: str | Opener, clock: Clock, config: EmulatorConfig,
                    simulated: bool = False) -> FirmwareLink:
    """The robot's end of the link for this config; raises EnvidError on a bad address.

    simulated: the robot runs on simulated time, so a write to an address's transport waits
    for an attached reader as long as it takes (pty, TCP: back-pressure) and a busy agent
    loses nothing: the bytes, and so the run, depend on the seed alone. In real time a write
    waits only briefly (`drivers.transport.WRITE_WAIT_S`): a serial line waits for nobody.
    UDP has no back-pressure and drops in both.
    """
    opener = address
    if isinstance(address, str) and simulated:
        parsed = parse_address(address)

        def opener() -> Transport:
            transport = open_transport(parsed)
            if hasattr(transport, "write_wait_s"):
                transport.write_wait_s = None
            return transport

    faults = None if config.link_faults == FaultSpec() else config.link_faults
    # the byte faults draw from their own stream, so they never shift the robot's randomness
    fault_seed = int(np.random.SeedSequence([config.seed, 0xFA17]).generate_state(1)[0])
    options = LinkOptions(heartbeat_period_s=1.0 / config.heartbeat_hz, system_id=config.system_id)
    return open_firmware_link(opener, clock, options=options, faults=faults, fault_seed=fault_seed)


class IdentificationLog:
    """What the agent told the robot: identification results and status lines."""

    def __init__(self, keep: int = 1000):
        self.identifications: deque[mc.IdentificationReport] = deque(maxlen=keep)
        self.status_texts: deque[mc.StatusReport] = deque(maxlen=keep)

    def poll(self, link: FirmwareLink, quiet: bool = False) -> None:
        """Take in whatever the agent sent; never waits. quiet: send no heartbeat meanwhile."""
        for report in link.receive(0.0, quiet):
            if isinstance(report, mc.IdentificationReport):
                self.identifications.append(report)
                log.info("identification: state=%s env=%s (%s) confidence=%.2f score=%.4g "
                         "matched=%d mapped=%d", report.state, report.env_id, report.env_name,
                         report.confidence, report.score, report.n_matched, report.n_mapped)
            else:
                self.status_texts.append(report)
                log.info("agent says (severity %d): %s", report.severity, report.text)
