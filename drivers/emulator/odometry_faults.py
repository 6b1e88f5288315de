"""Odometry that lies: true odometry errors that differ from the robot profile's model.

The profile's `motion_noise` is the model the agent's filter believes (independent zero-mean
increments whose variance grows with the motion, see `drivers.emulator.robot`). Real robots
break it; these faults make the emulated robot break it in known, seeded ways:

- noise_scale k: every σ of the profile's error model times k (variance k²); 0 makes the
  random-walk part exact, 0.5–4 is the range the robustness suite sweeps.
- odometry scale bias b_s (a fraction): the erroneous side's translation is (1 + b_s) times
  the other's. b_s(0) ~ N(0, scale_bias_sigma²), then a random walk in time:
  b_s(t + dt) = b_s(t) + N(0, scale_drift_per_sqrt_min² · dt_min).
- heading-rate bias b_ω (rad/s, applied while moving): dθ += b_ω · dt. b_ω(0) ~
  N(0, heading_bias_sigma²), then a random walk with σ heading_drift_per_sqrt_min per √minute.
  Both biases are correlated in time, which a random-walk model of independent increments
  cannot describe: the filter's error grows faster than its covariance says.
- slip bursts: while moving, a burst starts with hazard slips_per_min (per minute of motion,
  only outside a burst) and lasts slip_duration_s of motion; during it the translation is cut
  by the fraction slip_loss and a yaw rate ±slip_yaw (sign drawn per burst) is added. With
  λ = slips_per_min / 60 and d = slip_duration_s, the share of moving time spent slipping is
  λd / (1 + λd).

The faults act where the profile's error acts (`RobotBody`): on the body's true motion for
legged and humanoid robots (they report the command), on the encoders' report for wheeled ones.
Every draw comes from the generator handed in, so a seed fixes the lies.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from agent.models.robot_profile import MotionNoise

Increment = tuple[float, float, float]


@dataclass(frozen=True)
class OdometryFaults:
    """Settings of the lies (see the module docstring); the defaults tell the truth.

    Units: fractions for the scale, rad/s for heading rates, per √minute for the random walks,
    seconds for the slip duration.
    """

    noise_scale: float = 1.0
    scale_bias_sigma: float = 0.0
    scale_drift_per_sqrt_min: float = 0.0
    heading_bias_sigma_rad_s: float = 0.0
    heading_drift_rad_s_per_sqrt_min: float = 0.0
    slips_per_min: float = 0.0
    slip_duration_s: float = 1.0
    slip_loss: float = 0.5
    slip_yaw_rad_s: float = math.radians(10.0)

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{f.name} must be finite and >= 0, got {value}")
        if self.slip_loss > 1.0:
            raise ValueError(f"slip_loss must be in [0, 1], got {self.slip_loss}")
        if self.slip_duration_s <= 0.0:
            raise ValueError(f"slip_duration_s must be > 0, got {self.slip_duration_s}")

    @property
    def biased(self) -> bool:
        """Whether any bias or slip is on (the noise scale alone needs no state)."""
        return any((self.scale_bias_sigma, self.scale_drift_per_sqrt_min, self.heading_bias_sigma_rad_s,
                    self.heading_drift_rad_s_per_sqrt_min, self.slips_per_min))


def scaled_noise(noise: MotionNoise, k: float) -> MotionNoise:
    """The error model with every σ coefficient times k (each increment's σ times k)."""
    return MotionNoise(**{f.name: getattr(noise, f.name) * k for f in fields(MotionNoise)})


class LyingOdometry:
    """The state of the biases and slips of one run; `apply` distorts one increment."""

    def __init__(self, faults: OdometryFaults, rng: np.random.Generator):
        self.faults = faults
        self.rng = rng
        self.scale_bias = float(rng.standard_normal()) * faults.scale_bias_sigma
        self.heading_bias_rad_s = float(rng.standard_normal()) * faults.heading_bias_sigma_rad_s
        self.slip_left_s = 0.0
        self.slip_sign = 1.0

    def apply(self, inc: Increment, dt_s: float) -> Increment:
        """inc (robot frame, the erroneous side's increment) distorted over the dt_s it took.

        The biases drift every call; a standing increment (0, 0, 0) stays exact. A slip burst
        covers the moving increments whose middle falls inside it.
        """
        f = self.faults
        root_dt_min = math.sqrt(dt_s / 60.0)
        drift = self.rng.standard_normal(2) * root_dt_min
        self.scale_bias += float(drift[0]) * f.scale_drift_per_sqrt_min
        self.heading_bias_rad_s += float(drift[1]) * f.heading_drift_rad_s_per_sqrt_min
        if inc == (0.0, 0.0, 0.0):
            return inc
        slipping = self.slip_left_s > dt_s / 2.0
        if not slipping and f.slips_per_min > 0.0 and self.rng.random() < -math.expm1(
                -f.slips_per_min * dt_s / 60.0):
            self.slip_left_s, slipping = f.slip_duration_s, True
            self.slip_sign = 1.0 if self.rng.random() < 0.5 else -1.0
        gain = 1.0 + self.scale_bias
        dtheta = inc[2] + self.heading_bias_rad_s * dt_s
        if slipping:
            gain *= 1.0 - f.slip_loss
            dtheta += self.slip_sign * f.slip_yaw_rad_s * dt_s
            self.slip_left_s -= dt_s
        else:
            self.slip_left_s = 0.0
        return (inc[0] * gain, inc[1] * gain, dtheta)
