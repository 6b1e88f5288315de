"""Benchmark `ekf_step_ms`: median ms of one predict plus one update of a known landmark.

The sighting errs as its covariance says (seeded Gaussian noise on range and bearing), so the
update does what a robot's does: the iterated filter stops where the step was linear enough, as
it does for a known landmark in the field, and iterates where it was not.

With n landmarks in the state, n in {10, 50, 100, 200, 400}: key "n" is the median wall time,
"cpu_ms" holds the median CPU time (process_time) per n. "dense_cpu_ms" holds, for n in DENSE_SIZES,
the median CPU time of the textbook dense filter's step on the same sightings (agent.bench.dense_ekf:
a same-run yardstick of this machine's speed for small numpy work), the two taking turns every TURN
sightings, and "vs_dense" the project's CPU time over it. BLAS must run on one thread, which can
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
DENSE_SIZES = (10, 50, 100)  # beyond, the dense step's O(N³) makes the yardstick the benchmark's cost
REPEATS = 400
TURN = 20  # sightings per turn of each filter


def run() -> dict[str, object]:
    out = subprocess.run([sys.executable, "-m", "agent.bench.ekf"], env=one_thread_env(), capture_output=True,
                         text=True, check=True)
    return json.loads(out.stdout)


def measure(n: int, repeats: int = REPEATS, dense: bool = False) -> tuple[float, float, float | None]:
    """Median (wall, CPU) time (ms) of predict + update with n landmarks mapped; with `dense`, also the
    median CPU time (ms) of the dense filter's step from the same state, taking turns (else None)."""
    import numpy as np

    from agent.bench.dense_ekf import DenseEkf
    from agent.method.stochastic_map import StochasticMap
    from agent.models.motion_model import increment_variances
    from agent.models.robot_profile import load_robot_profile
    from agent.types import Observation, OdometryDelta

    motion_noise = load_robot_profile("rover").motion_noise
    smap = StochasticMap(motion_noise)
    R = np.diag([0.05**2, math.radians(2.0) ** 2])
    rng = np.random.default_rng(0)
    for i in range(n):
        smap.update([Observation(f"L{i}", float(rng.uniform(1.0, 5.0)), float(rng.uniform(-3.0, 3.0)), R, 0)])
    delta = OdometryDelta(0, 0.01, 0.0, 0.005, 0.02)
    lid = f"L{n // 2}"
    j = 3 + 2 * (n // 2)
    reference = DenseEkf(smap.x, smap.P) if dense else None
    q_diag = increment_variances(delta, motion_noise)
    errors = np.random.default_rng(1).normal(size=(repeats, 2)) * np.sqrt(np.diag(R))
    walls: list[float] = []
    cpus: list[float] = []
    dense_cpus: list[float] = []
    for block in range(0, repeats, TURN):  # in turns of TURN sightings: each filter keeps its caches warm
        sightings = []
        for error_r, error_b in errors[block:block + TURN].tolist():
            x = smap.x
            dx, dy = x[j] - x[0], x[j + 1] - x[1]
            obs = Observation(lid, math.hypot(dx, dy) + error_r, math.atan2(dy, dx) - x[2] + error_b, R, 0)
            wall, cpu = time.perf_counter(), time.process_time()
            smap.predict(delta)
            smap.update([obs])
            walls.append(time.perf_counter() - wall)
            cpus.append(time.process_time() - cpu)
            sightings.append(obs)
        if reference is None:
            continue
        for obs in sightings:  # the same sightings; the dense filter's state stays close to the map's
            cpu = time.process_time()
            reference.predict(delta.dx_m, delta.dy_m, delta.dtheta_rad, q_diag)
            reference.update(j, obs.range_m, obs.bearing_rad, R)
            dense_cpus.append(time.process_time() - cpu)
    assert smap.health().rejected == 0  # every update applied: the timed work is the update's
    dense_ms = float(np.median(dense_cpus) * 1e3) if dense_cpus else None
    return float(np.median(walls) * 1e3), float(np.median(cpus) * 1e3), dense_ms


def report(sizes: tuple[int, ...] = SIZES, repeats: int = REPEATS,
           dense_sizes: tuple[int, ...] = DENSE_SIZES) -> dict[str, object]:
    """{"n": median wall ms, ..., "cpu_ms": {"n": median CPU ms, ...}, "dense_cpu_ms": {"n": the dense
    filter's median CPU ms, ...}, "vs_dense": {"n": CPU ms over the dense filter's, ...}} (the last two
    for the sizes in both `sizes` and `dense_sizes`)."""
    timings = {str(n): measure(n, repeats, dense=n in dense_sizes) for n in sizes}
    dense_ms = {n: t[2] for n, t in timings.items() if t[2] is not None}
    return {**{n: round(t[0], 4) for n, t in timings.items()},
            "cpu_ms": {n: round(t[1], 4) for n, t in timings.items()},
            "dense_cpu_ms": {n: round(ms, 4) for n, ms in dense_ms.items()},
            "vs_dense": {n: round(timings[n][1] / ms, 3) for n, ms in dense_ms.items()}}


if __name__ == "__main__":
    print(json.dumps(report()))
