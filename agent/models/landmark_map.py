"""The landmark map as immutable, validated data.

Landmarks of a map have unique ids but may share a class (what the detector can tell apart: a
colour code, or one class name when all landmarks look alike). A landmark of a class that
appears once in the map is named by its class (class == id: every map before format version 2
is of this kind). The instances of a repeated class are named `<class>#<k>`, k = 1, 2, ... in
the order they were first mapped (`Y#1`, `Y#2`); the id is only a name, the class is what was
seen.
"""

from __future__ import annotations

import functools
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


#: The default facing and facing variance: none known (one read-only NaN, shared).
_NO_FACING = _frozen(np.array(np.nan))


def _no_facing() -> np.ndarray:
    return _NO_FACING


@functools.cache
def _unknown_for(n: int) -> np.ndarray:
    """A read-only (n,) array of NaN, shared: most maps know no facing, and maps come by the
    100,000 (their validation skips it)."""
    return _frozen(np.full(n, np.nan))


#: What can be wrong with a landmark's facing (index as returned by `facing_flaws`).
FACING_FLAWS = ("", "has a facing without a finite positive variance",
                "has a facing that is not finite (NaN, and a NaN variance, when none is known)")


def facing_flaws(facing_rad: np.ndarray, facing_var_rad2: np.ndarray) -> np.ndarray:
    """The one rule of a landmark's facing, per element of two (n,) arrays: 0 when both are NaN
    (no facing known) or the facing is finite with a finite positive variance, else the index
    in FACING_FLAWS of the flaw; (n,) int8."""
    with np.errstate(invalid="ignore"):
        positive = np.isfinite(facing_var_rad2) & (facing_var_rad2 > 0)
    unknown = np.isnan(facing_rad) & np.isnan(facing_var_rad2)
    return np.where(np.isfinite(facing_rad), np.where(positive, 0, 1), np.where(unknown, 0, 2)).astype(np.int8)


@dataclass(frozen=True, eq=False)
class LandmarkMap:
    """A 2-D map of landmarks with unique ids (and classes that may repeat; module docstring).

    ids: n landmark ids (a colour code such as "RGB", `Y#2`, or any non-empty string), unique.
    means_m: (n, 2) landmark positions in the map frame, metres.
    covs_m2: (n, 2, 2) symmetric positive-definite position covariances, m².
    name: the map's name; metadata: free-form facts (source, robot, created, ...).
    classes: n landmark classes (non-empty text); () (the default) makes each its id.
    facing_rad: (n,) the direction each landmark's face points in the map frame, rad (CCW from
    +x), NaN where none is known; facing_var_rad2: (n,) its variance, rad², NaN exactly where the
    facing is. Either may be given as one value for all (the default: NaN, no facing known).
    """

    ids: tuple[str, ...]
    means_m: np.ndarray
    covs_m2: np.ndarray
    name: str = ""
    metadata: Mapping[str, Any] = field(default_factory=dict)
    classes: tuple[str, ...] = ()
    facing_rad: np.ndarray = field(default_factory=_no_facing)
    facing_var_rad2: np.ndarray = field(default_factory=_no_facing)

    def __post_init__(self) -> None:
        ids = tuple(self.ids)
        classes = tuple(self.classes) or ids  # the same tuple when defaulted (then already checked)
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
        if len(classes) != n:
            raise MapError(f"map {self.name!r}: {len(classes)} classes for {n} landmarks")
        if classes is not ids and not all(isinstance(c, str) and c for c in classes):
            i = next(i for i, c in enumerate(classes) if not (isinstance(c, str) and c))
            raise MapError(f"map {self.name!r}: landmark {ids[i]!r} has class {classes[i]!r}, expected text")
        facing = _per_landmark(self.name, "facing_rad", self.facing_rad, n)
        facing_var = _per_landmark(self.name, "facing_var_rad2", self.facing_var_rad2, n)
        # Checked for all landmarks at once; the first offender is named (maps come by the 10,000).
        bad = _invalid_rows(means, covs)
        if bad.size:
            _check_landmark(self.name, ids[bad[0]], means[bad[0]], covs[bad[0]])
        if facing is not facing_var:  # the same array only when both are the shared NaN (valid)
            flaws = facing_flaws(facing, facing_var)
            if flaws.any():
                i = int(np.flatnonzero(flaws)[0])
                raise MapError(f"map {self.name!r}: landmark {ids[i]!r} {FACING_FLAWS[flaws[i]]} (facing_rad "
                               f"{float(facing[i])!r}, facing_var_rad2 {float(facing_var[i])!r})")
        object.__setattr__(self, "ids", ids)
        object.__setattr__(self, "means_m", means)
        object.__setattr__(self, "covs_m2", covs)
        object.__setattr__(self, "metadata", MappingProxyType(dict(self.metadata)))
        object.__setattr__(self, "classes", classes)
        object.__setattr__(self, "facing_rad", facing)
        object.__setattr__(self, "facing_var_rad2", facing_var)

    def __len__(self) -> int:
        return len(self.ids)

    def __reduce__(self) -> tuple[type[LandmarkMap], tuple[Any, ...]]:
        # Pickled through the constructor (read-only metadata views cannot be pickled themselves).
        return (LandmarkMap, (self.ids, self.means_m, self.covs_m2, self.name, dict(self.metadata), self.classes,
                              self.facing_rad, self.facing_var_rad2))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, LandmarkMap):
            return NotImplemented
        return (
            self.ids == other.ids
            and self.name == other.name
            and dict(self.metadata) == dict(other.metadata)
            and np.array_equal(self.means_m, other.means_m)
            and np.array_equal(self.covs_m2, other.covs_m2)
            and self.classes == other.classes
            and np.array_equal(self.facing_rad, other.facing_rad, equal_nan=True)
            and np.array_equal(self.facing_var_rad2, other.facing_var_rad2, equal_nan=True)
        )

    def index_of(self, landmark_id: str) -> int:
        """Position of `landmark_id` in `ids`; KeyError when absent."""
        return self.ids.index(landmark_id)

    def with_name(self, name: str, **metadata: Any) -> LandmarkMap:
        """A copy under another name, with `metadata` merged in."""
        return LandmarkMap(self.ids, self.means_m, self.covs_m2, name, {**self.metadata, **metadata},
                           self.classes, self.facing_rad, self.facing_var_rad2)

    @property
    def has_facing(self) -> np.ndarray:
        """(n,) bool: whether each landmark's facing is known."""
        known: np.ndarray = ~np.isnan(self.facing_rad)
        return known

    @classmethod
    def isotropic(
        cls,
        ids: Sequence[str],
        means_m: Sequence[Sequence[float]] | np.ndarray,
        sigma_m: float,
        name: str = "",
        metadata: Mapping[str, Any] | None = None,
        *,
        facing_rad: Sequence[float] | np.ndarray | float = np.nan,
        facing_var_rad2: float = np.nan,
        classes: Sequence[str] = (),
    ) -> LandmarkMap:
        """A map whose landmarks all have covariance sigma_m² I and, where a facing is given (not
        NaN), the facing variance facing_var_rad2; classes as the constructor's (() : each its id)."""
        n = len(ids)
        covs = np.broadcast_to(np.eye(2) * sigma_m**2, (n, 2, 2))
        facing = np.broadcast_to(np.asarray(facing_rad, float), (n,))
        return cls(tuple(ids), np.asarray(means_m, float).reshape(n, 2), covs, name, metadata or {},
                   tuple(classes), facing_rad=facing,
                   facing_var_rad2=np.where(np.isnan(facing), np.nan, facing_var_rad2))


def _per_landmark(name: str, key: str, value: Any, n: int) -> np.ndarray:
    """`value` as a read-only (n,) float array: one value is given to every landmark."""
    if value is _NO_FACING:
        return _unknown_for(n)
    array = np.asarray(value, dtype=np.float64)
    if array.shape not in ((), (n,)):
        raise MapError(f"map {name!r}: {key} has shape {array.shape}, expected ({n},)")
    return _frozen(np.broadcast_to(array, (n,)))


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
