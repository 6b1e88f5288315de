"""Odometry error model: the covariance of one odometry increment (pure).

The increment u = (dx_m, dy_m, dθ_rad) is measured in the previous robot frame. Its error is
modelled as independent noise along the direction of travel, across it (slip) and in heading,
whose VARIANCE grows with the motion (a random walk), as the emulator draws it
(drivers/emulator/robot.py), with d = |(dx, dy)|:

    σ_along² = trans_per_m² · d + floor_m²
    σ_across² = slip_per_m² · d + floor_m²
    σ_θ² = rot_per_rad² · |dθ| + rot_per_m² · d + floor_rad²

So the error after one metre has standard deviation `trans_per_m` whatever the odometry rate.
The floors apply to moving increments only: a robot standing still does not drift.
"""

from __future__ import annotations

import math

import numpy as np

from agent.models.robot_profile import MotionNoise
from agent.types import OdometryDelta


def increment_variances(delta: OdometryDelta, noise: MotionNoise) -> tuple[float, float, float]:
    """(σ_along², σ_across², σ_θ²) of one increment (m², m², rad²); all zero standing still."""
    d = math.hypot(delta.dx_m, delta.dy_m)
    turn = abs(delta.dtheta_rad)
    if d == 0.0 and turn == 0.0:
        return 0.0, 0.0, 0.0
    return (noise.trans_per_m**2 * d + noise.floor_m**2, noise.slip_per_m**2 * d + noise.floor_m**2,
            noise.rot_per_rad**2 * turn + noise.rot_per_m**2 * d + noise.floor_rad**2)


def increment_covariance(delta: OdometryDelta, noise: MotionNoise) -> np.ndarray:
    """Covariance Q (3, 3) of (dx_m, dy_m, dθ_rad) in the previous robot frame (m², m·rad, rad²)."""
    var_along, var_across, var_rot = increment_variances(delta, noise)
    # Rotate the (along, across) variances into the robot frame: direction of travel φ.
    d = math.hypot(delta.dx_m, delta.dy_m)
    c, s = (delta.dx_m / d, delta.dy_m / d) if d > 0.0 else (1.0, 0.0)
    diff = var_along - var_across
    return np.array([
        [var_across + diff * c * c, diff * c * s, 0.0],
        [diff * c * s, var_across + diff * s * s, 0.0],
        [0.0, 0.0, var_rot],
    ])
