"""Agent and emulator over a real pty, in simulated time: the emulator is a separate process
(`envid emulator --link pty`), the agent loop runs in the test on the robot's message time."""

from __future__ import annotations

import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from agent.config_files import CONFIG_DIR
from agent.method.vision import LandmarkDetector
from agent.models.palette import load_palette
from agent.models.robot_profile import load_robot_profile
from agent.models.world import load_world
from agent.runtime.envdb import EnvDatabase
from agent.runtime.loop import AgentLoop
from agent.runtime.settings import load_agent_config
from agent.types import EnvEstimate
from drivers.link import open_link
from drivers.robot_time import RobotTimeLink, StampClock
from tests.conftest import REPO

WORLDS = CONFIG_DIR / "worlds"


@dataclass
class Timeline:
    """Every estimate the loop held, with the robot time and the landmarks mapped."""

    entries: list[tuple[float, int, EnvEstimate]] = field(default_factory=list)

    def first_lasting(self, env_name: str) -> tuple[float, int] | None:
        """(t_s, landmarks) from which the answer is env_name and stays so to the end."""
        found = None
        for t_s, n, e in self.entries:
            ok = e.state == "identified" and e.env_name == env_name
            found = (found or (t_s, n)) if ok else None
        return found


@dataclass
class PairRun:
    loop: AgentLoop
    timeline: Timeline
    emulator_output: str


def world_path(name: str) -> Path:
    return WORLDS / f"{name}.yaml"


def run_pair(world: str, db_path: Path, seed: int, duration_s: float, *, mode: str = "frames",
             robot: str | None = None, learn_name: str | None = None, emulator_args: tuple[str, ...] = (),
             record=None, before_tick=None) -> PairRun:
    """Run one visit of `world`; the database at db_path persists between visits."""
    emulator = subprocess.Popen(
        [sys.executable, "-m", "agent", "emulator", "--world", str(world_path(world)), "--link", "pty",
         "--seed", str(seed), "--mode", mode, "--duration-s", str(duration_s), *emulator_args],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        line = emulator.stdout.readline()
        assert line.startswith("pty: "), line
        stamps = StampClock()
        link = RobotTimeLink(open_link(line[5:].strip(), stamps, recorder=record), stamps, time.monotonic,
                             silence_s=None)
        config = load_agent_config()
        profile = load_robot_profile(robot or load_world(world_path(world)).robot)
        loop = AgentLoop(config, profile, link, link, EnvDatabase(db_path),
                         detector=LandmarkDetector(profile, load_palette(robot=profile.name)))
        loop.pending_name = learn_name
        timeline = Timeline()
        start = link.now_us()
        loop.tick_hooks.append(lambda: timeline.entries.append(
            ((link.now_us() - start) / 1e6, len(loop.pipeline.mapper.landmark_ids), loop.estimate)))
        if before_tick is not None:
            loop.tick_hooks.append(lambda: before_tick(loop, (link.now_us() - start) / 1e6))
        loop.run(until_us=start + int(duration_s * 1e6))
        loop.link.close()
        loop.db.close()
    finally:
        out, _ = emulator.communicate(timeout=60)
    return PairRun(loop, timeline, (line or "") + (out or ""))
