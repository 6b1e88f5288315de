"""Does a confidence mean what it says? Calibration metrics of (confidence, right) pairs.

A confidence c is calibrated when, among the answers given with confidence c, a fraction c is
right. Inputs everywhere: `confidence` (n,) in [0, 1] and `right` (n,) bool, whether the
answer that confidence was given with turned out right (what "the answer" is in each state of
an identification is `agent.offline.evaluation.calibration`'s business, not this module's).

- `reliability_bins`: the n answers sorted into equal-width confidence bins [0, 1/B), …,
  [(B−1)/B, 1] (1.0 falls in the last); per bin its count, mean confidence and accuracy.
- `expected_calibration_error` (ECE): Σ_b (n_b / n) · |accuracy_b − mean confidence_b|, the
  bin-count-weighted gap of the reliability diagram (Naeini, Cooper & Hauskrecht, AAAI 2015;
  Guo et al., ICML 2017). 0 for a calibrated confidence (up to sampling noise), at most 1.
- `brier_score`: mean (c − right)², the squared error of c as the probability of being right
  (Brier 1950); in [0, 1], 0 only for confident right answers, 0.25 for c = 0.5 throughout.
- `confident_wrong`: how many answers were wrong although given with c ≥ threshold.

Pure: arrays in, numbers out. Empty input gives None (no answer, no calibration).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

BINS = 10


@dataclass(frozen=True)
class ReliabilityBin:
    """One bin of a reliability diagram: confidences in [lo, hi) ([lo, 1] for the last).

    mean_confidence and accuracy are None for an empty bin.
    """

    lo: float
    hi: float
    count: int
    mean_confidence: float | None
    accuracy: float | None


def _pairs(confidence, right) -> tuple[np.ndarray, np.ndarray]:
    c = np.asarray(confidence, dtype=float).ravel()
    r = np.asarray(right, dtype=bool).ravel()
    if c.shape != r.shape:
        raise ValueError(f"confidence {c.shape} and right {r.shape} differ in length")
    if c.size and not (np.all(np.isfinite(c)) and c.min() >= 0.0 and c.max() <= 1.0):
        raise ValueError("confidences must be finite and in [0, 1]")
    return c, r


def reliability_bins(confidence, right, bins: int = BINS) -> list[ReliabilityBin]:
    """The `bins` equal-width bins of the reliability diagram (see the module docstring)."""
    c, r = _pairs(confidence, right)
    which = np.minimum((c * bins).astype(int), bins - 1)
    out = []
    for b in range(bins):
        inside = which == b
        n = int(inside.sum())
        out.append(ReliabilityBin(b / bins, (b + 1) / bins, n,
                                  float(c[inside].mean()) if n else None,
                                  float(r[inside].mean()) if n else None))
    return out


def expected_calibration_error(confidence, right, bins: int = BINS) -> float | None:
    """ECE over `bins` equal-width bins, weighted by bin count; None without answers."""
    c, _ = _pairs(confidence, right)
    if not c.size:
        return None
    return sum(b.count / c.size * abs(b.accuracy - b.mean_confidence)
               for b in reliability_bins(confidence, right, bins)
               if b.accuracy is not None and b.mean_confidence is not None)


def brier_score(confidence, right) -> float | None:
    """Mean squared error of the confidence as the probability of being right; None without answers."""
    c, r = _pairs(confidence, right)
    return float(np.mean((c - r) ** 2)) if c.size else None


def confident_wrong(confidence, right, threshold: float = 0.99) -> int:
    """The number of wrong answers given with confidence ≥ threshold."""
    c, r = _pairs(confidence, right)
    return int(np.sum((c >= threshold) & ~r))
