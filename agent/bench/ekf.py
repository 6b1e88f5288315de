"""Benchmark `ekf_step_ms`: median ms of one predict plus one update of a known landmark.

The sighting errs as its covariance says (seeded Gaussian noise on range and bearing), so the
update does what a robot's does: the iterated filter stops where the step was linear enough, as
it does for a known landmark in the field, and iterates where it was not.

With n landmarks in the state, n in {10, 50, 100, 200, 400}: key "n" is the median wall time,
"cpu_ms" holds the median CPU time (process_time) per n. BLAS must run on one thread, which can
only be chosen before numpy loads, so `run` measures in a child interpreter with
OPENBLAS_NUM_THREADS=1 (and its siblings) set.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time

from agent.bench.timing import one_thread_env

SIZES = (10, 50, 100, 200, 400)
REPEATS = 400


def run() -> dict[str, object]:
    out = subprocess.run([sys.executable, "-m", "agent.bench.ekf"], env=one_thread_env(), capture_output=True,
                         text=True, check=True)
    return json.loads(out.stdout)


def measure(n: int, repeats: int = REPEATS) -> tuple[float, float]:
    """Median (wall, CPU) time (ms) of predict + update with n landmarks mapped."""
    import numpy as np

    from agent.method.stochastic_map import StochasticMap
    from agent.models.robot_profile import load_robot_profile
    from agent.types import Observation, OdometryDelta

    smap = StochasticMap(load_robot_profile("rover").motion_noise)
    R = np.diag([0.05**2, math.radians(2.0) ** 2])
    rng = np.random.default_rng(0)
    for i in range(n):
        smap.update([Observation(f"L{i}", float(rng.uniform(1.0, 5.0)), float(rng.uniform(-3.0, 3.0)), R, 0)])
    delta = OdometryDelta(0, 0.01, 0.0, 0.005, 0.02)
    lid = f"L{n // 2}"
    errors = np.random.default_rng(1).normal(size=(repeats, 2)) * np.sqrt(np.diag(R))
    walls, cpus = [], []
    for error_r, error_b in errors.tolist():
        j = 3 + 2 * (n // 2)
        x = smap.x
        dx, dy = x[j] - x[0], x[j + 1] - x[1]
        obs = Observation(lid, math.hypot(dx, dy) + error_r, math.atan2(dy, dx) - x[2] + error_b, R, 0)
        wall, cpu = time.perf_counter(), time.process_time()
        smap.predict(delta)
        smap.update([obs])
        walls.append(time.perf_counter() - wall)
        cpus.append(time.process_time() - cpu)
    assert smap.health().rejected == 0  # every update applied: the timed work is the update's
    return float(np.median(walls) * 1e3), float(np.median(cpus) * 1e3)


def report(sizes: tuple[int, ...] = SIZES, repeats: int = REPEATS) -> dict[str, object]:
    """{"n": median wall ms, ..., "cpu_ms": {"n": median CPU ms, ...}}."""
    timings = {str(n): measure(n, repeats) for n in sizes}
    cpu_ms = {n: round(t[1], 4) for n, t in timings.items()}
    return {**{n: round(t[0], 4) for n, t in timings.items()}, "cpu_ms": cpu_ms}


if __name__ == "__main__":
    print(json.dumps(report()))
