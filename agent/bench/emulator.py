"""Emulator speed: simulated seconds per wall-clock second, per mode, on an in-memory wire.

The agent's end of the wire is drained (not decoded), so this is the robot's own cost:
kinematics, visibility, rendering and JPEG encoding (frames mode), and MAVLink encoding.
"""

from __future__ import annotations

import time

from agent.config_files import world_file
from agent.models.robot_profile import load_robot_profile
from agent.models.world import load_world
from drivers.emulator.clock import SimClock
from drivers.emulator.runner import Emulator
from drivers.emulator.scenario import EmulatorConfig, Mode

RUNS: tuple[tuple[Mode, str, float], ...] = (
    ("observations", "sdr4x_a", 60.0), ("frames", "aibo_place_a", 20.0), ("frames", "sdr4x_a", 20.0))


def run() -> dict[str, float]:
    out = {}
    for mode, world_name, sim_s in RUNS:
        world = load_world(world_file(world_name))
        emu, agent_end = Emulator.on_wire(world, load_robot_profile(world.robot),
                                          EmulatorConfig(mode=mode), SimClock())
        start = time.perf_counter()
        for k in range(1, int(sim_s) + 1):
            emu.step(k * 1_000_000)
            agent_end.read()
        out[f"{mode}_{world.robot}_sim_s_per_wall_s"] = round(sim_s / (time.perf_counter() - start), 1)
    return out
