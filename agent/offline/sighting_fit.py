"""Measuring a sensor's sighting error model from a run with ground truth (MRCLAM layout).

The map's error model of a sighting (agent.offline.mrclam.SightingNoise) is white noise plus a
first-order Gauss–Markov error per landmark. Its four numbers are measured, not picked: with the
robot's motion-capture poses interpolated at each sighting's stamp and the surveyed landmark
positions, every sighting has a true range and bearing, hence an error — the relative range error
(z_r − r) / r and the bearing error z_b − b. Then:

- σ: the robust standard deviation of each error (1.4826 × the median absolute deviation from the
  median), so the heavy tails (a misread barcode, a motion-capture glitch) do not set it;
- the correlation ρ(d) of one landmark's error between two of its sightings (of one run) as a
  function of d, how far the landmark travelled in the robot's frame from the one to the other
  (the path through the sightings in between, as the map propagates the error) — the viewpoint,
  not the time: on Dataset6 the range error of a robot standing still stays correlated at 0.99
  whatever the time between the sightings, and falls to 0.3 once the landmark moved 1 m in the
  robot's frame. Per distance bin, pooled over landmarks and runs, the correlation coefficient
  of winsorised z-scores (|z| ≤ `_CLIP_Z`, so a single outlier pair cannot dominate a bin);
- the model ρ(d) = a exp(−d / L) fitted by least squares over the bins, for range and bearing
  each: a of the variance is the coloured part (σ_c² = a σ²), 1 − a the white part, L the
  correlation length. a is at most the correlation of the closest bin (the "nugget": what the
  error loses between two sightings from the same viewpoint is white), so the white part never
  vanishes where the exponential cannot follow a flatter start. The bins are log-spaced and
  weigh the same, so the few centimetres a landmark moves between two consecutive sightings
  count as much as the long way round between visits (cf. the autocorrelation fit of a
  Gauss–Markov model, Gelb, "Applied Optimal Estimation", 1974, §3.8).

A reading repeated exactly (the same range and bearing as the barcode's previous sighting) is not
a new measurement and is left out, as the replay leaves it out. Pure: parsed records in, numbers
out; `envid dataset mrclam-noise DIR` runs it on a dataset folder.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from agent.models.angles import wrap_angle
from agent.offline.mrclam import Dataset, RobotRun, SightingNoise, repeated_readings

# Distance bins (m) of the correlation: log-spaced from the ~1 cm a landmark moves in the robot's
# frame between two sightings of a slow robot to the size of a room.
DISTANCE_EDGES_M = (0.0, 0.01, 0.02, 0.04, 0.08, 0.16, 0.32, 0.64, 1.28, 2.56, 5.12)
_CLIP_Z = 3.0  # winsorising bound of the z-scores (the correlation of a Gaussian is unchanged to 1 %)
_LENGTH_GRID_M = np.geomspace(0.01, 100.0, 400)


@dataclass(frozen=True, eq=False)
class SightingErrors:
    """Errors of one run's landmark sightings against ground truth: stamps (m,), barcodes (m,),
    the true landmark positions in the robot's frame (m, 2), relative range errors (m,) and
    bearing errors (m,, rad)."""

    time_s: np.ndarray
    barcode: np.ndarray
    view_m: np.ndarray
    range_rel: np.ndarray
    bearing_rad: np.ndarray


@dataclass(frozen=True)
class SightingFit:
    """The measured error model (module docstring) and what it was fitted to.

    sightings: errors used; range_sigma_rel, bearing_sigma_rad: robust σ of the whole error;
    distances_m: bin centres; range_correlation, bearing_correlation: measured ρ per bin; pairs: per
    bin; range_coloured_share, bearing_coloured_share: a; range_length_m, bearing_length_m: L.
    """

    sightings: int
    range_sigma_rel: float
    bearing_sigma_rad: float
    distances_m: tuple[float, ...]
    range_correlation: tuple[float, ...]
    bearing_correlation: tuple[float, ...]
    pairs: tuple[int, ...]
    range_coloured_share: float
    bearing_coloured_share: float
    range_length_m: float
    bearing_length_m: float

    def noise(self) -> SightingNoise:
        """The fit as the replay's sighting error model."""
        return SightingNoise(
            range_floor_m=0.0,
            range_per_m=self.range_sigma_rel * math.sqrt(1.0 - self.range_coloured_share),
            bearing_rad=self.bearing_sigma_rad * math.sqrt(1.0 - self.bearing_coloured_share),
            coloured_range_rel=self.range_sigma_rel * math.sqrt(self.range_coloured_share),
            coloured_bearing_rad=self.bearing_sigma_rad * math.sqrt(self.bearing_coloured_share),
            range_length_m=self.range_length_m,
            bearing_length_m=self.bearing_length_m,
        )

    def as_dict(self) -> dict[str, object]:
        """JSON-ready, with the model in the replay's terms under `noise`."""
        n = self.noise()
        return {"sightings": self.sightings, "range_sigma_rel": self.range_sigma_rel,
                "bearing_sigma_rad": self.bearing_sigma_rad, "distances_m": list(self.distances_m),
                "range_correlation": list(self.range_correlation),
                "bearing_correlation": list(self.bearing_correlation), "pairs": list(self.pairs),
                "range_coloured_share": self.range_coloured_share,
                "bearing_coloured_share": self.bearing_coloured_share,
                "range_length_m": self.range_length_m, "bearing_length_m": self.bearing_length_m,
                "noise": {"range_per_m": n.range_per_m, "bearing_rad": n.bearing_rad,
                          "coloured_range_rel": n.coloured_range_rel, "coloured_bearing_rad": n.coloured_bearing_rad,
                          "range_length_m": n.range_length_m, "bearing_length_m": n.bearing_length_m}}


def sighting_errors(run: RobotRun, dataset: Dataset) -> SightingErrors:
    """The errors of a run's landmark sightings within its ground truth's time span.

    ValueError when the run has no ground truth or the dataset no surveyed landmarks.
    """
    gt, m = run.groundtruth, run.measurements
    if gt is None or gt.time_s.size < 2:
        raise ValueError(f"{run.dataset} robot {run.robot}: no ground-truth poses")
    subjects = dataset.landmark_barcodes
    known = {b: dataset.landmark_truth[s][:2] for b, s in subjects.items() if s in dataset.landmark_truth}
    if not known:
        raise ValueError(f"{run.dataset}: no surveyed landmarks")
    keep = (np.isin(m.barcode, list(known)) & ~repeated_readings(m)
            & (m.time_s >= gt.time_s[0]) & (m.time_s <= gt.time_s[-1]))
    t, code = m.time_s[keep], m.barcode[keep]
    x = np.interp(t, gt.time_s, gt.x_m)
    y = np.interp(t, gt.time_s, gt.y_m)
    th = np.interp(t, gt.time_s, np.unwrap(gt.theta_rad))
    lm = np.array([known[int(c)] for c in code]).reshape(-1, 2)
    r = np.hypot(lm[:, 0] - x, lm[:, 1] - y)
    b = np.arctan2(lm[:, 1] - y, lm[:, 0] - x) - th
    ok = r > 0.0
    bearing = np.array([wrap_angle(v) for v in (m.bearing_rad[keep] - b)[ok]])
    c, s = np.cos(th), np.sin(th)
    dx, dy = lm[:, 0] - x, lm[:, 1] - y
    view = np.column_stack([c * dx + s * dy, -s * dx + c * dy])
    return SightingErrors(t[ok], code[ok], view[ok], (m.range_m[keep][ok] - r[ok]) / r[ok], bearing)


def fit_sighting_noise(runs: Sequence[SightingErrors], edges_m: Sequence[float] = DISTANCE_EDGES_M) -> SightingFit:
    """Fit the white + Gauss–Markov model to the errors of one or more runs (module docstring)."""
    range_rel = np.concatenate([e.range_rel for e in runs]) if runs else np.zeros(0)
    bearing = np.concatenate([e.bearing_rad for e in runs]) if runs else np.zeros(0)
    if range_rel.size < 10:
        raise ValueError(f"{range_rel.size} sightings with ground truth: too few to fit a noise model")
    sigma_r, sigma_b = _robust_sigma(range_rel), _robust_sigma(bearing)
    edges = np.asarray(edges_m, dtype=float)
    sums = np.zeros((4, edges.size - 1))  # Σ z_i z_j and Σ (z_i² + z_j²) / 2, range and bearing
    counts = np.zeros(edges.size - 1)
    for e in runs:
        z = np.clip(np.vstack([e.range_rel / sigma_r, e.bearing_rad / sigma_b]), -_CLIP_Z, _CLIP_Z)
        for code in np.unique(e.barcode):
            k = np.flatnonzero(e.barcode == code)
            _add_pairs(e.view_m[k], z[:, k], edges, sums, counts)
    used = counts > 0
    rho = sums[:2, used] / sums[2:, used]
    centres = (0.5 * (edges[:-1] + edges[1:]))[used]
    (share_r, length_r), (share_b, length_b) = (_fit_gauss_markov(centres, row) for row in rho)
    return SightingFit(int(range_rel.size), sigma_r, sigma_b, tuple(centres.tolist()), tuple(rho[0].tolist()),
                       tuple(rho[1].tolist()), tuple(int(c) for c in counts[used]), share_r, share_b, length_r,
                       length_b)


def _robust_sigma(e: np.ndarray) -> float:
    return float(1.4826 * np.median(np.abs(e - np.median(e))))


def _add_pairs(view_m: np.ndarray, z: np.ndarray, edges: np.ndarray, sums: np.ndarray, counts: np.ndarray) -> None:
    """Accumulate the products, mean squares (4, bins) and counts of one landmark's sighting pairs
    by the path d its position in the robot's frame took between them.

    view_m (m, 2): the landmark in the robot's frame at each sighting, in time order; z (2, m)."""
    path = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(view_m, axis=0).T))])
    i, j = np.triu_indices(path.size, 1)
    d = path[j] - path[i]
    inside = d < edges[-1]
    i, j = i[inside], j[inside]
    b = np.searchsorted(edges, d[inside], side="right") - 1
    for row in range(2):
        np.add.at(sums[row], b, z[row, i] * z[row, j])
        np.add.at(sums[2 + row], b, 0.5 * (z[row, i] ** 2 + z[row, j] ** 2))
    np.add.at(counts, b, 1.0)


def _fit_gauss_markov(distances_m: np.ndarray, rho: np.ndarray) -> tuple[float, float]:
    """The share a ∈ [0, ρ of the closest bin] and L (m) minimising Σ (ρ − a exp(−d / L))² over the
    bins (closed-form a for each L of a log-spaced grid)."""
    g = np.exp(-distances_m[None, :] / _LENGTH_GRID_M[:, None])  # (lengths, bins)
    a = np.clip(g @ rho / np.sum(g * g, axis=1), 0.0, max(float(rho[0]), 0.0))
    k = int(np.argmin(np.sum((rho[None, :] - a[:, None] * g) ** 2, axis=1)))
    return float(a[k]), float(_LENGTH_GRID_M[k])
