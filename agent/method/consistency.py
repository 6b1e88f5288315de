"""Is the stochastic map consistent? Innovation statistics, and the process-noise scale they imply.

A consistent filter's normalised innovation squared, NIS = νᵀ S⁻¹ ν of a 2-D range-bearing
innovation, is χ²(2): mean 2. The mean over a window of N innovations times N is χ²(2N), which
gives the 95 % band of the windowed mean (Bar-Shalom, Li & Kirubarajan, "Estimation with
Applications to Tracking and Navigation", 2001, §5.4). A mean above the band says the filter is
overconfident — in practice, the odometry error is larger or more correlated than the robot
profile's random walk (the profile is a model, the floor is not).

`NoiseAdaptation` estimates, online, the scale λ of the process noise Q that makes the robot's
pose covariance as large as the innovations say it is — covariance matching (Mehra, "Approaches
to adaptive filtering", IEEE TAC 1972; Mohamed & Schwarz, "Adaptive Kalman filtering for
INS/GPS", J. Geodesy 1999). If the pose covariance is too small by a factor κ, an innovation's
covariance is S + (κ − 1) A, A = H_r P_rr H_rᵀ (the pose's share of S), so
E[NIS] = 2 + (κ − 1) tr(S⁻¹ A): over the window, κ̂ = 1 + Σ(NIS − 2) / Σ tr(S⁻¹ A) (a moment
estimate that weighs each innovation by how much the pose could have shown in it: NIS alone is
blind to the pose when the measurement noise dominates). λ follows κ̂ multiplicatively,
log λ ← log λ + log κ̂ / window per innovation, so it settles within about a window and stops
where κ̂ = 1. NIS values are capped at the gate threshold first, so an outlier moves λ a bounded
step (the cap cuts 0.1 % of a χ²(2) at the default gate: no measurable bias when consistent).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

_NIS_DOF = 2  # a range-bearing innovation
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
    noise_scale: the current scale λ of the process noise; state: "consistent", "overconfident"
    (mean above the band), "conservative" (below it), or "warming-up" (window not full yet).
    """

    nis_mean: float
    nis_low: float
    nis_high: float
    nis_samples: int
    in_band_share: float
    gated_share: float
    noise_scale: float
    state: str

    def as_dict(self) -> dict[str, object]:
        """JSON-ready (a mean not yet defined is null)."""
        return {"nis_mean": _finite_or_none(self.nis_mean),
                "nis_band": [self.nis_low, self.nis_high], "nis_samples": self.nis_samples,
                "in_band_share": _finite_or_none(self.in_band_share),
                "gated_share": self.gated_share, "noise_scale": self.noise_scale, "state": self.state}

    def summary(self) -> str:
        """One line for a person: e.g. `NIS 2.10 in [1.62, 2.41] consistent, 0.0 % gated, noise ×1.3`."""
        nis = f"{self.nis_mean:.2f}" if math.isfinite(self.nis_mean) else "-"
        return (f"NIS {nis} in [{self.nis_low:.2f}, {self.nis_high:.2f}] {self.state}, "
                f"{100 * self.gated_share:.1f} % gated, noise ×{self.noise_scale:.2g}")


class NoiseAdaptation:
    """Windowed NIS and gated share, and the process-noise scale λ that keeps E[NIS] at 2 (see module).

    window: innovations in the window; scale_limits: (λ_min, λ_max), the range of variance scales
    the adaptation may use (λ_max = 16: the odometry's σ may be up to 4× the profile's);
    cap: the NIS cap (the gate threshold); adapt: False freezes λ at 1 (monitor only).
    """

    def __init__(self, window: int, scale_limits: tuple[float, float], cap: float, adapt: bool = True):
        if window < 1:
            raise ValueError("window must be at least 1")
        self.window = window
        self.log_limits = (math.log(scale_limits[0]), math.log(scale_limits[1]))
        self._kappa_limits = (math.exp(self.log_limits[0]), math.exp(self.log_limits[1]))
        self.cap = cap
        self.adapt = adapt
        self.band = nis_band(window)
        self.reset()

    def reset(self) -> None:
        self._nis: deque[float] = deque(maxlen=self.window)
        self._share: deque[float] = deque(maxlen=self.window)
        self._gated: deque[bool] = deque(maxlen=self.window)
        self._sum = 0.0
        self._share_sum = 0.0
        self._gated_count = 0
        self._seen = 0
        self._in_band = 0
        self._judged = 0
        self._log_scale = 0.0

    @property
    def noise_scale(self) -> float:
        """λ: the factor on the profile's process noise covariance Q."""
        return math.exp(self._log_scale)

    def add(self, nis: float, pose_share: float, gated: bool) -> None:
        """Record one innovation: its NIS at the prior (before any update), tr(S⁻¹ A) — how much
        of it the robot's pose uncertainty makes up — and whether the gate refused it."""
        value = min(nis, self.cap) if nis == nis else self.cap  # NaN counts as the worst case
        share = pose_share if pose_share == pose_share and pose_share > 0.0 else 0.0
        if len(self._nis) == self.window:
            self._sum -= self._nis[0]
            self._share_sum -= self._share[0]
            self._gated_count -= self._gated[0]
        self._nis.append(value)
        self._share.append(share)
        self._gated.append(gated)
        self._sum += value
        self._share_sum += share
        self._gated_count += gated
        self._seen += 1
        if len(self._nis) == self.window:
            self._judged += 1
            self._in_band += self.band[0] <= self._sum / self.window <= self.band[1]
        if self.adapt and self._share_sum > 0.0:
            excess = (self._sum - _NIS_DOF * len(self._nis)) / self._share_sum
            kappa = min(max(1.0 + excess, self._kappa_limits[0]), self._kappa_limits[1])
            step = math.log(kappa) / self.window
            self._log_scale = min(max(self._log_scale + step, self.log_limits[0]), self.log_limits[1])

    def report(self) -> Consistency:
        n = len(self._nis)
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
        return Consistency(mean, low, high, self._seen, in_band, gated, self.noise_scale, state)


def _finite_or_none(x: float) -> float | None:
    return x if math.isfinite(x) else None
