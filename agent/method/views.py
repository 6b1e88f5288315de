"""Where the camera looked during a visit, and how far it sees: which stored landmarks it should have seen.

The evidence of a landmark that is missing from the current map (agent/method/evidence.py) is
only evidence if the robot would have seen it: it stood within the camera's reach AND inside its
field of view at some moment. A distance to the driven path alone counts landmarks behind the
robot, or beyond the wall the camera faced, as missed; a robot that stays in a small room then
looks like a robot in a large room that missed half of it, and a large room explored in full
looks like a room whose far landmarks were taken down.

`CameraViews` keeps, for points of the path a `step_m` of travel apart, which directions the
camera's horizontal field of view covered while the robot was there (`bins` world-frame bearing
bins over the full turn): the camera's direction is the robot's heading plus the head's pan, its half-width
the camera's half field of view (from the intrinsics). A landmark is in view when, from some
point, it lies within the view range and its bearing's bin was covered. A landmark the camera
sighted but the map does not hold yet (admission keeps it tentative for a few sightings) was
seen: it is never counted as missed (`sighted`).

The view range is what the camera has shown it reaches on this visit: the `range_quantile` of the
ranges of the sightings it made (a robust high quantile of a bounded detection range, estimated
online, so it fits the robot's camera, its detector and the landmarks' size without a number per
site); until `min_sightings` sightings, the caller's fallback. Memory is bounded: at `capacity`
points every other point goes (its bins merged into its neighbour's) and the step doubles; the
ranges are a fixed histogram.

Once the robot says it has explored the whole place (its exploration status, paper Fig. 1), every
landmark of the room it is in should have been seen, wherever the camera looked: `explored`
makes every stored landmark count as in view. A room whose layout is a subset of another one's
cannot be told from a partial visit of the larger room while the robot explores, but can be
once the robot has explored the whole place and not found the rest.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

# The most path points × bearing bins one CameraViews restored from data may hold (16 MB of flags;
# the defaults hold 256 × 72).
MAX_VIEW_CELLS = 1 << 24


class CameraViews:
    """The directions the camera covered along the path, and the ranges it saw landmarks at (module docstring).

    explored: the robot has explored the whole place (set by the caller). step_m: travel between
    path points; bins: bearing bins over the full turn; capacity: path points
    kept; range_quantile, min_sightings: of the online view range; max_range_m, range_bins: the
    histogram of sighting ranges (ranges beyond max_range_m count in its last bin); sighted: the
    ids sighted so far, at most max_ids of them (a landmark sighted but not yet in the map, still
    tentative, was seen: it is not missing).
    """

    def __init__(self, step_m: float = 0.1, bins: int = 72, capacity: int = 256,
                 range_quantile: float = 0.9, min_sightings: int = 10, max_range_m: float = 20.0,
                 range_bins: int = 200, max_ids: int = 4096):
        self.step_m = step_m
        self.bins = bins
        self.capacity = capacity
        self.range_quantile = range_quantile
        self.min_sightings = min_sightings
        self.max_range_m = max_range_m
        self.max_ids = max_ids
        self.explored = False
        self.sighted: set[str] = set()
        self._points = np.zeros((capacity, 2))
        self._covered = np.zeros((capacity, bins), dtype=bool)
        self._count = 0
        self._ranges = np.zeros(range_bins, dtype=np.int64)
        self._bin_rad = 2.0 * math.pi / bins
        self._centres_rad = (np.arange(bins) + 0.5) * self._bin_rad

    @property
    def points_m(self) -> np.ndarray:
        """(P, 2) path points (m) in the map's frame."""
        return self._points[: self._count]

    @property
    def covered(self) -> np.ndarray:
        """(P, bins) which bearing bins the camera covered at each point."""
        return self._covered[: self._count]

    def snapshot(self) -> CameraViews:
        """A copy holding only the points recorded so far (small enough to take one per identification; its
        capacity is what it holds, so more looks at it halve its path sooner)."""
        copy = CameraViews(self.step_m, self.bins, max(self._count, 1), self.range_quantile, self.min_sightings,
                           self.max_range_m, len(self._ranges), self.max_ids)
        copy._points[: self._count] = self.points_m
        copy._covered[: self._count] = self.covered
        copy._count = self._count
        copy._ranges[:] = self._ranges
        copy.explored = self.explored
        copy.sighted = set(self.sighted)
        return copy

    def as_data(self) -> dict[str, Any]:
        """The whole state as plain data (JSON-ready; `from_data` gives it back exactly): the
        settings, the path points (P, 2) m, the covered bins packed into hex text, the range
        histogram, the ids sighted (sorted) and `explored`."""
        return {"step_m": self.step_m, "bins": self.bins, "capacity": self.capacity,
                "range_quantile": self.range_quantile, "min_sightings": self.min_sightings,
                "max_range_m": self.max_range_m, "max_ids": self.max_ids, "explored": self.explored,
                "sighted": sorted(self.sighted), "points_m": self.points_m.tolist(),
                "covered": np.packbits(self.covered).tobytes().hex(), "ranges": self._ranges.tolist()}

    @classmethod
    def from_data(cls, data: dict[str, Any]) -> CameraViews:
        """The views `as_data` wrote; ValueError (or KeyError, TypeError) where the data is not such."""
        ranges = np.asarray(data["ranges"], dtype=np.int64)
        bins, capacity = int(data["bins"]), int(data["capacity"])
        # Checked before anything is allocated: a few bytes of data must not ask for gigabytes.
        if not (bins >= 1 and capacity >= 1 and capacity * bins <= MAX_VIEW_CELLS):
            raise ValueError(f"camera views: {capacity} points of {bins} bins is not a size these views have")
        views = cls(float(data["step_m"]), bins, capacity, float(data["range_quantile"]),
                    int(data["min_sightings"]), float(data["max_range_m"]), len(ranges), int(data["max_ids"]))
        points = np.asarray(data["points_m"], dtype=float).reshape(-1, 2)
        count = len(points)
        if count > views.capacity or ranges.ndim != 1 or len(ranges) == 0 or (ranges < 0).any():
            raise ValueError("camera views: more points than capacity, or a bad range histogram")
        covered = np.unpackbits(np.frombuffer(bytes.fromhex(data["covered"]), np.uint8),
                                count=count * views.bins).reshape(count, views.bins)
        views._points[:count], views._covered[:count], views._count = points, covered.astype(bool), count
        views._ranges[:] = ranges
        views.explored = bool(data["explored"])
        views.sighted = {str(lid) for lid in data["sighted"]}
        return views

    def look(self, x_m: float, y_m: float, direction_rad: float, half_fov_rad: float) -> None:
        """The camera, at (x_m, y_m), looked along `direction_rad` (map frame) with half-width `half_fov_rad`."""
        if not (math.isfinite(x_m) and math.isfinite(y_m) and math.isfinite(direction_rad)):
            return
        if self._count == 0 or np.hypot(*(self._points[self._count - 1] - (x_m, y_m))) >= self.step_m:
            if self._count == self.capacity:
                self._halve()
            self._points[self._count] = (x_m, y_m)
            self._count += 1
        self._covered[self._count - 1] |= self._arc(direction_rad, half_fov_rad)

    def saw(self, landmark_id: str, range_m: float) -> None:
        """Landmark `landmark_id` was sighted at `range_m` (mapped or still tentative)."""
        if len(self.sighted) < self.max_ids or landmark_id in self.sighted:
            self.sighted.add(landmark_id)
        if math.isfinite(range_m) and range_m >= 0.0:
            k = min(int(range_m / self.max_range_m * len(self._ranges)), len(self._ranges) - 1)
            self._ranges[k] += 1

    def view_range_m(self, fallback_m: float) -> float:
        """The range the camera has shown it reaches (module docstring), or `fallback_m` before enough sightings."""
        total = int(self._ranges.sum())
        if total < self.min_sightings:
            return fallback_m
        k = int(np.searchsorted(np.cumsum(self._ranges), self.range_quantile * total))
        return (k + 1) * self.max_range_m / len(self._ranges)

    def in_view(self, landmarks_m: np.ndarray, range_m: float) -> np.ndarray:
        """(K,) bool: which landmarks (K, 2) (m, map frame) were, from some point, within `range_m`
        and in a covered bearing bin; all of them once the whole place was explored."""
        landmarks_m = np.asarray(landmarks_m, dtype=float).reshape(-1, 2)
        if self.explored:
            return np.ones(len(landmarks_m), dtype=bool)
        if self._count == 0 or len(landmarks_m) == 0:
            return np.zeros(len(landmarks_m), dtype=bool)
        d = landmarks_m[:, None, :] - self.points_m[None, :, :]
        near = (d**2).sum(axis=-1) <= range_m**2
        bearing_bin = (np.floor(np.arctan2(d[..., 1], d[..., 0]) / self._bin_rad).astype(np.int64)) % self.bins
        looked = self.covered[np.arange(self._count)[None, :], bearing_bin]
        seen: np.ndarray = (near & looked).any(axis=1)
        return seen

    def _arc(self, direction_rad: float, half_fov_rad: float) -> np.ndarray:
        """Bins whose centre lies within half_fov_rad of direction_rad."""
        off = np.abs(np.remainder(self._centres_rad - direction_rad + math.pi, 2.0 * math.pi) - math.pi)
        arc: np.ndarray = off <= max(half_fov_rad, 0.5 * self._bin_rad)
        return arc

    def _halve(self) -> None:
        """Keep every other point; a dropped point's bins go to the point kept before it."""
        n = self._count
        pairs = n // 2
        self._covered[:pairs] = self._covered[0:2 * pairs:2] | self._covered[1:2 * pairs:2]
        self._points[:pairs] = self._points[0:2 * pairs:2]
        if n % 2:
            self._covered[pairs] = self._covered[n - 1]
            self._points[pairs] = self._points[n - 1]
        self._count = pairs + n % 2
        self._covered[self._count:] = False
        self.step_m *= 2.0
