"""Benchmark `loop`: the agent's tick times and memory in a 60 s simulated run.

The emulator (a wheeled rover with a 640×480 camera in the SDR-4X-like world a, sending JPEG
frames) first records its run to a tlog, in a process of its own; then a fresh process plays
the log through the agent loop at 30 Hz on the robot's time, with the ten SDR-4X maps stored.
So the emulator's rendering never competes with the agent for the CPU, and the peak RSS is the
agent's alone. The log is read as a serial port hands bytes out, a few records per read
(`PacedLog`), and the loop follows the robot's time as `envid run --robot-time` does, to the
robot's power-off at the end: so a tick decodes about what arrived since the last one, not the
link's whole read budget (1 MiB, seconds of the robot's data) at once. On the robot's time the
link is read and decoded while the loop waits for the next tick (RobotTimeLink.sleep_until_us),
where a live run decodes inside the tick; so the benchmark drives the ticks itself and times
each tick's work as the decoding before it plus the tick: p50_ms, p99_ms, max_ms and
overruns_pct are of that work (wall), cpu_p50_ms, cpu_p99_ms and cpu_max_ms the CPU time of the
loop's thread in it, and decode_p50_ms, decode_p99_ms and decode_s the decoding alone (decode_s
in all). Identification runs beside the ticks on its worker thread, in lockstep as on the
robot's time (agent/runtime/identifier.py): a tick's wall time includes any wait for an answer
due, and identify_cpu_s is the CPU the process spent outside the loop's thread (the worker's)
over the whole run, so that no work goes unreported. The ticks run with the objects alive at
start-up out of the garbage collector's reach, as `AgentLoop.run` runs them (start_up_heap_frozen);
gc_passes and gc_max_ms count the collector's passes on the loop's thread and the longest (CPU).
OpenCV and BLAS run on one thread, as the targets are one thread's CPU: so all of a tick's work is
on the loop thread's clock, and the rest of the process's CPU is the worker's. (With OpenCV's
own pool, its share of each frame's detection ran on threads the loop thread's clock does not see:
1.6-1.9 s of a 60 s run, which identify_cpu_s took for identification's.)
"""

from __future__ import annotations

import gc
import json
import resource
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from agent.bench.timing import one_opencv_thread, one_thread_env

if TYPE_CHECKING:
    from agent.runtime.loop import AgentLoop
    from drivers.robot_time import RobotTimeLink

DURATION_S = 60.0


def run() -> dict[str, float | str | None]:
    with tempfile.TemporaryDirectory() as tmp:
        log = str(Path(tmp) / "run.tlog")
        for step in ("record", "replay"):
            out = subprocess.run([sys.executable, "-m", "agent.bench.loop", step, log], capture_output=True,
                                 text=True, timeout=900, env=one_thread_env())
            if out.returncode != 0:
                raise RuntimeError(f"loop benchmark ({step}) failed: {out.stderr[-500:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def record(log: str) -> None:
    """The emulator's 60 s run, recorded as the agent's link receives it."""
    from agent.config_files import world_file
    from agent.models.robot_profile import load_robot_profile
    from agent.models.world import load_world
    from drivers.emulator.clock import SimClock
    from drivers.emulator.runner import Emulator
    from drivers.emulator.scenario import EmulatorConfig
    from drivers.link import open_link
    from drivers.tlog import TlogRecorder

    clock = SimClock()
    world = load_world(world_file("sdr4x_a"))
    emulator, agent_end = Emulator.on_wire(world, load_robot_profile("rover"), EmulatorConfig(seed=1), clock)
    recorder = TlogRecorder(log)
    link = open_link(lambda: agent_end, clock, recorder=recorder)
    for t_us in range(0, int(DURATION_S * 1e6) + 1, 20_000):
        emulator.step(t_us)
        link.receive(0.0)
    emulator.power_off(linger_s=0.0)  # the end of the robot's stream, as its time says
    link.receive(0.0)
    recorder.close()


class PacedLog:
    """A tlog read as a serial port hands bytes out: every other read brings one chunk of records
    (TlogTransport's), the one after it nothing, so one poll of the link takes one chunk."""

    def __init__(self, path: str):
        from drivers.tlog import TlogTransport

        self.log = TlogTransport(path)
        self.description = self.log.description
        self._gave = False

    def read(self, timeout_s: float) -> bytes:
        self._gave = not self._gave
        return self.log.read(timeout_s) if self._gave else b""

    def write(self, data: bytes) -> None:
        self.log.write(data)

    def close(self) -> None:
        self.log.close()


def measure(log: str) -> dict[str, float | str | None]:
    from agent.config_files import world_file
    from agent.method.vision import LandmarkDetector
    from agent.models.palette import load_palette
    from agent.models.robot_profile import load_robot_profile
    from agent.models.world import load_world
    from agent.runtime.envdb import EnvDatabase
    from agent.runtime.loop import AgentLoop
    from agent.runtime.settings import load_agent_config
    from drivers.link import open_link
    from drivers.robot_time import RobotTimeLink, StampClock

    with tempfile.TemporaryDirectory() as tmp:
        db = EnvDatabase(Path(tmp) / "envs.db")
        db.store_many([load_world(world_file(f"sdr4x_{c}")).as_map(0.05) for c in "abcdefghij"])
        transport = PacedLog(log)
        stamps = StampClock()
        link = RobotTimeLink(open_link(lambda: transport, stamps), stamps, time.monotonic, silence_s=None)
        profile = load_robot_profile("rover")
        loop = AgentLoop(load_agent_config(), profile, link, link, db,
                         detector=LandmarkDetector(profile, load_palette(robot=profile.name)))
        process_s, thread_s = time.process_time(), time.thread_time()
        with CollectorWatch() as collector:
            work = timed_run(loop, link)
        identify_cpu_s = (time.process_time() - process_s) - (time.thread_time() - thread_s)
        counters = loop.pipeline.counters
        loop.close()
    return {
        **tick_summary(work, 1e3 / loop.config.loop.rate_hz),
        "identify_cpu_s": round(identify_cpu_s, 3), "rss_mb": peak_rss_mb(),
        "gc_passes": collector.passes, "gc_max_ms": round(collector.max_ms, 3),
        "ticks": loop.stats.ticks, "frames_detected": counters.frames_detected,
        "frames_dropped": counters.frames_dropped, "state": loop.estimate.state, "env": loop.estimate.env_name,
    }


def timed_run(loop: AgentLoop, link: RobotTimeLink) -> dict[str, np.ndarray]:
    """timed_ticks of the loop on the robot's time until the robot's stream is over, with the heap
    as `AgentLoop.run` has it (start_up_heap_frozen) and OpenCV on one thread (module docstring)."""
    from agent.runtime.loop import start_up_heap_frozen

    with start_up_heap_frozen(), one_opencv_thread():
        return timed_ticks(link.sleep_until_us, loop.tick, link.now_us(), int(1e6 / loop.config.loop.rate_hz),
                           lambda: link.finished)


def timed_ticks(decode_until_us: Callable[[int], None], tick: Callable[[], None], start_us: int,
                period_us: int, stop: Callable[[], bool], wall_s: Callable[[], float] = time.perf_counter,
                cpu_s: Callable[[], float] = time.thread_time) -> dict[str, np.ndarray]:
    """Tick every period_us of robot time from start_us until stop(): before each tick
    decode_until_us(its time) reads and decodes the link up to it. Per tick (ms): work (decode +
    tick, wall), work_cpu (of the calling thread), and decode (wall)."""
    samples: list[tuple[float, float, float]] = []
    deadline = start_us
    while not stop():
        wall, cpu = wall_s(), cpu_s()
        decode_until_us(deadline)
        decoded = wall_s()
        tick()
        samples.append(((wall_s() - wall) * 1e3, (cpu_s() - cpu) * 1e3, (decoded - wall) * 1e3))
        deadline += period_us
    work, work_cpu, decode = np.array(samples).reshape(-1, 3).T
    return {"work": work, "work_cpu": work_cpu, "decode": decode}


def tick_summary(work: dict[str, np.ndarray], period_ms: float) -> dict[str, float]:
    """The loop group's tick keys from timed_ticks' samples."""
    def pct(values: np.ndarray, q: float) -> float:
        return round(float(np.percentile(values, q)), 3) if values.size else 0.0

    return {
        "p50_ms": pct(work["work"], 50), "p99_ms": pct(work["work"], 99),
        "max_ms": round(float(work["work"].max(initial=0.0)), 3),
        "overruns_pct": round(100.0 * float(np.mean(work["work"] > period_ms)) if work["work"].size else 0.0, 3),
        "cpu_p50_ms": pct(work["work_cpu"], 50), "cpu_p99_ms": pct(work["work_cpu"], 99),
        "cpu_max_ms": round(float(work["work_cpu"].max(initial=0.0)), 3),
        "decode_p50_ms": pct(work["decode"], 50), "decode_p99_ms": pct(work["decode"], 99),
        "decode_s": round(float(work["decode"].sum()) / 1e3, 3),
    }


class CollectorWatch:
    """The garbage collector's passes on the thread that opens the block, while it is open: how many
    (`passes`) and the longest (`max_ms`, that thread's CPU). One pass over the whole heap was once
    the loop's worst tick, 17-50 ms."""

    def __init__(self, cpu_s: Callable[[], float] = time.thread_time):
        self.cpu_s = cpu_s
        self.passes = 0
        self.max_ms = 0.0
        self._thread = threading.get_ident()
        self._started_s: float | None = None

    def __enter__(self) -> CollectorWatch:
        gc.callbacks.append(self._on_pass)
        return self

    def __exit__(self, *_: object) -> None:
        gc.callbacks.remove(self._on_pass)

    def _on_pass(self, phase: str, info: dict[str, int]) -> None:
        if threading.get_ident() != self._thread:
            return  # the identifier's worker: its CPU is identify_cpu_s
        if phase == "start":
            self._started_s = self.cpu_s()
        elif self._started_s is not None:
            self.passes += 1
            self.max_ms = max(self.max_ms, (self.cpu_s() - self._started_s) * 1e3)
            self._started_s = None


def peak_rss_mb() -> float:
    """Peak resident memory of this process (MB). VmHWM, where Linux has it: getrusage's maxrss of a
    process started from a big parent can carry the parent's peak over."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return round(int(line.split()[1]) / 1024, 1)
    except OSError:
        pass
    return round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)


if __name__ == "__main__":
    if sys.argv[1] == "record":
        record(sys.argv[2])
    else:
        print(json.dumps(measure(sys.argv[2])))
