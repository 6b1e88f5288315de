"""Benchmark `identify_ms`: one 10-landmark map against databases of 10 to 100 000 maps.

The current map is a moved (1.5 m, −2 m), rotated (40°) and noisy (σ 3 cm) copy of one stored
map, in two kinds of database:
- random (the keys "10", "100", "1000", "10000", "100000", wall ms; CPU ms under "cpu"): the stored maps draw 10
  of 12 landmark ids each, so nearly every map is a candidate (the worst case for the id index),
  at random positions, so the lower-bound screen prunes nearly all;
- near_duplicate (wall ms; CPU ms under "near_duplicate_cpu"): every other stored map is a copy
  of the target with its landmarks moved by σ 3 cm (as much as the current map's noise), so the
  screen can prune few.
Beside each identification, taking turns with it, the floor it is measured against: the paper's
closed form (eq. 6–7) of the current map against every stored map in one numpy pass, from the
stored positions gathered by the id index to the N alignments and their errors (CPU ms under
"closed_form_cpu" for the random database, "near_duplicate_closed_form_cpu" for the other).
"""

from __future__ import annotations

import functools

import numpy as np

from agent.bench.timing import interleaved_timings
from agent.method.identify import IdentifyParams, MapIndex, identify
from agent.method.matching import weighted_procrustes
from agent.models.landmark_map import LandmarkMap

SIZES = (10, 100, 1000, 10000, 100000)
POOL = [f"L{i:02d}" for i in range(12)]
KINDS = ("random", "near_duplicate")
MOVE_M, TURN_RAD, NOISE_M = np.array([1.5, -2.0]), np.radians(40.0), 0.03
DUPLICATE_SPREAD_M = NOISE_M  # as close to the target as the robot's own second look


def _covs(rng: np.random.Generator) -> np.ndarray:
    a = rng.normal(scale=0.08, size=(10, 2, 2))
    return np.einsum("nij,nkj->nik", a, a) + 1e-4 * np.eye(2)


def database(rng: np.random.Generator, size: int, kind: str) -> list[tuple[int, LandmarkMap]]:
    """`size` stored maps of `kind` (see the module docstring); the target is map size // 2."""
    target = LandmarkMap(tuple(POOL[:10]), rng.uniform(-4, 4, (10, 2)), _covs(rng), "target")
    maps = []
    for env_id in range(size):
        if env_id == size // 2:
            m = target
        elif kind == "near_duplicate":
            m = LandmarkMap(target.ids, target.means_m + rng.normal(scale=DUPLICATE_SPREAD_M, size=(10, 2)),
                            _covs(rng))
        else:
            ids = tuple(POOL[i] for i in rng.choice(len(POOL), 10, replace=False))
            m = LandmarkMap(ids, rng.uniform(-4, 4, (10, 2)), _covs(rng))
        maps.append((env_id, m.with_name(f"env-{env_id}")))
    return maps


def seen_copy(rng: np.random.Generator, stored: LandmarkMap) -> LandmarkMap:
    """`stored` as the robot maps it again: moved, rotated, with noise; covariances rotated too."""
    c, s = np.cos(TURN_RAD), np.sin(TURN_RAD)
    rotation = np.array([[c, -s], [s, c]])
    means = stored.means_m @ rotation.T + MOVE_M + rng.normal(scale=NOISE_M, size=stored.means_m.shape)
    return LandmarkMap(stored.ids, means, rotation @ stored.covs_m2 @ rotation.T, "seen")


def closed_form_pass(current: LandmarkMap, index: MapIndex) -> np.ndarray:
    """The closed form of `current` against every map of `index` (one numpy pass, pairs first):
    each map's least-squares error (m²) over the landmarks it shares with `current`, (N,)."""
    _, slots = index.candidate_slots(current, 0)
    x, y = current.means_m[:, 0, None], current.means_m[:, 1, None]  # (k, 1): shared by every map
    # The index's sentinel row (no partner) is 0, and weighs 0.
    error_m2: np.ndarray = weighted_procrustes((slots >= 0).astype(float), x, y, index.x_m[slots],
                                               index.y_m[slots], axis=0)[2]
    return error_m2


def run() -> dict[str, float | dict[str, float]]:
    params = IdentifyParams()
    out: dict[str, float | dict[str, float]] = {}
    for kind in KINDS:
        wall, cpu, floor_cpu = {}, {}, {}
        for size in SIZES:
            rng = np.random.default_rng(size)
            maps = database(rng, size, kind)
            index = MapIndex.from_maps(maps)
            current = seen_copy(rng, maps[size // 2][1])
            timed = interleaved_timings({"identify": functools.partial(identify, current, index, params),
                                         "closed_form": functools.partial(closed_form_pass, current, index)},
                                        repeats=21)
            timing = timed["identify"]
            wall[str(size)], cpu[str(size)] = round(timing.wall_ms, 3), round(timing.cpu_ms, 3)
            floor_cpu[str(size)] = round(timed["closed_form"].cpu_ms, 3)
        if kind == "random":
            out.update(wall)
            out["cpu"], out["closed_form_cpu"] = cpu, floor_cpu
        else:
            out[kind], out[f"{kind}_cpu"], out[f"{kind}_closed_form_cpu"] = wall, cpu, floor_cpu
    return out
