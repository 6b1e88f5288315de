"""Benchmark `identify_classes_ms`: identification where landmarks are not unique (classes repeat).

A database of N stored 10-landmark rooms (8 × 8 m, σ 5 cm), each landmark of one of K classes
(K = 1: all alike; K = 2) and named `<class>#<k>`; the current map is all ten landmarks of one
of them, moved (1.5 m, −2 m), rotated (40°), with σ 3 cm noise and named by class only, so that
the pattern index (agent/method/patterns.py) must find correspondence and alignment together.
Keys "K1", "K2": CPU ms per identification at N = 10, 100, 1000 (median of 21 after 2 untimed
calls, the first of which builds the pattern index); "K1_wall", "K2_wall": the wall ms of the
same calls; "K1_new", "K2_new" (and their "_wall"): the same for a room that is not stored, drawn
as the stored ones are (the costlier case: no stored map stands out, so every map a pattern
matches is verified); "index_build_ms": CPU ms to build the index of the 1000-map database of each K.
"""

from __future__ import annotations

import functools
import math
import time

import numpy as np

from agent.bench.timing import median_timing
from agent.method.identify import IdentifyParams, MapIndex, identify
from agent.models.landmark_map import LandmarkMap

SIZES = (10, 100, 1000)
CLASS_COUNTS = (1, 2)
N_LANDMARKS, SIGMA_M, NOISE_M = 10, 0.05, 0.03
MOVE_M, TURN_RAD = np.array([1.5, -2.0]), math.radians(40.0)


def instance_ids(classes: tuple[str, ...]) -> tuple[str, ...]:
    """`<class>#<k>` names, k counting each class's instances in order (the mapper's naming)."""
    seen: dict[str, int] = {}
    names = []
    for c in classes:
        seen[c] = seen.get(c, 0) + 1
        names.append(f"{c}#{seen[c]}")
    return tuple(names)


def alike_room(rng: np.random.Generator, n: int, n_classes: int, name: str, sigma_m: float = SIGMA_M
               ) -> LandmarkMap:
    """n landmarks uniformly in an 8 × 8 m room, each of one of n_classes classes `C0`, `C1`, ..."""
    classes = tuple(f"C{c}" for c in rng.integers(n_classes, size=n))
    return LandmarkMap(instance_ids(classes), rng.uniform(-4, 4, (n, 2)),
                       np.broadcast_to(np.eye(2) * sigma_m**2, (n, 2, 2)), name, classes=classes)


def seen_by_class(rng: np.random.Generator, stored: LandmarkMap, n_seen: int, theta_rad: float,
                  shift_m: np.ndarray, noise_m: float = NOISE_M) -> tuple[LandmarkMap, np.ndarray]:
    """What a robot maps of `stored`: n_seen of its landmarks in random order, named by class only,
    moved by (theta, shift) with noise_m noise; and the stored index of each current landmark."""
    keep = rng.permutation(len(stored))[:n_seen]
    c, s = math.cos(theta_rad), math.sin(theta_rad)
    means = stored.means_m[keep] @ np.array([[c, s], [-s, c]]) + shift_m + rng.normal(scale=noise_m, size=(n_seen, 2))
    classes = tuple(stored.classes[i] for i in keep)
    return LandmarkMap(tuple(f"seen{i}" for i in range(n_seen)), means, stored.covs_m2[keep], "seen",
                       classes=classes), keep


def run() -> dict[str, dict[str, float]]:
    params = IdentifyParams()
    out: dict[str, dict[str, float]] = {"index_build_ms": {}}
    for n_classes in CLASS_COUNTS:
        for key in (f"K{n_classes}", f"K{n_classes}_wall", f"K{n_classes}_new", f"K{n_classes}_new_wall"):
            out[key] = {}
        for size in SIZES:
            rng = np.random.default_rng(size + n_classes)
            maps = [(j, alike_room(rng, N_LANDMARKS, n_classes, f"room-{j}")) for j in range(size)]
            index = MapIndex.from_maps(maps)
            current, _ = seen_by_class(rng, maps[size // 2][1], N_LANDMARKS, TURN_RAD, MOVE_M)
            new_place, _ = seen_by_class(rng, alike_room(rng, N_LANDMARKS, n_classes, "not-stored"), N_LANDMARKS,
                                         TURN_RAD, MOVE_M)
            if size == max(SIZES):
                start = time.process_time()
                index.patterns(True, params.outlier_chi2)
                out["index_build_ms"][f"K{n_classes}"] = round((time.process_time() - start) * 1e3, 3)
            for key, query in ((f"K{n_classes}", current), (f"K{n_classes}_new", new_place)):
                timing = median_timing(functools.partial(identify, query, index, params), repeats=21)
                out[key][str(size)], out[f"{key}_wall"][str(size)] = round(timing.cpu_ms, 3), round(timing.wall_ms, 3)
    return out
