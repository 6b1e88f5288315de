"""The landmark map as immutable, validated data."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np

from agent.errors import MapError
from agent.types import COVARIANCE_FLAWS, covariance_flaws


def _frozen(array: np.ndarray) -> np.ndarray:
    out = np.array(array, dtype=np.float64, copy=True)
    out.flags.writeable = False
    return out


@dataclass(frozen=True, eq=False)
class LandmarkMap:
    """A 2-D map of uniquely identified landmarks.

    ids: n landmark ids (a colour code such as "RGB", or any non-empty string), unique.
    means_m: (n, 2) landmark positions in the map frame, metres.
    covs_m2: (n, 2, 2) symmetric positive-definite position covariances, m².
    name: the map's name; metadata: free-form facts (source, robot, created, ...).
    """

    ids: tuple[str, ...]
    means_m: np.ndarray
    covs_m2: np.ndarray
    name: str = ""
    metadata: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        ids = tuple(self.ids)
        means = _frozen(self.means_m).reshape(-1, 2) if len(ids) == 0 else _frozen(self.means_m)
        covs = _frozen(self.covs_m2).reshape(-1, 2, 2) if len(ids) == 0 else _frozen(self.covs_m2)
        n = len(ids)
        if means.shape != (n, 2):
            raise MapError(f"map {self.name!r}: means_m has shape {means.shape}, expected ({n}, 2)")
        if covs.shape != (n, 2, 2):
            raise MapError(
                f"map {self.name!r}: covs_m2 has shape {covs.shape}, expected ({n}, 2, 2)"
            )
        if not all(isinstance(lid, str) and lid for lid in ids):
            i = next(i for i, lid in enumerate(ids) if not (isinstance(lid, str) and lid))
            raise MapError(f"map {self.name!r}: landmark {i} has id {ids[i]!r}, expected text")
        if len(set(ids)) != n:
            seen: set[str] = set()
            for lid in ids:
                if lid in seen:
                    raise MapError(f"map {self.name!r}: landmark id {lid!r} appears twice")
                seen.add(lid)
        # Checked for all landmarks at once; the first offender is named (maps come by the 10,000).
        bad = _invalid_rows(means, covs)
        if bad.size:
            _check_landmark(self.name, ids[bad[0]], means[bad[0]], covs[bad[0]])
        object.__setattr__(self, "ids", ids)
        object.__setattr__(self, "means_m", means)
        object.__setattr__(self, "covs_m2", covs)
        object.__setattr__(self, "metadata", MappingProxyType(dict(self.metadata)))

    def __len__(self) -> int:
        return len(self.ids)

    def __reduce__(self) -> tuple[type[LandmarkMap], tuple[Any, ...]]:
        # Pickled through the constructor (read-only metadata views cannot be pickled themselves).
        return (LandmarkMap, (self.ids, self.means_m, self.covs_m2, self.name, dict(self.metadata)))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, LandmarkMap):
            return NotImplemented
        return (
            self.ids == other.ids
            and self.name == other.name
            and dict(self.metadata) == dict(other.metadata)
            and np.array_equal(self.means_m, other.means_m)
            and np.array_equal(self.covs_m2, other.covs_m2)
        )

    def index_of(self, landmark_id: str) -> int:
        """Position of `landmark_id` in `ids`; KeyError when absent."""
        return self.ids.index(landmark_id)

    def with_name(self, name: str, **metadata: Any) -> LandmarkMap:
        """A copy under another name, with `metadata` merged in."""
        return LandmarkMap(self.ids, self.means_m, self.covs_m2, name, {**self.metadata, **metadata})

    @classmethod
    def isotropic(
        cls,
        ids: Sequence[str],
        means_m: Sequence[Sequence[float]] | np.ndarray,
        sigma_m: float,
        name: str = "",
        metadata: Mapping[str, Any] | None = None,
    ) -> LandmarkMap:
        """A map whose landmarks all have covariance sigma_m² I."""
        n = len(ids)
        covs = np.broadcast_to(np.eye(2) * sigma_m**2, (n, 2, 2))
        return cls(tuple(ids), np.asarray(means_m, float).reshape(n, 2), covs, name, metadata or {})


def _invalid_rows(means: np.ndarray, covs: np.ndarray) -> np.ndarray:
    """Indices of landmarks whose position is not finite or whose covariance breaks the rule."""
    return np.flatnonzero(~np.isfinite(means).all(axis=1) | (covariance_flaws(covs) != 0))


def _check_landmark(name: str, lid: str, mean: np.ndarray, cov: np.ndarray) -> None:
    """Raise the MapError that says what is wrong with one landmark."""
    where = f"map {name!r}: landmark {lid!r}"
    if not np.all(np.isfinite(mean)):
        raise MapError(f"{where}: position {mean.tolist()} is not finite")
    flaw = int(covariance_flaws(cov))
    if flaw:
        raise MapError(f"{where}: covariance {cov.tolist()} {COVARIANCE_FLAWS[flaw]}")
