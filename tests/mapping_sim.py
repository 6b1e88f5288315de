"""A small seeded simulator for the stochastic-map tests: a robot circling among landmarks.

True odometry increments get noise drawn from the motion model's own covariance; observations
are range-bearing with Gaussian noise of covariance `cov_rb`, and where the landmarks are given a
facing, also the facing relative to the line of sight (`Facings`). Everything is seeded.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agent.method.stochastic_map import MappingParams, StochasticMap
from agent.models.motion_model import increment_covariance
from agent.models.robot_profile import MotionNoise
from agent.types import Observation, OdometryDelta

NOISE = MotionNoise(trans_per_m=0.02, rot_per_rad=0.02, rot_per_m=0.02, slip_per_m=0.01,
                    floor_m=0.0005, floor_rad=0.0005)
COV_RB = np.diag([0.05**2, math.radians(2.0) ** 2])


@dataclass(frozen=True)
class Facings:
    """The landmarks' faces: directions (n,) in the world frame (rad), seen only within
    `max_view_rad` of their normal, each sighting's facing with σ = sigma0_rad / cos(view angle)."""

    facing_rad: np.ndarray
    sigma0_rad: float = math.radians(3.0)
    max_view_rad: float = math.radians(70.0)


def facing_centre(lm: np.ndarray, centre: tuple[float, float] = (0.0, 2.0)) -> np.ndarray:
    """(n,) the directions from each landmark to the centre of the robot's circle: faces turned to it."""
    return np.arctan2(centre[1] - lm[:, 1], centre[0] - lm[:, 0])


@dataclass
class Step:
    """One simulated step: the noisy odometry, what was seen after it, and the true pose after it."""

    delta: OdometryDelta
    observations: list[Observation]
    true_pose: np.ndarray


def landmarks(rng: np.random.Generator, n: int = 12) -> np.ndarray:
    """(n, 2) landmark positions around the circle the robot drives, metres."""
    a = rng.uniform(0.0, 2.0 * math.pi, n)
    rad = rng.uniform(1.0, 5.0, n)
    return np.column_stack([rad * np.cos(a), 2.0 + rad * np.sin(a)])


def room_landmarks(rng: np.random.Generator, n: int = 24, half_width_m: float = 3.5) -> np.ndarray:
    """(n, 2) landmarks along the walls of a square room around the circle the robot drives
    (centre (0, 2)), evenly spaced with a seeded jitter of a fifth of the spacing, metres."""
    t = ((np.arange(n) + rng.uniform(-0.2, 0.2, n)) / n * 4.0) % 4.0  # position along the four walls
    w = half_width_m
    corners = np.array([(-w, 2.0 - w), (w, 2.0 - w), (w, 2.0 + w), (-w, 2.0 + w)])
    side, along = t.astype(int), (t % 1.0)[:, None]
    return corners[side] + along * (corners[(side + 1) % 4] - corners[side])


def run(rng: np.random.Generator, lm: np.ndarray, steps: int = 150, dt_s: float = 0.2,
        max_range_m: float = 4.0, noise: MotionNoise = NOISE, cov_rb: np.ndarray = COV_RB,
        facings: Facings | None = None) -> list[Step]:
    """Drive a circle of radius 2 m (0.3 m/s) starting at the origin facing +x; with `facings`,
    only faces turned to the robot are seen, each with its facing."""
    pose = np.zeros(3)
    v, w = 0.3, 0.15
    chol_r = np.linalg.cholesky(cov_rb)
    out = []
    for k in range(steps):
        th = w * dt_s
        u_true = np.array([v / w * math.sin(th), v / w * (1.0 - math.cos(th)), th])
        true_delta = OdometryDelta(k, *u_true, dt_s)
        Q = increment_covariance(true_delta, noise)
        u = u_true + np.linalg.cholesky(Q) @ rng.standard_normal(3)
        c, s = math.cos(pose[2]), math.sin(pose[2])
        pose = pose + np.array([c * u_true[0] - s * u_true[1], s * u_true[0] + c * u_true[1], th])
        obs = []
        for i, (lx, ly) in enumerate(lm):
            dx, dy = lx - pose[0], ly - pose[1]
            r = math.hypot(dx, dy)
            b = math.atan2(dy, dx) - pose[2]
            b = (b + math.pi) % (2 * math.pi) - math.pi
            if not (r < max_range_m and abs(b) < math.radians(80)):
                continue
            if facings is None:
                zr, zb = np.array([r, b]) + chol_r @ rng.standard_normal(2)
                obs.append(Observation(f"L{i}", float(zr), float(zb), cov_rb, k))
                continue
            # the facing relative to the line of sight is minus the view angle (agent.types.Observation)
            view = (math.atan2(-dy, -dx) - facings.facing_rad[i] + math.pi) % (2 * math.pi) - math.pi
            if abs(view) > facings.max_view_rad:
                continue
            zr, zb = np.array([r, b]) + chol_r @ rng.standard_normal(2)
            sigma = facings.sigma0_rad / math.cos(view)
            zf = (-view + sigma * rng.standard_normal() + math.pi) % (2 * math.pi) - math.pi
            obs.append(Observation(f"L{i}", float(zr), float(zb), cov_rb, k, facing_rad=float(zf),
                                   facing_var_rad2=sigma * sigma))
        out.append(Step(OdometryDelta(k, *map(float, u), dt_s), obs, pose.copy()))
    return out


def mapped(seed: int, n_landmarks: int, steps: int, params: MappingParams | None = None) -> StochasticMap:
    """The stochastic map of a seeded `run` among `n_landmarks` landmarks (`landmarks`)."""
    rng = np.random.default_rng(seed)
    lm = landmarks(rng, n_landmarks)
    m = StochasticMap(NOISE, params)
    for step in run(rng, lm, steps=steps):
        m.predict(step.delta)
        m.update(step.observations)
    return m
