"""Is the stochastic map consistent? Innovation statistics, and the noise scales they imply.

A consistent filter's normalised innovation squared, NIS = νᵀ S⁻¹ ν of a 2-D range-bearing
innovation, is χ²(2): mean 2. The mean over a window of N innovations times N is χ²(2N), which
gives the 95 % band of the windowed mean (Bar-Shalom, Li & Kirubarajan, "Estimation with
Applications to Tracking and Navigation", 2001, §5.4). A mean above the band says the filter is
overconfident — in practice, the odometry error is larger or more correlated than the robot
profile's random walk (the profile is a model, the floor is not); below it, the noise models
are larger than the errors.

`NoiseAdaptation` estimates, online, two scales: λ_Q on the process noise Q of the odometry and
λ_R on the sighting noise (the white covariance of each observation and the variance of the
coloured sighting error). Each innovation tells about each scale through the part of its S that
the scale acts on NOW (the stochastic map supplies both, whitened by S):
- B_Q = H_r F_Q H_rᵀ, F_Q the process noise added to the pose since the sightings last saw it
  (carried through the motion, and after each sighting what is left of it, as the filter's own
  gain leaves it: (I − K_r H_r) F_Q (I − K_r H_r)ᵀ);
- B_R = the white covariance plus the coloured error's fresh variance since that landmark was
  last seen.
Not H_r P_rr H_rᵀ: P_rr is the pose's uncertainty in the map frame, most of which the landmarks'
cross-covariances cancel in S (on the MRCLAM runs tr(S⁻¹ H_r P_rr H_rᵀ) averaged about 90 where a
share of S is at most 2), so an estimate weighed by it hardly moves (λ 2.6 where the truth was
16 on emulated 4× odometry noise; with the fresh part, 11.7).

The scales are estimated by maximum likelihood, a scoring step per innovation
(Mehra, "On the identification of variances and adaptive Kalman filtering", IEEE TAC 1970).
With M_k = C⁻¹ B_k C⁻ᵀ and w = C⁻¹ ν (S = C Cᵀ), the log-likelihood of S + (κ_k − 1) B_k has at
κ_k = 1 the slope u_k = ½ Σ (wᵀ M_k w − tr M_k) and the information F_kk = ½ Σ tr(M_k M_k)
over the adaptation's memory (its last `memory` innovations); Δ_k = u_k / F_kk is the relative
change of that scale that makes those innovations most likely, the other held. Each log λ_k moves
by log(1 + Δ_k) / memory per innovation (κ clipped to the scale's limits), so it settles within
about a memory. The memory is the estimator's window of Mehra's method (a fading-memory estimate,
Sage & Husa 1969, weighs the past the same way with a forgetting factor b, memory ≈ 1 / (1 − b)),
and it need not be the monitor's window: the monitor's window sets how surely it can call a
mean NIS out of band, the memory how fast the scales follow a noise level that changes (on real
odometry and sensors the level moves with the turning rate and where a landmark is in the image,
faster than a window of 100). A short memory trades precision for that: with m innovations of a
scale acting on all of S (information 1 per 2-D innovation) the estimate's relative σ is about
1 / √m, and the plug-in feeds that noise back (E[1 / λ̂] > 1 / λ: the adapted NIS mean runs a
little above 2). Each scale
takes its own step rather than both one joint step (F⁻¹ u): the fixed point is the same — both
slopes zero, the maximum of the likelihood — and a window that cannot tell the two apart (both
parts of S alike, as when the robot stands still) makes no ill-conditioned solve, the scales
then simply moving together. NIS values are capped at the gate threshold first (w shrunk to the
cap), so an outlier moves the scales a bounded step (the cap cuts 0.1 % of a χ²(2) at the
default gate).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

_NIS_DOF = 2  # a range-bearing innovation
Sym2 = tuple[float, float, float]  # a symmetric 2 × 2 matrix as (m00, m01, m11)
_Z_95 = 1.959964  # two-sided 95 %: the standard normal quantile at 0.975


def chi2_quantile(dof: float, z: float) -> float:
    """χ²(dof) quantile at the standard-normal quantile z (Wilson & Hilferty 1931; ±1 % at dof ≥ 20)."""
    h = 2.0 / (9.0 * dof)
    return dof * max(1.0 - h + z * math.sqrt(h), 0.0) ** 3


def nis_band(window: int) -> tuple[float, float]:
    """95 % band of the mean NIS over `window` consistent 2-D innovations."""
    dof = _NIS_DOF * window
    return chi2_quantile(dof, -_Z_95) / window, chi2_quantile(dof, _Z_95) / window


@dataclass(frozen=True)
class Consistency:
    """The monitor's figures.

    nis_mean: mean NIS of the last `window` innovations (capped at the gate; NaN before the first);
    nis_low, nis_high: its 95 % band when the filter is consistent; nis_samples: innovations seen so
    far (the band only applies once the window is full); in_band_share: share of the innovations,
    since the window first filled, after which the windowed mean was inside the band (a consistent
    filter: about 0.95); gated_share: share of the window's innovations the gate refused;
    noise_scale: the current scale λ_Q of the process noise; state: "consistent", "overconfident"
    (mean above the band), "conservative" (below it), or "warming-up" (window not full yet);
    sighting_scale: the current scale λ_R of the sighting noise.
    """

    nis_mean: float
    nis_low: float
    nis_high: float
    nis_samples: int
    in_band_share: float
    gated_share: float
    noise_scale: float
    state: str
    sighting_scale: float = 1.0

    def as_dict(self) -> dict[str, object]:
        """JSON-ready (a mean not yet defined is null)."""
        return {"nis_mean": _finite_or_none(self.nis_mean),
                "nis_band": [self.nis_low, self.nis_high], "nis_samples": self.nis_samples,
                "in_band_share": _finite_or_none(self.in_band_share),
                "gated_share": self.gated_share, "noise_scale": self.noise_scale,
                "sighting_noise_scale": self.sighting_scale, "state": self.state}

    def summary(self) -> str:
        """One line for a person: e.g.
        `NIS 2.10 in [1.62, 2.41] consistent, 0.0 % gated, noise ×1.3, sighting ×0.8`."""
        nis = f"{self.nis_mean:.2f}" if math.isfinite(self.nis_mean) else "-"
        return (f"NIS {nis} in [{self.nis_low:.2f}, {self.nis_high:.2f}] {self.state}, "
                f"{100 * self.gated_share:.1f} % gated, noise ×{self.noise_scale:.2g}, "
                f"sighting ×{self.sighting_scale:.2g}")


class NoiseAdaptation:
    """Windowed NIS and gated share, and the noise scales λ_Q and λ_R that keep E[NIS] at 2 (see module).

    window: innovations in the monitor's window; process_limits: (λ_min, λ_max) of λ_Q (λ_max = 16: the
    odometry's σ may be up to 4× the profile's); sighting_limits: the same for λ_R; cap: the NIS
    cap (the gate threshold); adapt: False freezes both scales at 1 (monitor only); memory:
    innovations the scales' estimate remembers (module docstring; None: the monitor's window).
    """

    def __init__(self, window: int, process_limits: tuple[float, float], cap: float, adapt: bool = True,
                 sighting_limits: tuple[float, float] = (1.0, 1.0), memory: int | None = None):
        if window < 1 or (memory is not None and memory < 1):
            raise ValueError("window and memory must be at least 1")
        if not all(0.0 < low <= 1.0 <= high < math.inf for low, high in (process_limits, sighting_limits)):
            raise ValueError("scale limits must be (low, high) with 0 < low <= 1 <= high")
        self.window = window
        self.memory = window if memory is None else memory
        self._log_limits = ((math.log(process_limits[0]), math.log(process_limits[1])),
                            (math.log(sighting_limits[0]), math.log(sighting_limits[1])))
        self.cap = cap
        self.adapt = adapt
        # λ_R moves only when its limits leave it room; otherwise its direction is never read.
        self.adapts_sighting = adapt and sighting_limits[0] < sighting_limits[1]
        self.band = nis_band(window)
        self.reset()

    def reset(self) -> None:
        # The window's innovations as (NIS, gated), oldest first.
        self._recent: deque[tuple[float, bool]] = deque()
        self._sum = 0.0
        # Per scale (λ_Q, λ_R): the memory's (slope, information) terms and their sums (module docstring).
        self._terms: tuple[deque[tuple[float, float]], ...] = (deque(), deque())
        self._slopes = [0.0, 0.0]
        self._information = [0.0, 0.0]
        self._gated_count = 0
        self._seen = 0
        self._in_band = 0
        self._judged = 0
        self._log_scales = [0.0, 0.0]
        self._scales = [1.0, 1.0]  # exp of _log_scales, read at every prediction and sighting

    @property
    def noise_scale(self) -> float:
        """λ_Q: the factor on the profile's process noise covariance Q."""
        return self._scales[0]

    @property
    def sighting_scale(self) -> float:
        """λ_R: the factor on the sighting noise (white covariance and coloured variance)."""
        return self._scales[1]

    def add(self, w: tuple[float, float], process: Sym2, sighting: Sym2, gated: bool) -> None:
        """Record one innovation: w = C⁻¹ ν, whitened at the prior (before any update); process and
        sighting: M_Q and M_R, the fresh process and sighting noise in its S whitened (module
        docstring; M_R is read only when `adapts_sighting`); gated: whether the gate refused it."""
        nis = w[0] * w[0] + w[1] * w[1]
        if not nis <= self.cap:  # beyond the cap, or NaN: counted as the cap, in the direction seen
            shrink = math.sqrt(self.cap / nis) if nis == nis else 0.0
            w = (w[0] * shrink, w[1] * shrink) if shrink else (math.sqrt(self.cap), 0.0)
            nis = self.cap
        recent, window = self._recent, self.window
        total = self._sum
        if len(recent) == window:
            old_nis, old_gated = recent.popleft()
            total -= old_nis
            self._gated_count -= old_gated
        recent.append((nis, gated))
        self._sum = total = total + nis
        self._gated_count += gated
        self._seen += 1
        if len(recent) == window:
            self._judged += 1
            low, high = self.band
            self._in_band += low <= total / window <= high
        if self.adapt:
            self._step(0, w, process)
            if self.adapts_sighting:
                self._step(1, w, sighting)

    def _step(self, k: int, w: tuple[float, float], m: Sym2) -> None:
        """Add one innovation to scale k's memory of slope and information terms, then take a
        memory's share of the scoring step u / F (module docstring)."""
        (w0, w1), (m00, m01, m11) = w, m
        slope = 0.5 * (m00 * (w0 * w0 - 1.0) + 2.0 * m01 * w0 * w1 + m11 * (w1 * w1 - 1.0))
        information = 0.5 * (m00 * m00 + 2.0 * m01 * m01 + m11 * m11)
        terms, memory = self._terms[k], self.memory
        u, f = self._slopes[k] + slope, self._information[k] + information
        if len(terms) == memory:
            old_slope, old_information = terms.popleft()
            u, f = u - old_slope, f - old_information
        terms.append((slope, information))
        self._slopes[k], self._information[k] = u, f
        if not f > 0.0:
            return
        low, high = self._log_limits[k]
        step = u / f
        # Clipped to [low, high] by comparisons (min and max calls cost more than the rest of the step).
        log_kappa = math.log(1.0 + step) if step > -1.0 else low
        log_kappa = low if log_kappa < low else high if log_kappa > high else log_kappa
        log_scale = self._log_scales[k] + log_kappa / memory
        log_scale = low if log_scale < low else high if log_scale > high else log_scale
        self._log_scales[k] = log_scale
        self._scales[k] = math.exp(log_scale)

    def report(self) -> Consistency:
        n = len(self._recent)
        # A running sum of capped values: its round-off stays far below the band's width.
        mean = self._sum / n if n else math.nan
        low, high = self.band
        if n < self.window:
            state = "warming-up"
        elif mean > high:
            state = "overconfident"
        elif mean < low:
            state = "conservative"
        else:
            state = "consistent"
        gated = self._gated_count / n if n else 0.0
        in_band = self._in_band / self._judged if self._judged else math.nan
        return Consistency(mean, low, high, self._seen, in_band, gated, self.noise_scale, state,
                           self.sighting_scale)


def _finite_or_none(x: float) -> float | None:
    return x if math.isfinite(x) else None
