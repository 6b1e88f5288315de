"""The limits every number and file that comes from outside must respect, in one place.

Map files (`envid db import`, `envid identify`), world layouts (`envid db import-world`), maps
read back from the environment database, and any other input path that carries positions or
their covariances check them against one `InputLimits`: the `limits:` section of the agent
config (configs/README.md), whose defaults are the values below. A number inside the limits
keeps every later computation finite (squared distances, products of covariances); a number
outside them is refused with a message naming the limit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agent.config_files import Section

#: The field of a refused landmark (as map files name it), indexed by the code
#: `InputLimits.landmark_flaws` gives (0: within the limits).
LANDMARK_FLAWS = ("", "mean_m", "cov_m2")


@dataclass(frozen=True)
class InputLimits:
    """Physical bounds and sizes of maps read from outside.

    max_extent_m: largest |x| and |y| of a landmark position in the map frame, metres.
    min_variance_m2, max_variance_m2: bounds of the variance of a position covariance along
        every direction (its eigenvalues), m²: below the floor a covariance claims a precision
        no sensor has and makes the matching ill-conditioned; above the ceiling it says nothing.
    max_map_file_bytes: the largest map file read; a longer one is refused before parsing.
    max_landmarks_per_map: most landmarks in one map (file or stored).
    """

    max_extent_m: float = 10_000.0
    min_variance_m2: float = 1e-12
    max_variance_m2: float = 1e8
    max_map_file_bytes: int = 4 * 1024 * 1024
    max_landmarks_per_map: int = 10_000

    def landmark_flaws(self, means_m: ArrayLike, covs_m2: ArrayLike) -> NDArray[np.int8]:
        """Per landmark, 0 when position and covariance are within the limits, else the index in
        LANDMARK_FLAWS of its first flaw. means_m (n, 2) m, covs_m2 (n, 2, 2) m² symmetric → (n,)."""
        means = np.asarray(means_m, dtype=np.float64).reshape(-1, 2)
        low, high = variance_range_m2(covs_m2)
        # NaN fails every comparison, so written as "not within": a NaN is always a flaw.
        position_ok = (np.abs(means) <= self.max_extent_m).all(axis=1)
        covariance_ok = (low >= self.min_variance_m2) & (high <= self.max_variance_m2)
        return np.where(position_ok, np.where(covariance_ok, 0, 2), 1).astype(np.int8)

    def position_problem(self, mean_m: ArrayLike) -> str:
        """What is wrong with one refused position (2,) m, as `expected ..., got ...`."""
        return (f"expected |x| and |y| at most {self.max_extent_m:g} m (limits.max_extent_m), "
                f"got {np.asarray(mean_m, dtype=np.float64).tolist()}")

    def covariance_problem(self, cov_m2: ArrayLike) -> str:
        """What is wrong with one refused covariance (2, 2) m², as `expected ..., got ...`."""
        low, high = variance_range_m2(np.asarray(cov_m2, dtype=np.float64).reshape(1, 2, 2))
        return (f"expected variances between {self.min_variance_m2:g} and {self.max_variance_m2:g} m² "
                f"along every direction (limits.min_variance_m2, limits.max_variance_m2), "
                f"got {float(low[0]):g} to {float(high[0]):g}")

    def first_problem(self, means_m: ArrayLike, covs_m2: ArrayLike) -> tuple[int, str, str] | None:
        """(index, field, what is wrong) of the first landmark outside the limits, field `mean_m`
        or `cov_m2`; None when every landmark is within. Shapes as in `landmark_flaws`."""
        flaws = self.landmark_flaws(means_m, covs_m2)
        bad = np.flatnonzero(flaws)
        if not bad.size:
            return None
        i = int(bad[0])
        field = LANDMARK_FLAWS[flaws[i]]
        if field == "mean_m":
            return i, field, self.position_problem(np.asarray(means_m)[i])
        return i, field, self.covariance_problem(np.asarray(covs_m2)[i])

    def map_problem(self, ids: tuple[str, ...], means_m: ArrayLike, covs_m2: ArrayLike) -> str | None:
        """Why a map (ids, means (n, 2) m, covs (n, 2, 2) m²) breaks the limits, or None."""
        if len(ids) > self.max_landmarks_per_map:
            return f"{len(ids)} landmarks, more than limits.max_landmarks_per_map ({self.max_landmarks_per_map})"
        problem = self.first_problem(means_m, covs_m2)
        if problem is None:
            return None
        i, field, text = problem
        return f"landmark {ids[i]!r}: {field}: {text}"


#: The documented defaults, for callers given no config.
DEFAULT_LIMITS = InputLimits()


def variance_range_m2(covs_m2: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The smallest and largest eigenvalue of each symmetric 2×2 matrix of (n, 2, 2) → (n,), (n,).

    Closed form λ = m ± r, m the mean of the diagonal and r = hypot((a − c)/2, b); halves are
    taken before adding, and a non-finite input gives NaN or ±inf, never a warning.
    """
    c = np.asarray(covs_m2, dtype=np.float64).reshape(-1, 2, 2)
    a, b, d = c[:, 0, 0], c[:, 0, 1], c[:, 1, 1]
    with np.errstate(over="ignore", invalid="ignore"):
        m = 0.5 * a + 0.5 * d
        r = np.hypot(0.5 * a - 0.5 * d, b)
        return m - r, m + r


def limits_from(s: Section) -> InputLimits:
    """Read a `limits:` section; absent keys keep their defaults."""
    d = InputLimits()
    limits = InputLimits(
        max_extent_m=s.float("max_extent_m", d.max_extent_m, positive=True),
        min_variance_m2=s.float("min_variance_m2", d.min_variance_m2, positive=True),
        max_variance_m2=s.float("max_variance_m2", d.max_variance_m2, positive=True),
        max_map_file_bytes=s.int("max_map_file_bytes", d.max_map_file_bytes, min=1),
        max_landmarks_per_map=s.int("max_landmarks_per_map", d.max_landmarks_per_map, min=1),
    )
    s.done()
    if limits.max_variance_m2 <= limits.min_variance_m2:
        raise s.error("max_variance_m2", f"expected a value > min_variance_m2 ({limits.min_variance_m2:g})")
    return limits
