"""The stochastic map (Smith, Self & Cheeseman): one Gaussian over the robot pose and all landmarks.

State x = [x_m, y_m, θ_rad, l1x_m, l1y_m, l2x_m, ...] (N = 3 + 2n), full covariance P (N, N),
map frame = the robot's pose when the map was started. Landmarks are keyed by id.

Costs: predict touches the 3×3 robot block and the 3×2n robot–landmark rows, O(n); the update
of one observed landmark uses the sparse measurement Jacobian (robot and that landmark's columns
only), so it costs O(n²) — no dense (N, N) Jacobian product anywhere. P lives in a preallocated
buffer that doubles when full, so steps do not reallocate the state.

Update: iterated EKF (Bell & Cathey's Gauss–Newton form), re-linearising the range-bearing
measurement around the updated estimate `relinearisations` times (the paper used an iterated
filter; 0 gives the plain EKF). A χ² innovation gate (2 dof) rejects outliers before anything is
applied; rejections are counted per landmark.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from agent.config import CONFIG_DIR, Section, load_yaml
from agent.landmark_map import LandmarkMap
from agent.motion_model import increment_covariance
from agent.robot_profile import MotionNoise
from agent.types import Observation, OdometryDelta

# Smallest eigenvalue (m²) of an exported landmark covariance: round-off in long runs can make
# a marginal slightly indefinite; LandmarkMap requires positive definite.
_MIN_EIG_M2 = 1e-10


@dataclass(frozen=True)
class MappingParams:
    """Parameters of the stochastic map (`mapping:` section of configs/agent.yaml).

    relinearisations: extra iterated-EKF linearisations per observation (0 = plain EKF).
    gate_probability: probability mass of the χ² (2 dof) innovation gate; larger accepts more.
    initial_landmarks: landmark capacity of the first covariance buffer (it doubles when full).
    """

    relinearisations: int = 1
    gate_probability: float = 0.999
    initial_landmarks: int = 16

    @property
    def gate_chi2(self) -> float:
        """Gate threshold on the squared Mahalanobis innovation: the χ²(2) quantile, −2 ln(1 − p)."""
        return -2.0 * math.log1p(-self.gate_probability)


def mapping_params_from(section: Section) -> MappingParams:
    """Read a `mapping:` section; absent keys keep their defaults."""
    d = MappingParams()
    params = MappingParams(
        section.int("relinearisations", d.relinearisations, min=0, max=10),
        section.float("gate_probability", d.gate_probability, min=0.5, max=1.0 - 1e-12),
        section.int("initial_landmarks", d.initial_landmarks, min=1, max=100_000),
    )
    section.done()
    return params


def load_mapping_params(path: str | Path | None = None) -> MappingParams:
    """The `mapping:` section of configs/agent.yaml (or `path`); defaults when file or section is absent."""
    path = Path(path) if path is not None else CONFIG_DIR / "agent.yaml"
    if not path.exists():
        return MappingParams()
    top = Section(load_yaml(path) or {}, str(path))
    return mapping_params_from(top.section("mapping", {}))


@dataclass(frozen=True)
class MapHealth:
    """Figures that tell whether the filter is healthy.

    updates: observations applied to known landmarks; rejected: observations the gate refused;
    invalid: observations with non-finite or impossible values (never applied);
    rejection_rate: rejected / (updates + rejected); rejected_by_landmark: id → count.
    """

    landmarks: int
    updates: int
    rejected: int
    invalid: int
    rejection_rate: float
    rejected_by_landmark: Mapping[str, int] = field(default_factory=dict)


def wrap_angle(a: float) -> float:
    """Angle in [−π, π)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class StochasticMap:
    """EKF SLAM over a 2-D robot pose and point landmarks observed by range and bearing."""

    def __init__(self, motion_noise: MotionNoise, params: MappingParams | None = None):
        self.motion_noise = motion_noise
        self.params = params or MappingParams()
        self.reset()

    # -- state -----------------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget every landmark; the robot is at the origin, known exactly (the map frame)."""
        cap = 3 + 2 * self.params.initial_landmarks
        self._x = np.zeros(cap)
        self._P = np.zeros((cap, cap))
        self._n = 3
        self._slots: dict[str, int] = {}
        self._updates = 0
        self._invalid = 0
        self._rejected: dict[str, int] = {}

    @property
    def x(self) -> np.ndarray:
        """State mean (N,), a read-only view."""
        v = self._x[: self._n]
        v.flags.writeable = False
        return v

    @property
    def P(self) -> np.ndarray:
        """State covariance (N, N), a read-only view."""
        v = self._P[: self._n, : self._n]
        v.flags.writeable = False
        return v

    @property
    def landmark_ids(self) -> tuple[str, ...]:
        return tuple(self._slots)

    def robot_pose(self) -> tuple[float, float, float]:
        """(x_m, y_m, θ_rad) of the robot in the map frame."""
        return float(self._x[0]), float(self._x[1]), float(self._x[2])

    def robot_cov(self) -> np.ndarray:
        """Covariance (3, 3) of the robot pose."""
        return self._P[:3, :3].copy()

    # -- predict ---------------------------------------------------------------------------------
    def predict(self, delta: OdometryDelta) -> None:
        """Move the robot by an odometry increment (previous robot frame); O(n).

        x' = x ⊕ u;  P_rr' = F P_rr Fᵀ + G Q Gᵀ;  P_rl' = F P_rl, with F = ∂x'/∂x, G = ∂x'/∂u.
        """
        u = (delta.dx_m, delta.dy_m, delta.dtheta_rad)
        if not all(math.isfinite(v) for v in u):
            self._invalid += 1
            return
        Q = increment_covariance(delta, self.motion_noise)
        x, N = self._x, self._n
        c, s = math.cos(x[2]), math.sin(x[2])
        dxw = c * u[0] - s * u[1]
        dyw = s * u[0] + c * u[1]
        F = np.array([[1.0, 0.0, -dyw], [0.0, 1.0, dxw], [0.0, 0.0, 1.0]])
        G = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        x[0] += dxw
        x[1] += dyw
        x[2] = wrap_angle(x[2] + u[2])
        P = self._P
        # Rows then columns: the robot block gets F P_rr Fᵀ, the cross blocks F P_rl and P_lr Fᵀ.
        P[:3, :N] = F @ P[:3, :N]
        P[:N, :3] = P[:N, :3] @ F.T
        P[:3, :3] += G @ Q @ G.T

    # -- update ----------------------------------------------------------------------------------
    def update(self, observations: Iterable[Observation]) -> None:
        """Apply range-bearing observations one after another (known landmarks) or add them (new)."""
        for obs in observations:
            R = np.asarray(obs.cov_rb, dtype=float)
            if not _valid_observation(obs, R):
                self._invalid += 1
            elif obs.landmark_id in self._slots:
                self._update_known(self._slots[obs.landmark_id], obs, R)
            else:
                self._add_landmark(obs, R)

    def _measure(self, x: np.ndarray, j: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """h(x) = (range, bearing) of landmark slot j, and its Jacobians wrt robot (2, 3) and landmark (2, 2)."""
        dx, dy = x[j] - x[0], x[j + 1] - x[1]
        q = dx * dx + dy * dy
        r = math.sqrt(q)
        h = np.array([r, wrap_angle(math.atan2(dy, dx) - x[2])])
        Hl = np.array([[dx / r, dy / r], [-dy / q, dx / q]])
        Hr = np.array([[-Hl[0, 0], -Hl[0, 1], 0.0], [-Hl[1, 0], -Hl[1, 1], -1.0]])
        return h, Hr, Hl

    def _update_known(self, j: int, obs: Observation, R: np.ndarray) -> None:
        """Iterated EKF update with the sparse H = [Hr 0 … Hl … 0]: O(n²).

        Iteration i linearises at x_i (x_0 = prior mean):
            K_i = P H_iᵀ S_i⁻¹,  S_i = H_i P H_iᵀ + R,
            x_{i+1} = x_0 + K_i (z − h(x_i) − H_i (x_0 − x_i)).
        P H_iᵀ only needs the robot and landmark columns of P.
        """
        N = self._n
        P = self._P[:N, :N]
        x0 = self._x[:N].copy()
        xi = x0
        z = np.array([obs.range_m, obs.bearing_rad])
        for i in range(self.params.relinearisations + 1):
            h, Hr, Hl = self._measure(xi, j)
            PHt = P[:, :3] @ Hr.T + P[:, j : j + 2] @ Hl.T  # (N, 2)
            S = Hr @ PHt[:3] + Hl @ PHt[j : j + 2] + R
            nu = z - h
            nu[1] = wrap_angle(nu[1])
            if i == 0:
                d2 = float(nu @ np.linalg.solve(S, nu))
                if not d2 <= self.params.gate_chi2:
                    self._rejected[obs.landmark_id] = self._rejected.get(obs.landmark_id, 0) + 1
                    return
            else:
                dr = x0[:3] - xi[:3]
                dr[2] = wrap_angle(dr[2])
                nu -= Hr @ dr + Hl @ (x0[j : j + 2] - xi[j : j + 2])
            # L = P Hᵀ C⁻ᵀ with S = C Cᵀ (Cholesky): K = L C⁻¹ and K S Kᵀ = L Lᵀ.
            C = np.linalg.cholesky(S)
            L = np.linalg.solve(C, PHt.T).T  # (N, 2)
            xi = x0 + L @ np.linalg.solve(C, nu)
            xi[2] = wrap_angle(xi[2])
        self._x[:N] = xi
        # Covariance: P ← P − K S Kᵀ = P − L Lᵀ with the final linearisation. With the optimal gain
        # this equals (I − KH)P and the Joseph form algebraically; the Joseph form keeps its PSD
        # guarantee only when evaluated as dense products (O(N³)) — expanded with a sparse H it is
        # the same sum of rank-2 terms. L Lᵀ is exactly symmetric (products of two columns commute),
        # so P stays symmetric; S is factored by Cholesky, so an indefinite S raises instead of
        # silently corrupting P; landmark_map() guards exported marginals against round-off.
        P -= L @ L.T
        self._updates += 1

    def _add_landmark(self, obs: Observation, R: np.ndarray) -> None:
        """Initialise a landmark from its first range-bearing sighting, with cross-covariances.

        l = (x + r cos(θ + b), y + r sin(θ + b));  P_ll = Gx P_rr Gxᵀ + Gz R Gzᵀ;  P_l· = Gx P_r·,
        with Gx = ∂l/∂(x, y, θ) and Gz = ∂l/∂(r, b).
        """
        N = self._n
        if N + 2 > self._x.size:
            self._grow()
        x, P = self._x, self._P
        r, a = obs.range_m, x[2] + obs.bearing_rad
        c, s = math.cos(a), math.sin(a)
        Gx = np.array([[1.0, 0.0, -r * s], [0.0, 1.0, r * c]])
        Gz = np.array([[c, -r * s], [s, r * c]])
        x[N] = x[0] + r * c
        x[N + 1] = x[1] + r * s
        cross = Gx @ P[:3, :N]  # (2, N)
        P[N : N + 2, :N] = cross
        P[:N, N : N + 2] = cross.T
        P[N : N + 2, N : N + 2] = Gx @ P[:3, :3] @ Gx.T + Gz @ R @ Gz.T
        self._slots[obs.landmark_id] = N
        self._n = N + 2

    def _grow(self) -> None:
        """Double the buffer (amortised O(1) per landmark)."""
        N, cap = self._n, 2 * self._x.size - 3
        x, P = np.zeros(cap), np.zeros((cap, cap))
        x[:N] = self._x[:N]
        P[:N, :N] = self._P[:N, :N]
        self._x, self._P = x, P

    # -- outputs ---------------------------------------------------------------------------------
    def landmark_map(self, name: str = "", metadata: Mapping[str, Any] | None = None) -> LandmarkMap:
        """The current map: landmark means (n, 2) and marginal covariances (n, 2, 2)."""
        ids = tuple(self._slots)
        rows = np.fromiter(self._slots.values(), dtype=int, count=len(ids))
        means = np.column_stack([self._x[rows], self._x[rows + 1]]) if len(ids) else np.zeros((0, 2))
        covs = np.empty((len(ids), 2, 2))
        P = self._P
        covs[:, 0, 0] = P[rows, rows]
        covs[:, 1, 1] = P[rows + 1, rows + 1]
        covs[:, 0, 1] = covs[:, 1, 0] = 0.5 * (P[rows, rows + 1] + P[rows + 1, rows])
        if len(ids):
            w, V = np.linalg.eigh(covs)
            if w.min() < _MIN_EIG_M2:
                w = np.maximum(w, _MIN_EIG_M2)
                covs = np.einsum("nij,nj,nkj->nik", V, w, V)
                covs = 0.5 * (covs + covs.transpose(0, 2, 1))
        return LandmarkMap(ids, means, covs, name, metadata or {})

    def health(self) -> MapHealth:
        rejected = sum(self._rejected.values())
        tried = self._updates + rejected
        return MapHealth(
            landmarks=len(self._slots), updates=self._updates, rejected=rejected, invalid=self._invalid,
            rejection_rate=rejected / tried if tried else 0.0,
            rejected_by_landmark=MappingProxyType(dict(self._rejected)),
        )


def _valid_observation(obs: Observation, R: np.ndarray) -> bool:
    """Finite, positive range, and a symmetric positive-definite 2×2 covariance."""
    if not (math.isfinite(obs.range_m) and math.isfinite(obs.bearing_rad) and obs.range_m > 0.0):
        return False
    if R.shape != (2, 2) or not np.all(np.isfinite(R)) or abs(R[0, 1] - R[1, 0]) > 1e-12 * abs(R).max():
        return False
    return bool(R[0, 0] > 0.0 and R[0, 0] * R[1, 1] - R[0, 1] * R[1, 0] > 0.0)
