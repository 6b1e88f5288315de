"""Benchmark `loop`: the agent's tick times and memory in a 60 s simulated run.

The emulator (a wheeled rover with a 640×480 camera in the SDR-4X-like world a, sending JPEG
frames) runs as its own process on a pty; the agent runs at 30 Hz on the robot's time with the
ten SDR-4X maps stored. Tick times are the agent's work only. The measuring process is a fresh
one, so its peak RSS is the agent's alone (not the other benchmark groups').
"""

from __future__ import annotations

import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

DURATION_S = 60.0


def run() -> dict[str, float]:
    out = subprocess.run([sys.executable, "-m", "agent.bench.loop"], capture_output=True, text=True, timeout=900)
    if out.returncode != 0:
        raise RuntimeError(f"loop benchmark failed: {out.stderr[-500:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def measure() -> dict[str, float]:
    from agent.agent_config import load_agent_config
    from agent.config import CONFIG_DIR
    from agent.envdb import EnvDatabase
    from agent.loop import AgentLoop
    from agent.palette import load_palette
    from agent.robot_profile import load_robot_profile
    from agent.vision import LandmarkDetector
    from agent.world import load_world
    from drivers.link import open_link
    from drivers.robot_time import RobotTimeLink, StampClock

    with tempfile.TemporaryDirectory() as tmp:
        db = EnvDatabase(Path(tmp) / "envs.db")
        db.store_many([load_world(CONFIG_DIR / "worlds" / f"sdr4x_{c}.yaml").as_map(0.05) for c in "abcdefghij"])
        emulator = subprocess.Popen(
            [sys.executable, "-m", "agent", "emulator", "--world", str(CONFIG_DIR / "worlds" / "sdr4x_a.yaml"),
             "--robot", "rover", "--link", "pty", "--seed", "1", "--duration-s", str(DURATION_S)],
            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        try:
            pty = emulator.stdout.readline().removeprefix("pty: ").strip()
            stamps = StampClock()
            link = RobotTimeLink(open_link(pty, stamps), stamps, time.monotonic)
            profile = load_robot_profile("rover")
            loop = AgentLoop(load_agent_config(), profile, link, link, db,
                             detector=LandmarkDetector(profile, load_palette(robot=profile.name)))
            start = link.now_us()
            loop.run(until_us=start + int(DURATION_S * 1e6))
            link.close()
        finally:
            emulator.wait(timeout=120)
        stats = loop.stats.summary()
        counters = loop.pipeline.counters
    return {
        "p50_ms": stats["p50_ms"], "p99_ms": stats["p99_ms"], "max_ms": stats["max_ms"],
        "overruns_pct": stats["overruns_pct"],
        "rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        "ticks": stats["ticks"], "frames_detected": counters.frames_detected,
        "frames_dropped": counters.frames_dropped, "state": loop.estimate.state, "env": loop.estimate.env_name,
    }


if __name__ == "__main__":
    print(json.dumps(measure()))
