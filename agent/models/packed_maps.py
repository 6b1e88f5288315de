"""Many landmark maps in column form: flat arrays, no Python object per landmark.

The environment database loads its maps this way in one pass, and the identification index is
built from it with array operations only; `LandmarkMap` objects are made one at a time, on
demand.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from agent.errors import MapError
from agent.models.landmark_map import LandmarkMap


@dataclass(frozen=True, eq=False)
class PackedMaps:
    """M landmark maps with N landmarks in all.

    env_ids: (M,) int64 environment ids; names: the M map names.
    starts: (M + 1,) int64, starts[0] = 0; map b owns landmark rows starts[b]:starts[b + 1].
    vocabulary: the V distinct landmark ids; codes: (N,) int64, each row's landmark id as an
    index into vocabulary (unique within a map).
    means_m: (N, 2) positions, m; cov_triples_m2: (N, 3) covariances as (xx, xy, yy), m².
    class_codes: (N,) int64, each row's class as an index into vocabulary; None (the default):
    every landmark's class is its id (codes), as in every map without repeated classes.
    facings: (N, 2) each row's facing_rad and facing_var_rad2 (rad, rad²; NaN, NaN where none is
    known, as in LandmarkMap); None (the default): no landmark's facing is known.
    """

    env_ids: np.ndarray
    names: tuple[str, ...]
    starts: np.ndarray
    vocabulary: tuple[str, ...]
    codes: np.ndarray
    means_m: np.ndarray
    cov_triples_m2: np.ndarray
    class_codes: np.ndarray | None = None
    facings: np.ndarray | None = None

    def __post_init__(self) -> None:
        m, n = len(self.env_ids), len(self.codes)
        shapes = {"env_ids": (self.env_ids.shape, (m,)), "starts": (self.starts.shape, (m + 1,)),
                  "means_m": (self.means_m.shape, (n, 2)), "cov_triples_m2": (self.cov_triples_m2.shape, (n, 3))}
        for name, (shape, expected) in shapes.items():
            if shape != expected:
                raise MapError(f"packed maps: {name} has shape {shape}, expected {expected}")
        if len(self.names) != m or self.starts[0] != 0 or self.starts[-1] != n or np.any(np.diff(self.starts) < 0):
            raise MapError(f"packed maps: names and starts do not describe {m} maps of {n} landmarks")
        if n and (self.codes.min() < 0 or self.codes.max() >= len(self.vocabulary)):
            raise MapError(f"packed maps: a landmark code is outside the vocabulary of {len(self.vocabulary)}")
        classes = self.class_codes
        if classes is not None and (classes.shape != (n,) or (n and (classes.min() < 0
                                                                      or classes.max() >= len(self.vocabulary)))):
            raise MapError(f"packed maps: class_codes must be ({n},) codes inside the vocabulary")
        if self.facings is not None and self.facings.shape != (n, 2):
            raise MapError(f"packed maps: facings has shape {self.facings.shape}, expected {(n, 2)}")

    @property
    def classes(self) -> np.ndarray:
        """(N,) each row's class as a vocabulary index (its id's code where no classes are stored)."""
        return self.codes if self.class_codes is None else self.class_codes

    def __len__(self) -> int:
        return len(self.env_ids)

    @property
    def sizes(self) -> np.ndarray:
        """(M,) landmarks per map."""
        return np.diff(self.starts)

    def extents_m(self) -> np.ndarray:
        """(M, 2) width and height of each map's bounding box, m (0 for a map without landmarks)."""
        out = np.zeros((len(self), 2))
        filled = np.flatnonzero(self.sizes)
        if filled.size:  # consecutive filled maps' starts bound each one's rows (empty maps own none)
            at = self.starts[filled]
            out[filled] = np.maximum.reduceat(self.means_m, at) - np.minimum.reduceat(self.means_m, at)
        return out

    def landmark_map(self, b: int, metadata: Mapping[str, Any] | None = None) -> LandmarkMap:
        """Map b as a LandmarkMap (validated by its constructor)."""
        rows = slice(int(self.starts[b]), int(self.starts[b + 1]))
        xx, xy, yy = self.cov_triples_m2[rows].T
        covs = np.stack([np.stack([xx, xy], -1), np.stack([xy, yy], -1)], -2)
        ids = tuple(self.vocabulary[c] for c in self.codes[rows].tolist())
        classes = () if self.class_codes is None else tuple(self.vocabulary[c] for c in self.class_codes[rows].tolist())
        if self.facings is None:
            return LandmarkMap(ids, self.means_m[rows], covs, self.names[b], metadata or {}, classes)
        facings = self.facings[rows]
        return LandmarkMap(ids, self.means_m[rows], covs, self.names[b], metadata or {}, classes,
                           facings[:, 0], facings[:, 1])

    @classmethod
    def from_maps(cls, entries: Sequence[tuple[int, LandmarkMap]]) -> PackedMaps:
        """Pack (env_id, map) pairs, in their order."""
        maps = [m for _, m in entries]
        vocabulary: dict[str, int] = {}
        codes = [vocabulary.setdefault(lid, len(vocabulary)) for m in maps for lid in m.ids]
        # Classes join the same vocabulary; stored only when some map's classes are not its ids.
        with_classes = any(m.classes != m.ids for m in maps)
        classes = [vocabulary.setdefault(c, len(vocabulary)) for m in maps for c in m.classes] if with_classes else None
        covs = np.concatenate([m.covs_m2 for m in maps] + [np.zeros((0, 2, 2))])
        with_facings = any(m.has_facing.any() for m in maps)
        facings = np.concatenate([np.stack(np.broadcast_arrays(m.facing_rad, m.facing_var_rad2), axis=-1)
                                  for m in maps]) if with_facings else None
        return cls(
            env_ids=np.array([env_id for env_id, _ in entries], dtype=np.int64),
            names=tuple(m.name for m in maps),
            starts=np.concatenate([[0], np.cumsum([len(m) for m in maps], dtype=np.int64)]).astype(np.int64),
            vocabulary=tuple(vocabulary),
            codes=np.array(codes, dtype=np.int64),
            means_m=np.concatenate([m.means_m for m in maps] + [np.zeros((0, 2))]),
            cov_triples_m2=np.stack([covs[:, 0, 0], covs[:, 0, 1], covs[:, 1, 1]], axis=-1),
            class_codes=None if classes is None else np.array(classes, dtype=np.int64),
            facings=facings,
        )
