"""The textbook dense EKF step that `ekf_step_ms` is measured against (its `dense_cpu_ms`).

The same predict and update of one known landmark as the benchmark's StochasticMap does, with
every matrix full, as a general-purpose EKF library computes them (N = 3 + 2n states):
    predict:  x ← x ⊕ u,  P ← F P Fᵀ + G Q Gᵀ   (F (N, N), G (N, 3), Q the increment's (3, 3));
    update:   S = H P Hᵀ + R,  K = P Hᵀ S⁻¹,  x ← x + K ν,
              P ← (I − K H) P (I − K H)ᵀ + K R Kᵀ   (Joseph form; H (2, N)).
One linearisation, no gate. O(N³) per step: at n = 10 landmarks its time is mostly the fixed cost
of a dozen small numpy products, so it measures how fast this machine runs such code today; at
large n it shows what the map's sparse H and in-place updates save. A same-run yardstick, not a
filter the agent uses.
"""

from __future__ import annotations

import math

import numpy as np

from agent.models.angles import wrap_angle


class DenseEkf:
    """Range-bearing EKF-SLAM on a full state x (N,) and covariance P (N, N): robot (x_m, y_m, θ_rad)
    first, then each landmark's (x_m, y_m)."""

    def __init__(self, x: np.ndarray, P: np.ndarray):
        self.x = np.array(x, dtype=float)
        self.P = np.array(P, dtype=float)
        self._eye = np.eye(self.x.size)

    def predict(self, dx_m: float, dy_m: float, dtheta_rad: float, q_diag: tuple[float, float, float]) -> None:
        """Move by an odometry increment (dx_m, dy_m, dtheta_rad) of the robot's frame with noise
        variances q_diag (m², m², rad²) along the increment's axes."""
        x = self.x
        c, s = math.cos(x[2]), math.sin(x[2])
        dxw, dyw = c * dx_m - s * dy_m, s * dx_m + c * dy_m
        F = self._eye.copy()
        F[0, 2], F[1, 2] = -dyw, dxw
        G = np.zeros((x.size, 3))
        G[:2, :2] = [[c, -s], [s, c]]
        G[2, 2] = 1.0
        self.P = F @ self.P @ F.T + G @ np.diag(q_diag) @ G.T
        x[0] += dxw
        x[1] += dyw
        x[2] = wrap_angle(x[2] + dtheta_rad)

    def update(self, j: int, range_m: float, bearing_rad: float, R: np.ndarray) -> None:
        """Apply a sighting (range_m, bearing_rad) of covariance R (2, 2) of the landmark whose x is at state j."""
        x, P = self.x, self.P
        dx, dy = x[j] - x[0], x[j + 1] - x[1]
        q = dx * dx + dy * dy
        r = math.sqrt(q)
        H = np.zeros((2, x.size))
        H[0, [0, 1, j, j + 1]] = -dx / r, -dy / r, dx / r, dy / r
        H[1, [0, 1, 2, j, j + 1]] = dy / q, -dx / q, -1.0, -dy / q, dx / q
        nu = np.array([range_m - r, wrap_angle(bearing_rad - (math.atan2(dy, dx) - x[2]))])
        PHt = P @ H.T
        K = PHt @ np.linalg.inv(H @ PHt + R)
        x += K @ nu
        x[2] = wrap_angle(x[2])
        A = self._eye - K @ H
        self.P = A @ P @ A.T + K @ R @ K.T
