"""A running agent loop under fuzz: the emulator's genuine stream of a known world and the
fuzzer's hostile frames, interleaved on one real transport, in simulated time.

The emulator (smart-camera observations) writes each message as one frame onto a `loop://`
cable (pyserial's in-process port, as `envid run --link loop://` uses); a tap on its side shows
every genuine frame to the `FrameFuzzer` and, after it, writes `per_genuine` mutated frames on
average into the same port, so hostile bytes sit between genuine frames and a broken length
byte runs into the next genuine one. The agent's real `AgentLink` reads the other end; both
step in lock-step on one simulated clock (the emulator up to t, then one loop tick at t), so a
seed fixes the whole run and a busy machine changes nothing but how long it takes.

Phases: `warmup_s` genuine only, then fuzz until `n_fuzz` mutated frames went out, then
`recovery_s` genuine only. The agent has the robot's palette and detector, as `envid run` has.
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from agent.config_files import CONFIG_DIR
from agent.method.vision import LandmarkDetector
from agent.models.palette import load_palette
from agent.models.robot_profile import load_robot_profile
from agent.models.world import World, load_world
from agent.ports import ConsoleSession
from agent.runtime.console_commands import ConsoleCommands
from agent.runtime.envdb import EnvDatabase
from agent.runtime.loop import AgentLoop
from agent.runtime.settings import load_agent_config
from drivers import mavlink_codec as mc
from drivers.emulator.camera import EmulatedCamera, RenderEffects
from drivers.emulator.clock import SimClock
from drivers.emulator.firmware import open_robot_link
from drivers.emulator.runner import Emulator
from drivers.emulator.scenario import EmulatorConfig
from drivers.image_transfer import frame_messages
from drivers.link import open_link
from drivers.transport import Transport
from tests.frame_fuzzer import FrameFuzzer, FuzzCounts
from tests.link_fakes import LoopCable

WORLD = CONFIG_DIR / "worlds" / "sdr4x_a.yaml"


def rss_bytes() -> int:
    """This process's resident set size now (Linux /proc/self/statm, pages)."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


class TappedTransport:
    """The robot's end of the cable: every frame the robot writes goes out, is shown to the
    fuzzer, and is followed by the mutated frames due (`per_genuine` on average)."""

    def __init__(self, inner: Transport, fuzzer: FrameFuzzer, per_genuine: float):
        self.inner = inner
        self.fuzzer = fuzzer
        self.per_genuine = per_genuine
        self.description = f"tapped {inner.description}"
        self.left = 0  # mutated frames still to send
        self.genuine_frames = 0
        self.fuzz_bytes = 0
        self._due = 0.0

    def read(self, timeout_s: float) -> bytes:
        return self.inner.read(timeout_s)

    def write(self, data: bytes) -> None:
        self.inner.write(data)
        self.genuine_frames += 1
        self.fuzzer.learn(data)
        if self.left <= 0:
            return
        self._due += self.per_genuine
        n = min(self.left, int(self._due))
        self._due -= n
        before = self.fuzzer.counts.mutated
        hostile = b"".join(self.fuzzer.frames(n))
        self.left -= self.fuzzer.counts.mutated - before
        self.fuzz_bytes += len(hostile)
        self.inner.write(hostile)

    def close(self) -> None:
        self.inner.close()


@dataclass
class FuzzedVisit:
    """What one fuzzed visit did and what the agent was left with."""

    world: World
    loop: AgentLoop
    counts: FuzzCounts
    fuzz_bytes: int
    genuine_frames: int
    fuzz_start_s: float
    fuzz_end_s: float
    recovery_s: float | None  # robot time from the fuzz's end to accepting genuine odometry again
    finished_at_s: float | None  # when the emulator's exploration really finished
    learned_at_s: list[float] = field(default_factory=list)
    status_replies: list[str] = field(default_factory=list)
    status_ms: list[float] = field(default_factory=list)
    rss_before: int = 0
    rss_after: int = 0
    wall_s: float = 0.0
    fuzz_wall_s: float = 0.0

    def junk_landmarks(self) -> set[str]:
        return set(self.loop.pipeline.mapper.landmark_ids) - set(self.world.ids())

    def learned_junk(self) -> set[str]:
        genuine = set(self.world.ids())
        return {lid for env_id, _ in self.loop.events.learned for lid in self.loop.db.get(env_id).ids} - genuine

    def report(self) -> dict:
        fuzz_frames = self.counts.mutated
        return {
            "mutated_frames": fuzz_frames, "byte_level": self.counts.byte_level,
            "field_level": self.counts.field_level, "foreign_ids": self.counts.foreign_ids,
            "bursts": self.counts.bursts, "replayed_in_bursts": self.counts.replayed,
            "fuzz_mb": round(self.fuzz_bytes / 1e6, 2), "genuine_frames": self.genuine_frames,
            "robot_s": [round(self.fuzz_start_s, 1), round(self.fuzz_end_s, 1)],
            "fuzz_wall_s": round(self.fuzz_wall_s, 1), "wall_s": round(self.wall_s, 1),
            "frames_per_s": round(fuzz_frames / max(self.fuzz_wall_s, 1e-9)),
            "rss_before_mb": round(self.rss_before / 2**20, 1), "rss_after_mb": round(self.rss_after / 2**20, 1),
            "junk_landmarks": len(self.junk_landmarks()), "landmarks": len(self.loop.pipeline.mapper.landmark_ids),
            "recovery_s": self.recovery_s, "sessions": self.loop.pipeline.session,
            "step_errors": self.loop.events.step_errors,
            "status_ms_max": round(max(self.status_ms, default=0.0), 2),
            "status_ms_median": round(float(np.median(self.status_ms)) if self.status_ms else 0.0, 2),
            "learned": len(self.loop.events.learned), "link": vars(self.loop.link.health()),
            "dropped": self.loop.pipeline.counters.dropped,
        }


def camera_transfer(world: World, seed: int) -> list[bytes]:
    """The frames of one genuine camera frame of `world` (from its start pose), as the robot sends them."""
    profile = load_robot_profile(world.robot)
    camera = EmulatedCamera(world, profile, load_palette(robot=profile.name), RenderEffects(), seed=seed)
    image = camera.render(world.start_pose)
    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 60])
    assert ok
    codec = mc.MavlinkCodec(1, 1)
    height, width = image.shape[:2]
    return [codec.encode(m) for m in frame_messages(codec.mav, buf.tobytes(), 0, 0, width, height, 60)]


def fuzzed_visit(db_path: Path, n_fuzz: int, per_genuine: float, seed: int, *, warmup_s: float = 5.0,
                 recovery_s: float = 5.0, status_every_s: float = 1.0, exploration_s: float = 600.0,
                 measure_rss: bool = False) -> FuzzedVisit:
    """Run one visit of WORLD with `n_fuzz` mutated frames (module docstring); the robot's
    exploration ends after `exploration_s` at the latest (robot time)."""
    started = time.perf_counter()
    world = load_world(WORLD)
    profile = load_robot_profile(world.robot)
    clock = SimClock()
    fuzzer = FrameFuzzer(np.random.default_rng(seed))
    fuzzer.learn_camera_transfer(camera_transfer(world, seed))
    cable = LoopCable()
    tap = TappedTransport(cable.robot_end(), fuzzer, per_genuine)
    config = EmulatorConfig(seed=seed, mode="observations", exploration_timeout_s=exploration_s)
    emulator = Emulator(world, profile, config, open_robot_link(lambda: tap, clock, config), clock)
    link = open_link(cable.agent_end, clock)
    loop = AgentLoop(load_agent_config(), profile, link, clock, EnvDatabase(db_path),
                     detector=LandmarkDetector(profile, load_palette(robot=profile.name)))
    console, session = ConsoleCommands(loop), ConsoleSession()
    period_us = int(1e6 / loop.config.loop.rate_hz)
    visit = FuzzedVisit(world, loop, fuzzer.counts, 0, 0, warmup_s, math.nan, None, None)
    learned = 0
    next_status_us = 0

    def tick(t_us: int) -> None:
        nonlocal learned, next_status_us
        emulator.step(t_us)
        loop.tick()
        if len(loop.events.learned) > learned:
            learned = len(loop.events.learned)
            visit.learned_at_s.append(t_us / 1e6)
        if t_us >= next_status_us:
            next_status_us = t_us + int(status_every_s * 1e6)
            asked = time.perf_counter()
            reply = console.handle("status", session)
            visit.status_ms.append((time.perf_counter() - asked) * 1e3)
            visit.status_replies.append("\n".join(reply))

    t_us = 0
    while t_us < warmup_s * 1e6:
        tick(t_us)
        t_us += period_us
    if measure_rss:
        visit.rss_before = rss_bytes()
    tap.left = n_fuzz
    fuzz_started = time.perf_counter()
    while tap.left > 0:
        tick(t_us)
        t_us += period_us
    visit.fuzz_wall_s = time.perf_counter() - fuzz_started
    visit.fuzz_end_s = (t_us - period_us) / 1e6
    end_us = t_us + int(recovery_s * 1e6)
    while t_us < end_us:
        tick(t_us)
        newest = fuzzer.templates["ODOMETRY"][1].time_usec  # learned from genuine frames only
        last = loop.pipeline.robot_clock.last
        if visit.recovery_s is None and last is not None and last.stamp_us == newest:
            visit.recovery_s = round(t_us / 1e6 - visit.fuzz_end_s, 3)
        t_us += period_us
    if measure_rss:
        visit.rss_after = rss_bytes()
    finished = emulator.stats().finished_at_us
    visit.finished_at_s = None if finished is None else finished / 1e6
    visit.fuzz_bytes, visit.genuine_frames = tap.fuzz_bytes, tap.genuine_frames
    visit.wall_s = time.perf_counter() - started
    return visit


def strict_json(text: str) -> dict:
    """Parse JSON that must not hold NaN or infinity."""
    def refuse(constant: str) -> None:
        raise ValueError(f"{constant} in a reply")

    return json.loads(text, parse_constant=refuse)
