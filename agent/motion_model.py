"""Odometry error model: the covariance of one odometry increment (pure).

The increment u = (dx_m, dy_m, dθ_rad) is measured in the previous robot frame. Its error is
modelled as independent noise along the direction of travel, across it (slip) and in heading,
each with a standard deviation proportional to the motion plus a floor (`MotionNoise`):

    σ_along = trans_per_m · d                      (+ floor_m)
    σ_across = slip_per_m · d                      (+ floor_m)
    σ_θ = rot_per_rad · |dθ| + rot_per_m · d       (+ floor_rad)

with d = |(dx, dy)|. Floors are added in quadrature so a standing robot still has a small,
positive-definite increment covariance.
"""

from __future__ import annotations

import math

import numpy as np

from agent.robot_profile import MotionNoise
from agent.types import OdometryDelta


def increment_covariance(delta: OdometryDelta, noise: MotionNoise) -> np.ndarray:
    """Covariance Q (3, 3) of (dx_m, dy_m, dθ_rad) in the previous robot frame (m², m·rad, rad²)."""
    d = math.hypot(delta.dx_m, delta.dy_m)
    var_along = (noise.trans_per_m * d) ** 2 + noise.floor_m**2
    var_across = (noise.slip_per_m * d) ** 2 + noise.floor_m**2
    var_rot = (noise.rot_per_rad * abs(delta.dtheta_rad) + noise.rot_per_m * d) ** 2 + noise.floor_rad**2
    # Rotate the (along, across) variances into the robot frame: direction of travel φ.
    c, s = (delta.dx_m / d, delta.dy_m / d) if d > 0.0 else (1.0, 0.0)
    diff = var_along - var_across
    return np.array([
        [var_across + diff * c * c, diff * c * s, 0.0],
        [diff * c * s, var_across + diff * s * s, 0.0],
        [0.0, 0.0, var_rot],
    ])
