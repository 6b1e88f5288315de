"""A straightforward dense EKF SLAM, the reference the sparse stochastic map is tested against."""

from __future__ import annotations

import math

import numpy as np

from agent.models.angles import wrap_angle
from agent.models.motion_model import increment_covariance
from agent.types import Observation, OdometryDelta
from tests import mapping_sim as sim


class DenseEKF:
    """Straightforward EKF SLAM: full Jacobians, dense products, Joseph-form covariance update."""

    def __init__(self, relinearisations: int):
        self.x = np.zeros(3)
        self.P = np.zeros((3, 3))
        self.slots: dict[str, int] = {}
        self.iters = relinearisations + 1

    def predict(self, d: OdometryDelta) -> None:
        N = self.x.size
        th = self.x[2]
        c, s = math.cos(th), math.sin(th)
        F = np.eye(N)
        F[0, 2] = -s * d.dx_m - c * d.dy_m
        F[1, 2] = c * d.dx_m - s * d.dy_m
        G = np.zeros((N, 3))
        G[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
        self.x[:3] += [c * d.dx_m - s * d.dy_m, s * d.dx_m + c * d.dy_m, d.dtheta_rad]
        self.x[2] = wrap_angle(self.x[2])
        self.P = F @ self.P @ F.T + G @ increment_covariance(d, sim.NOISE) @ G.T

    def h(self, x: np.ndarray, j: int) -> tuple[np.ndarray, np.ndarray]:
        dx, dy = x[j] - x[0], x[j + 1] - x[1]
        q = dx * dx + dy * dy
        r = math.sqrt(q)
        H = np.zeros((2, x.size))
        H[:, :3] = [[-dx / r, -dy / r, 0], [dy / q, -dx / q, -1]]
        H[:, j:j + 2] = [[dx / r, dy / r], [-dy / q, dx / q]]
        return np.array([r, wrap_angle(math.atan2(dy, dx) - x[2])]), H

    def prepare(self, landmark_id: str) -> None:
        """Called before a known landmark's update (a subclass carries extra states to now)."""

    def update(self, obs: Observation, gate: float) -> None:
        if obs.landmark_id not in self.slots:
            self.add(obs)
            return
        self.prepare(obs.landmark_id)
        j, R = self.slots[obs.landmark_id], obs.cov_rb
        z = np.array([obs.range_m, obs.bearing_rad])
        x0 = self.x.copy()
        xi = x0
        for i in range(self.iters):
            hx, H = self.h(xi, j)
            S = H @ self.P @ H.T + R
            K = self.P @ H.T @ np.linalg.inv(S)
            dz = z - hx
            dz[1] = wrap_angle(dz[1])
            if i == 0 and dz @ np.linalg.inv(S) @ dz > gate:
                return
            dx = x0 - xi
            dx[2] = wrap_angle(dx[2])
            xi = x0 + K @ (dz - H @ dx)
            xi[2] = wrap_angle(xi[2])
        IKH = np.eye(x0.size) - K @ H
        self.x = xi
        self.P = IKH @ self.P @ IKH.T + K @ R @ K.T

    def add(self, obs: Observation) -> None:
        N = self.x.size
        r, a = obs.range_m, self.x[2] + obs.bearing_rad
        J = np.zeros((N + 2, N))
        J[:N, :N] = np.eye(N)
        J[N:, :3] = [[1, 0, -r * math.sin(a)], [0, 1, r * math.cos(a)]]
        Jz = np.zeros((N + 2, 2))
        Jz[N:] = [[math.cos(a), -r * math.sin(a)], [math.sin(a), r * math.cos(a)]]
        self.x = np.concatenate([self.x, [self.x[0] + r * math.cos(a), self.x[1] + r * math.sin(a)]])
        self.P = J @ self.P @ J.T + Jz @ obs.cov_rb @ Jz.T
        self.slots[obs.landmark_id] = N
