"""The emulator's main loop: one software robot, stepped on a clock, talking on one link.

In process (tests, simulated runs of the agent loop)::

    clock = SimClock()
    emu, agent_end = Emulator.on_wire(world, profile, EmulatorConfig(seed=1, mode="observations"),
                                      clock)
    agent = drivers.link.open_link(lambda: agent_end, clock)   # the agent's AgentLink
    emu.step(2_000_000)          # run the robot to t = 2 s; its bytes wait on the wire
    inbound = agent.receive()    # typed: OdometrySample, HeadState, Observation, ...
    agent.send_estimate(...)     # reaches the robot at its next step (emu.agent_log)

`agent_end` is a plain `drivers.transport.Transport`, so raw bytes can be read from it too.

Over a real link (`envid emulator`): `Emulator(world, profile, config,
firmware.open_robot_link(address, clock, config), clock).run(duration_s)`; with a
`MonotonicClock` the loop paces to the wall clock, with a `SimClock` it runs as fast as the
link takes the bytes.

Every `tick_us` (the odometry period) the robot: takes its exploration command from its
TRUE pose, moves (`robot.RobotBody`, lying as `config.odometry_faults` say), sends ODOMETRY
and (at `head_rate_hz`) the head state, and hands its true pose to `true_pose_sink` if set.
At the camera rate it decides what is visible (`sensors.Visibility`), counts sightings for
exploration, and sends a JPEG frame (rendered by `camera.EmulatedCamera`, then frame faults)
or, in observation mode, the smart camera's observations. The exploration status goes out at
`status_hz` and whenever it changes. HEARTBEAT is the link's (1 Hz). Everything random draws
from streams spawned from `config.seed`, and time is the clock's, so a seed fixes the bytes.

Every message is stamped with the firmware's time since boot. `config.reboot_at_s` plays a
firmware reboot that far into the run: the stamps start again from 0, odometry from the origin
and exploration from scratch, while the body stays where it is.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from agent.models.palette import load_palette
from agent.models.robot_profile import RobotProfile
from agent.models.world import World
from agent.ports import Clock
from agent.types import CameraFrame, ExplorationStatus, HeadState, OdometrySample
from drivers.emulator.camera import EmulatedCamera
from drivers.emulator.exploration import LandmarkExplorer, WaypointExplorer
from drivers.emulator.firmware import IdentificationLog, open_robot_link
from drivers.emulator.frame_faults import FrameFaultInjector
from drivers.emulator.head import HeadScanner, look_tilt_rad
from drivers.emulator.robot import RobotBody
from drivers.emulator.scenario import EmulatorConfig
from drivers.emulator.sensors import SmartCamera, Visibility
from drivers.emulator.wire import WireEnd, wire_pair
from drivers.link import FirmwareLink

log = logging.getLogger("envid.emulator")


@dataclass(frozen=True)
class EmulatorStats:
    """What a run did so far. finished_at_us: when exploration finished (None: not yet)."""

    now_us: int
    ticks: int
    frames_rendered: int
    frames_dropped: int
    frames_corrupted: int
    observations_sent: int
    landmarks_seen: int
    finished_at_us: int | None
    identifications: int


class _Every:
    """A periodic event at rate_hz on the tick grid: `due(t_us)` says whether it fires now.

    When ticks are coarser than the period it fires once per tick instead of in bursts.
    """

    def __init__(self, rate_hz: float, start_us: int):
        self.period_us = 1e6 / rate_hz
        self.next_us = float(start_us)

    def due(self, t_us: int) -> bool:
        if t_us < self.next_us:
            return False
        self.next_us += self.period_us
        if self.next_us <= t_us:
            self.next_us = t_us + self.period_us
        return True


class Emulator:
    """The software robot (see the module docstring). `link` and `clock` are shared with the
    caller; `step(until_us)` and `run(duration_s)` advance it."""

    def __init__(self, world: World, profile: RobotProfile, config: EmulatorConfig,
                 link: FirmwareLink, clock: Clock):
        self.world = world
        self.profile = profile
        self.config = config
        self.link = link
        self.clock = clock
        # A fourth stream for the odometry's lies: the first three (and so a clean run's bytes)
        # do not depend on whether they are on.
        body_ss, sensor_ss, frame_ss, lies_ss = np.random.SeedSequence(config.seed).spawn(4)
        self.body = RobotBody(profile, world, np.random.default_rng(body_ss), config.body_radius_m,
                              config.odometry_faults, np.random.default_rng(lies_ss))
        heights = [lm.height_m for lm in world.landmarks] or [profile.head.neck_height_m]
        self.head = HeadScanner(profile.head, look_tilt_rad(profile.head, float(np.mean(heights)),
                                                            config.view_range_m), config.pan_speed_rad_s)
        palette = load_palette(robot=profile.name)
        self.visibility = Visibility(world, profile, palette.layout, config.sensor)
        self.smart_camera = SmartCamera(self.visibility, np.random.default_rng(sensor_ss))
        self.camera = (EmulatedCamera(world, profile, palette, config.render, seed=config.seed)
                       if config.mode == "frames" else None)
        self.frame_faults = FrameFaultInjector(config.frame_faults, np.random.default_rng(frame_ss))
        loco = profile.locomotion
        self.explorer = self._new_explorer()
        self.agent_log = IdentificationLog()
        self._odometry_hz = config.odometry_rate_hz or loco.odometry_rate_hz
        self.tick_us = round(1e6 / self._odometry_hz)
        self._start_at(clock.now_us())
        self._ticks = self._frames = self._observations = 0
        self._finished_at_us: int | None = None
        self._reported_finished = False
        self._boot_us = 0  # clock time of the (last) boot: stamps are time since then
        self.reboots = 0
        # Called every tick with (stamp_us, the TRUE pose (x_m, y_m, theta_rad) in the world frame),
        # for a record of where the robot really went (`envid emulator --true-path`).
        self.true_pose_sink: Callable[[int, tuple[float, float, float]], None] | None = None

    def _start_at(self, t_us: int) -> None:
        """The run (its first tick and every periodic message) begins at t_us."""
        self._start_us = self._next_tick_us = t_us
        self._head_due = _Every(self.config.head_rate_hz or self._odometry_hz, t_us)
        self._camera_due = _Every(self.profile.camera.rate_hz, t_us)
        self._status_due = _Every(self.config.status_hz, t_us)

    @classmethod
    def on_wire(cls, world: World, profile: RobotProfile, config: EmulatorConfig,
                clock: Clock) -> tuple[Emulator, WireEnd]:
        """An emulator on an in-memory wire (with config.link_faults applied to its outgoing
        and incoming bytes); returns it and the agent's end of the wire."""
        robot_end, agent_end = wire_pair(f"emulator {world.name}")
        link = open_robot_link(lambda: robot_end, clock, config)
        return cls(world, profile, config, link, clock), agent_end

    # ------------------------------------------------------------------ running

    def step(self, until_us: int) -> None:
        """Run every tick due up to until_us (the clock is slept to each), then read the agent."""
        while self._next_tick_us <= until_us:
            self.clock.sleep_until_us(self._next_tick_us)
            self._tick(self._next_tick_us)
            self._next_tick_us += self.tick_us
        self.agent_log.poll(self.link)

    def run(self, duration_s: float | None = None, slice_us: int = 20_000) -> None:
        """Step in slices of slice_us until duration_s of emulator time passed (None: forever)."""
        end_us = math.inf if duration_s is None else self._start_us + duration_s * 1e6
        t = self._next_tick_us
        while t <= end_us:
            self.step(int(min(t, end_us)))
            t += slice_us

    def wait_for_agent(self, limit_s: float, quiet: bool = False) -> bool:
        """Before the run: wait up to limit_s of REAL time for the agent's first heartbeat (the
        robot's own heartbeats keep going out, unless quiet). For simulated runs against an
        agent in another process, which would otherwise miss the start; quiet there, so the
        robot's first byte goes out after the agent has opened (and flushed) its port, and the
        agent receives every byte whenever it came. The run then begins at the clock's present
        (a real clock kept running while waiting). True when the agent is there."""
        end = time.monotonic() + limit_s
        while not self.link.health().peer_alive and time.monotonic() < end:
            self.agent_log.poll(self.link, quiet)
            time.sleep(0.02)
        if self._ticks == 0:
            self._start_at(self.clock.now_us())
        return self.link.health().peer_alive

    def power_off(self, linger_s: float) -> None:
        """End the run: the last HEARTBEAT says the robot powers off, then wait up to linger_s of
        REAL time for the agent to let go of the link (a pty loses what its reader has not
        taken when it closes; an agent on robot time lets go once it has read that heartbeat,
        so it has every byte of the run). The wait cannot change what was sent."""
        self.link.send_power_off()
        end = time.monotonic() + linger_s
        while self.link.peer_attached and time.monotonic() < end:
            self.agent_log.poll(self.link)
            time.sleep(0.02)

    def stats(self) -> EmulatorStats:
        return EmulatorStats(self.clock.now_us(), self._ticks, self._frames, self.frame_faults.dropped,
                             self.frame_faults.corrupted, self._observations,
                             self.explorer.landmarks_seen, self._finished_at_us,
                             len(self.agent_log.identifications))

    # ------------------------------------------------------------------ one tick

    def _tick(self, t_us: int) -> None:
        self._ticks += 1
        reboot_at_s = self.config.reboot_at_s
        if reboot_at_s is not None and not self.reboots and t_us - self._start_us >= reboot_at_s * 1e6:
            self._reboot(t_us)
        stamp = t_us - self._boot_us
        if t_us > self._start_us:
            sample = self.body.step(*self._command(t_us), self.tick_us / 1e6, stamp)
        else:
            sample = OdometrySample(stamp, *self.body.odom_pose)
        self.link.send_odometry(sample)
        if self.true_pose_sink is not None:
            self.true_pose_sink(stamp, self.body.true_pose)
        head = self.head.state(stamp)
        if self._head_due.due(t_us):
            self.link.send_head(head)
        if self._camera_due.due(t_us):
            self._capture(head, stamp)
        finished = self._finished_at_us is not None
        if self._status_due.due(t_us) or finished != self._reported_finished:
            self._reported_finished = finished
            self.link.send_exploration(ExplorationStatus(stamp, finished, self.explorer.landmarks_seen))

    def _new_explorer(self) -> LandmarkExplorer | WaypointExplorer:
        loco = self.profile.locomotion
        if self.config.exploration == "landmarks":
            return LandmarkExplorer(self.world, loco, self.config.min_sightings)
        return WaypointExplorer(self.world, loco)

    def _reboot(self, t_us: int) -> None:
        """The firmware restarts: its clock, odometry and exploration begin again; the body stays."""
        log.info("firmware reboot at %.2f s", (t_us - self._start_us) / 1e6)
        self.reboots += 1
        self._boot_us = t_us
        self.body.odom_pose = (0.0, 0.0, 0.0)
        self.explorer = self._new_explorer()
        self._finished_at_us = None
        self._reported_finished = False

    def _command(self, t_us: int) -> tuple[float, float]:
        if self._finished_at_us is None:
            timed_out = t_us - max(self._start_us, self._boot_us) >= self.config.exploration_timeout_s * 1e6
            if self.explorer.finished or timed_out:
                self._finished_at_us = t_us
                log.info("exploration finished at %.2f s: %d of %d landmarks seen%s",
                         (t_us - self._start_us) / 1e6, self.explorer.landmarks_seen,
                         len(self.world.landmarks), " (timed out)" if timed_out else "")
                return 0.0, 0.0
            return self.explorer.command(self.body.true_pose)
        return 0.0, 0.0

    def _capture(self, head: HeadState, t_us: int) -> None:
        pose = self.body.true_pose
        visible = self.visibility.visible(pose, head.pan_rad, head.tilt_rad)
        self.explorer.record(visible, pose)
        if self.camera is None:
            if self.frame_faults.drop():
                return
            observations = self.smart_camera.observe(pose, head.pan_rad, head.tilt_rad, t_us, visible)
            for obs in observations:
                self.link.send_observation(obs)
            self._observations += len(observations)
            return
        index = self._frames
        self._frames += 1
        image = self.camera.render(pose, head.pan_rad, head.tilt_rad, frame_index=index)
        ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, self.config.jpeg_quality])
        encoded = self.frame_faults.apply(buf.tobytes()) if ok else None
        if encoded is not None:
            # the image rides along only for its size in the handshake; `encoded` is what is sent
            self.link.send_frame(CameraFrame(t_us, image=image, encoded=encoded, source="emulator"),
                                 index, self.config.jpeg_quality)

