"""Benchmark `flood`: the agent under a landmark-id flood, its tick times and memory.

The emulator (SDR-4X-like robot in world a, smart-camera observations) runs on an in-memory
wire in simulated time; on top of its genuine stream the wire carries FLOOD_IDS valid-CRC
ENV_LANDMARK_OBSERVATION messages, each with a new id and plausible fields (so they pass the
intake checks and reach landmark admission), at FLOOD_RATE_HZ. The agent loop ticks at 30 Hz
with the ten SDR-4X maps stored; ids are not restricted to a palette (the worst case). Tick
times are the loop's whole work (decoding included); the peak RSS is the whole process's
(emulator included), in a process of its own.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

FLOOD_IDS = 100_000
FLOOD_RATE_HZ = 1000.0


def run() -> dict[str, float | int | str | None]:
    out = subprocess.run([sys.executable, "-m", "agent.bench.flood"], capture_output=True, text=True, timeout=1800)
    if out.returncode != 0:
        raise RuntimeError(f"flood benchmark failed: {out.stderr[-500:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def measure() -> dict[str, float | int | str | None]:
    import numpy as np

    from agent.bench.loop import peak_rss_mb
    from agent.config_files import world_file
    from agent.models.robot_profile import load_robot_profile
    from agent.models.world import load_world
    from agent.runtime.envdb import EnvDatabase
    from agent.runtime.loop import AgentLoop
    from agent.runtime.settings import load_agent_config
    from agent.types import Observation
    from drivers.emulator.clock import SimClock
    from drivers.emulator.runner import Emulator
    from drivers.emulator.scenario import EmulatorConfig
    from drivers.link import open_link

    rng = np.random.default_rng(100)
    world = load_world(world_file("sdr4x_a"))
    profile = load_robot_profile(world.robot)
    clock = SimClock()
    emulator, agent_end = Emulator.on_wire(world, profile, EmulatorConfig(seed=1, mode="observations"), clock)
    link = open_link(lambda: agent_end, clock)
    with tempfile.TemporaryDirectory() as tmp:
        db = EnvDatabase(Path(tmp) / "envs.db")
        db.store_many([load_world(world_file(f"sdr4x_{c}")).as_map(0.05) for c in "abcdefghij"])
        loop = AgentLoop(load_agent_config(), profile, link, clock, db, stopwatch=time.perf_counter)
        period_us = int(1e6 / loop.config.loop.rate_hz)
        rss_start_mb = peak_rss_mb()
        sent = 0
        t_us = 0
        while sent < FLOOD_IDS or t_us < (FLOOD_IDS / FLOOD_RATE_HZ + 5) * 1e6:
            emulator.step(t_us)
            due = min(FLOOD_IDS, int(t_us * 1e-6 * FLOOD_RATE_HZ))
            cov = np.diag([1e-3, 1e-3])
            for n in range(sent, due):
                emulator.link.send_observation(Observation(f"F{n:06d}", float(rng.uniform(0.3, 4.0)),
                                                           float(rng.uniform(-1.0, 1.0)), cov, t_us))
            sent = due
            loop.tick()
            t_us += period_us
        stats = loop.stats.summary()
        status = loop.status()
        admission = loop.pipeline.admission
        loop.close()
        db.close()
    link.close()
    return {
        "flood_ids": sent, "p50_ms": stats["p50_ms"], "p99_ms": stats["p99_ms"], "max_ms": stats["max_ms"],
        "ticks": stats["ticks"], "rss_start_mb": rss_start_mb, "rss_mb": peak_rss_mb(),
        "landmarks": status["n_mapped"], "tentative": admission.tentative, **vars(admission.counters),
        "state": status["state"], "env": status["env"],
    }


if __name__ == "__main__":
    print(json.dumps(measure()))
