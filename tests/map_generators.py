"""Seeded generators of landmark maps shared by the matching and identification tests."""

from __future__ import annotations

import numpy as np

from agent.models.landmark_map import LandmarkMap


def rotation(theta_rad: float) -> np.ndarray:
    c, s = np.cos(theta_rad), np.sin(theta_rad)
    return np.array([[c, -s], [s, c]])


def random_covs(rng: np.random.Generator, n: int, scale_m: float = 0.1) -> np.ndarray:
    """(n, 2, 2) random symmetric positive-definite covariances of about scale_m²."""
    a = rng.normal(size=(n, 2, 2)) * scale_m
    return a @ a.transpose(0, 2, 1) + np.eye(2) * (0.1 * scale_m) ** 2


def transformed(m: LandmarkMap, theta_rad: float, t_m: np.ndarray, name: str = "") -> LandmarkMap:
    """The same map seen in another frame: l' = R(θ) l + T, Σ' = R Σ Rᵀ."""
    R = rotation(theta_rad)
    return LandmarkMap(m.ids, m.means_m @ R.T + t_m, R @ m.covs_m2 @ R.T, name)


def range_bearing_map(rng: np.random.Generator, ids, positions_m: np.ndarray, viewpoint_m: np.ndarray,
                      range_rel: float, bearing_sd_rad: float) -> LandmarkMap:
    """A map of `positions_m` as a range-bearing sensor at `viewpoint_m` sees it: each landmark
    displaced by a draw of its own covariance, elongated along the line of sight."""
    d = positions_m - viewpoint_m
    r = np.hypot(d[:, 0], d[:, 1])
    u = d / r[:, None]
    v = np.stack([-u[:, 1], u[:, 0]], axis=1)
    covs = (np.einsum("ni,nj->nij", u, u) * (range_rel * r)[:, None, None] ** 2
            + np.einsum("ni,nj->nij", v, v) * (r * bearing_sd_rad)[:, None, None] ** 2)
    noise = np.einsum("nij,nj->ni", np.linalg.cholesky(covs), rng.normal(size=d.shape))
    return LandmarkMap(tuple(ids), positions_m + noise, covs)
