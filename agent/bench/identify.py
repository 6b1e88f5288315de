"""Benchmark `identify_ms`: one 10-landmark map against databases of 10, 1000 and 10000 maps.

The stored maps draw 10 of 12 landmark ids each, so nearly every map is a candidate (the
worst case for the id index); the current map is a noisy, moved copy of one of them.
"""

from __future__ import annotations

import functools

import numpy as np

from agent.bench.timing import median_ms
from agent.method.identify import IdentifyParams, MapIndex, identify
from agent.models.landmark_map import LandmarkMap

SIZES = (10, 1000, 10000)
POOL = [f"L{i:02d}" for i in range(12)]


def _database(rng: np.random.Generator, size: int) -> list[tuple[int, LandmarkMap]]:
    maps = []
    for env_id in range(size):
        ids = [POOL[i] for i in rng.choice(len(POOL), 10, replace=False)]
        covs = np.einsum("nij,nkj->nik", a := rng.normal(scale=0.08, size=(10, 2, 2)), a) + 1e-4 * np.eye(2)
        maps.append((env_id, LandmarkMap(tuple(ids), rng.uniform(-4, 4, (10, 2)), covs, f"env-{env_id}")))
    return maps


def run() -> dict[str, float]:
    rng = np.random.default_rng(0)
    params = IdentifyParams()
    out = {}
    for size in SIZES:
        maps = _database(rng, size)
        index = MapIndex.from_maps(maps)
        target = maps[size // 2][1]
        noisy = target.means_m + rng.normal(scale=0.03, size=(10, 2))
        current = LandmarkMap(target.ids, noisy, target.covs_m2)
        out[str(size)] = round(median_ms(functools.partial(identify, current, index, params), repeats=21), 3)
    return out
