"""A seeded stream of typed robot messages: odometry poses and range-bearing observations.

The robot drives a circle in a world; odometry (50 Hz) integrates noisy increments; every
`obs_period_us` it observes the landmarks within range and in front, with noise.
"""

from __future__ import annotations

import math

import numpy as np

from agent.models.world import World
from agent.types import Observation, OdometrySample


def stream(world: World, rng: np.random.Generator, duration_s: float = 30.0, odo_hz: float = 50.0,
           obs_period_us: int = 100_000, radius_m: float = 0.5, speed_m_s: float = 0.15,
           range_sd_m: float = 0.03, bearing_sd_rad: float = 0.02):
    """Yields (stamp_us, message) in time order."""
    x, y, th = world.start_pose
    odo = np.array([0.0, 0.0, 0.0])
    w = speed_m_s / radius_m
    dt = 1.0 / odo_hz
    cov = np.diag([range_sd_m**2, bearing_sd_rad**2])
    positions = world.positions_m()
    next_obs = 0
    for k in range(int(duration_s * odo_hz)):
        t_us = int(k * dt * 1e6)
        # true motion
        x += speed_m_s * dt * math.cos(th)
        y += speed_m_s * dt * math.sin(th)
        th += w * dt
        # odometry integrates the same motion with 5% noise per step
        ds = speed_m_s * dt * (1 + rng.normal(scale=0.05))
        dth = w * dt * (1 + rng.normal(scale=0.05))
        odo += [ds * math.cos(odo[2]), ds * math.sin(odo[2]), dth]
        yield t_us, OdometrySample(t_us, float(odo[0]), float(odo[1]), float(odo[2]))
        if t_us >= next_obs:
            next_obs += obs_period_us
            for lid, (lx, ly) in zip(world.ids(), positions, strict=True):
                r = math.hypot(lx - x, ly - y)
                b = (math.atan2(ly - y, lx - x) - th + math.pi) % (2 * math.pi) - math.pi
                if r < 4.0 and abs(b) < math.radians(100):
                    yield t_us, Observation(lid, r + rng.normal(scale=range_sd_m),
                                            b + rng.normal(scale=bearing_sd_rad), cov, t_us)
