"""Landmark admission: a new id enters the map only after it has been seen consistently.

A single sighting of an unknown id founds nothing. Sightings of ids the map does not hold are
kept as TENTATIVE landmarks in a small buffer outside the filter state (so the EKF stays small
whatever the link sends): per id, the inverse-variance fusion of its sightings' map positions.
A sighting that agrees with its tentative landmark (squared Mahalanobis distance within the
map's χ² gate) counts; one that disagrees starts the landmark afresh. Once `min_sightings`
agreeing sightings came within `window_s` of the first, the id is admitted (the caller then adds
it to the map from its latest sighting) — unless the map already holds `max_landmarks`.

The buffer holds at most `max_tentative` ids; a newcomer evicts the id seen only once that came
first (oldest first, so expired ones go before live ones), and only when there is none, the
longest unseen of those being confirmed. So a flood of one-off ids pushes out only other one-off
ids, never a landmark already seen twice; a genuine landmark gets its second sighting as long as
fewer than `max_tentative` new ids arrive between two of its sightings. Eviction is O(1).
Everything refused is counted.

Ambiguous sightings (a class, not an id: `offer_instance`) cannot name their tentative landmark:
a sighting of class C is the same tentative landmark as the nearest tentative of class C whose
position it agrees with (the same χ² gate), and founds a new tentative of C when there is none.
Those tentatives share the buffer, its limit and its eviction with the others.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from itertools import chain

import numpy as np

from agent.types import is_covariance


@dataclass(frozen=True)
class AdmissionParams:
    """The `admission:` section of configs/agent.yaml.

    min_sightings: agreeing sightings an id needs before it enters the map (1: at once).
    window_s: they must all come within this long of the first (robot time, s).
    max_tentative: ids kept waiting for admission at once. max_landmarks: the map's capacity.
    """

    min_sightings: int = 3
    window_s: float = 5.0
    max_tentative: int = 256
    max_landmarks: int = 128


@dataclass
class AdmissionCounters:
    """What admission decided since start (never reset by `reset`).

    admitted: ids let into the map; inconsistent: sightings that disagreed with their tentative
    landmark (it started afresh); expired: tentative landmarks that ran out of time; evicted:
    pushed out of the full buffer; map_full: admissions refused because the map was at capacity;
    degenerate: sightings whose map position has no proper covariance (a range next to zero seen
    from a pose known exactly), refused before they are used.
    """

    admitted: int = 0
    inconsistent: int = 0
    expired: int = 0
    evicted: int = 0
    map_full: int = 0
    degenerate: int = 0


# A tentative landmark's key: the id it was sighted with, or for ambiguous sightings (class, serial).
_Key = str | tuple[str, int]


@dataclass
class _Tentative:
    mean_m: np.ndarray  # (2,) fused map position
    info: np.ndarray  # (2, 2) information matrix (inverse covariance), m⁻²
    sightings: int
    first_us: int
    last_us: int


def sighting_in_map(pose: tuple[float, float, float], pose_cov: np.ndarray, range_m: float,
                    bearing_rad: float, cov_rb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Map position (2,) and its covariance (2, 2) of a range-bearing sighting from `pose`.

    pose (x_m, y_m, θ_rad) with covariance pose_cov (3, 3); cov_rb (2, 2) in (m², m·rad, rad²).
    First-order propagation, as the map initialises a landmark.
    """
    x, y, th = pose
    a = th + bearing_rad
    c, s = math.cos(a), math.sin(a)
    gx = np.array([[1.0, 0.0, -range_m * s], [0.0, 1.0, range_m * c]])
    gz = np.array([[c, -range_m * s], [s, range_m * c]])
    mean = np.array([x + range_m * c, y + range_m * s])
    return mean, gx @ pose_cov @ gx.T + gz @ cov_rb @ gz.T


class LandmarkAdmission:
    """The tentative buffer and its rule (see the module docstring)."""

    def __init__(self, params: AdmissionParams | None = None):
        self.params = params or AdmissionParams()
        self.counters = AdmissionCounters()
        # Both in eviction order: seen once by first sighting, seen more by last sighting.
        self._once: dict[_Key, _Tentative] = {}
        self._more: dict[_Key, _Tentative] = {}
        self._serial = 0  # of the last tentative founded by an ambiguous sighting

    def reset(self) -> None:
        """Forget every tentative landmark (a new map); the counters stay."""
        self._once.clear()
        self._more.clear()

    @property
    def tentative(self) -> int:
        return len(self._once) + len(self._more)

    def offer_instance(self, class_id: str, mean_m: np.ndarray, cov_m2: np.ndarray, stamp_us: int,
                       mapped: int, gate_chi2: float) -> bool:
        """One ambiguous sighting of class `class_id` that no mapped landmark explains; True when
        the tentative landmark it belongs to (module docstring) is to enter the map now.
        Arguments as for `offer`."""
        key: _Key | None = None
        if is_covariance(cov_m2):
            nearest = gate_chi2
            for k, t in chain(self._once.items(), self._more.items()):
                if isinstance(k, tuple) and k[0] == class_id:
                    d = mean_m - t.mean_m
                    d2 = float(d @ np.linalg.solve(np.linalg.inv(t.info) + cov_m2, d))
                    if d2 <= nearest:
                        key, nearest = k, d2
        if key is None:
            self._serial += 1
            key = (class_id, self._serial)
        return self._offer(key, mean_m, cov_m2, stamp_us, mapped, gate_chi2)

    def offer(self, landmark_id: str, mean_m: np.ndarray, cov_m2: np.ndarray, stamp_us: int,
              mapped: int, gate_chi2: float) -> bool:
        """One sighting of an id the map does not hold; True when it is to enter the map now.

        mean_m (2,), cov_m2 (2, 2): the sighting's map position (`sighting_in_map`);
        mapped: landmarks in the map now; gate_chi2: the squared-Mahalanobis gate.
        """
        return self._offer(landmark_id, mean_m, cov_m2, stamp_us, mapped, gate_chi2)

    def _offer(self, landmark_id: _Key, mean_m: np.ndarray, cov_m2: np.ndarray, stamp_us: int,
               mapped: int, gate_chi2: float) -> bool:
        """`offer` for a tentative landmark's key."""
        p = self.params
        if not is_covariance(cov_m2):  # no inverse: refused, the tentative landmark left as it is
            self.counters.degenerate += 1
            return False
        t = self._once.pop(landmark_id, None) or self._more.pop(landmark_id, None)
        if mapped >= p.max_landmarks:
            self.counters.map_full += 1
            return False
        info = np.linalg.inv(cov_m2)
        if t is not None and stamp_us - t.first_us > p.window_s * 1e6:
            self.counters.expired += 1
            t = None
        if t is not None:
            d = mean_m - t.mean_m
            if not float(d @ np.linalg.solve(np.linalg.inv(t.info) + cov_m2, d)) <= gate_chi2:
                self.counters.inconsistent += 1
                t = None
        if t is None:
            t = _Tentative(mean_m, info, 0, stamp_us, stamp_us)
        else:
            fused_info = t.info + info
            t.mean_m = np.linalg.solve(fused_info, t.info @ t.mean_m + info @ mean_m)
            t.info = fused_info
        t.sightings += 1
        t.last_us = stamp_us
        if t.sightings >= p.min_sightings:
            self.counters.admitted += 1
            return True
        while self.tentative >= p.max_tentative:
            self._evict(stamp_us)
        (self._once if t.sightings == 1 else self._more)[landmark_id] = t
        return False

    def _evict(self, now_us: int) -> None:
        """Drop the first id seen only once, else the longest unseen of the others."""
        queue = self._once or self._more
        victim = next(iter(queue))
        if now_us - queue.pop(victim).first_us > self.params.window_s * 1e6:
            self.counters.expired += 1
        else:
            self.counters.evicted += 1
