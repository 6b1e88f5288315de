"""Benchmark `envdb_ms`: the environment database with 10,000 and 100,000 stored 10-landmark maps.

store: one store() (a transaction with synchronous=FULL); open: opening the file (includes
the read-only inspection and quick_check); maps_10000: loading every map as LandmarkMaps
(`maps()`, what calibration reads). Each has a `_cpu` twin (CPU ms of this process).
load_100000: what the agent does at start with 100,000 maps, in a fresh interpreter: open,
`packed()` and the identification index; wall_ms, cpu_ms, and the resident memory after it
(rss_mb) and at its peak (peak_rss_mb), the interpreter's own included.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from agent.bench.loop import peak_rss_mb
from agent.bench.timing import median_timing
from agent.method.identify import MapIndex
from agent.models.landmark_map import LandmarkMap
from agent.runtime.envdb import EnvDatabase

N_MAPS = 10_000
N_LOAD = 100_000
IDS = tuple(f"L{i:02d}" for i in range(10))


def bench_maps(n: int, seed: int = 0) -> list[LandmarkMap]:
    """n unnamed 10-landmark maps of random layout (stored, each is named env-<id>)."""
    rng = np.random.default_rng(seed)
    covs = np.broadcast_to(np.eye(2) * 0.05**2, (10, 2, 2))
    return [LandmarkMap(IDS, rng.uniform(-4, 4, (10, 2)), covs) for _ in range(n)]


def run() -> dict[str, float | dict[str, float]]:
    out: dict[str, float | dict[str, float]] = {}
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "bench.db"
        with EnvDatabase(path) as db:
            db.store_many(bench_maps(N_MAPS))
            extra = bench_maps(1, seed=1)[0]
            timings = {"store": median_timing(lambda: db.store(extra), repeats=21),
                       f"maps_{N_MAPS}": median_timing(db.maps, repeats=3, warmup=1)}
        timings["open"] = median_timing(lambda: EnvDatabase(path, create=False).close(), repeats=5, warmup=1)
        for key in ("store", "open", f"maps_{N_MAPS}"):
            out[key], out[f"{key}_cpu"] = round(timings[key].wall_ms, 3), round(timings[key].cpu_ms, 3)
        with EnvDatabase(path) as db:
            db.store_many(bench_maps(N_LOAD - len(db), seed=2))
        child = subprocess.run([sys.executable, "-m", "agent.bench.envdb", str(path)], capture_output=True,
                               text=True, check=True)
        out[f"load_{N_LOAD}"] = json.loads(child.stdout)
    return out


def measure_load(path: str) -> dict[str, float]:
    """Open the database, load it packed and build the index, once: wall and CPU ms, the maps
    indexed, and this process's memory after it."""
    wall, cpu = time.perf_counter(), time.process_time()
    with EnvDatabase(path, create=False, read_only=True) as db:
        index = MapIndex(db.packed())
    wall_ms, cpu_ms = (time.perf_counter() - wall) * 1e3, (time.process_time() - cpu) * 1e3
    return {"wall_ms": round(wall_ms, 1), "cpu_ms": round(cpu_ms, 1), "maps": len(index),
            "rss_mb": rss_mb(), "peak_rss_mb": peak_rss_mb()}


def rss_mb() -> float:
    """Resident memory of this process now (MB; VmRSS), or the peak where Linux does not say."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return round(int(line.split()[1]) / 1024, 1)
    except OSError:
        pass
    return peak_rss_mb()


if __name__ == "__main__":
    print(json.dumps(measure_load(sys.argv[1])))
