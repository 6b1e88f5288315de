"""Benchmark `envdb_ms`: the environment database with 10,000 stored 10-landmark maps.

store: one store() (a transaction with synchronous=FULL); open: opening the file (includes
the read-only inspection and quick_check); maps_10000: loading every map in one query.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from agent.bench.timing import median_ms
from agent.models.landmark_map import LandmarkMap
from agent.runtime.envdb import EnvDatabase

N_MAPS = 10_000


def run() -> dict[str, float]:
    rng = np.random.default_rng(0)
    ids = tuple(f"L{i:02d}" for i in range(10))
    covs = np.broadcast_to(np.eye(2) * 0.05**2, (10, 2, 2))
    maps = (LandmarkMap(ids, rng.uniform(-4, 4, (10, 2)), covs, f"m{i}") for i in range(N_MAPS))
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "bench.db"
        with EnvDatabase(path) as db:
            db.store_many(maps)
            extra = LandmarkMap(ids, rng.uniform(-4, 4, (10, 2)), covs)
            store = median_ms(lambda: db.store(extra), repeats=21)
            load = median_ms(db.maps, repeats=3, warmup=1)
        opened = median_ms(lambda: EnvDatabase(path, create=False).close(), repeats=5, warmup=1)
    return {"store": round(store, 3), "open": round(opened, 3), f"maps_{N_MAPS}": round(load, 1)}
