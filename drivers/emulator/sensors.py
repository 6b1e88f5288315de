"""What the emulated camera can see, and the "smart camera" that reports it as observations.

Visibility is the emulator's own geometry (it plays the robot and never asks the agent's
vision): a landmark is visible when its centre lies inside the camera's field of view
(with `fov_margin` of the half-angles kept free so the whole landmark is in the image),
within [min_range_m, max_range_m] of the camera, and its face is turned towards the camera
by at most `max_view_angle_rad`. Walls are assumed free of occluders (nothing blocks a line
of sight inside the floor rectangle).

The smart camera (observation mode, for fast evaluation) reports every visible landmark as
an `agent.types.Observation`: range and bearing from the robot origin in the robot's 2-D
frame, with Gaussian noise σ_r = range_sigma_frac · r + range_sigma_floor_m and
σ_b = bearing_sigma_rad, and `cov_rb` = diag(σ_r², σ_b²).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agent.robot_profile import RobotProfile
from agent.types import Observation
from agent.world import World
from drivers.emulator.robot import Pose


@dataclass(frozen=True)
class SensorModel:
    """Visibility limits and observation noise (see the module docstring)."""

    min_range_m: float = 0.15
    max_range_m: float = 3.0
    max_view_angle_rad: float = math.radians(70.0)
    fov_margin: float = 0.1
    range_sigma_frac: float = 0.05
    range_sigma_floor_m: float = 0.01
    bearing_sigma_rad: float = math.radians(2.0)


class Visibility:
    """Vectorised visibility of all landmarks of a world from one camera pose."""

    def __init__(self, world: World, profile: RobotProfile, model: SensorModel):
        self.world = world
        self.profile = profile
        self.model = model
        self.xy_m = world.positions_m()
        self.height_m = np.array([lm.height_m for lm in world.landmarks], dtype=float)
        self.facing_rad = np.array([lm.facing_rad for lm in world.landmarks], dtype=float)
        cam = profile.camera
        self.half_hfov_rad = math.atan2(cam.width_px / 2.0, cam.fx_px) * (1.0 - model.fov_margin)
        self.half_vfov_rad = math.atan2(cam.height_px / 2.0, cam.fy_px) * (1.0 - model.fov_margin)

    def camera_position(self, pose: Pose, pan_rad: float, tilt_rad: float) -> np.ndarray:
        """(x, y, z) of the optical centre in the world, metres."""
        head = self.profile.head
        x, y, th = pose
        c, s = math.cos(th), math.sin(th)
        nx, ny = head.neck_xy_m
        neck = np.array([x + c * nx - s * ny, y + s * nx + c * ny, head.neck_height_m])
        fwd, left, up = head.camera_offset_m
        ct, st = math.cos(tilt_rad), math.sin(tilt_rad)
        # Tilt pitches the head down about its left axis, then pan yaws it with the body.
        f_h, u_h = fwd * ct + up * st, -fwd * st + up * ct
        yaw = th + pan_rad
        cy, sy = math.cos(yaw), math.sin(yaw)
        return neck + np.array([cy * f_h - sy * left, sy * f_h + cy * left, u_h])

    def visible(self, pose: Pose, pan_rad: float, tilt_rad: float) -> np.ndarray:
        """(n,) bool: which landmarks the camera sees from this body pose and head state."""
        cam = self.camera_position(pose, pan_rad, tilt_rad)
        rel = self.xy_m - cam[:2]
        dist_m = np.hypot(rel[:, 0], rel[:, 1])
        yaw = pose[2] + pan_rad
        azimuth = np.angle(np.exp(1j * (np.arctan2(rel[:, 1], rel[:, 0]) - yaw)))
        elevation = np.arctan2(self.height_m - cam[2], dist_m) + tilt_rad
        # The face must be turned to the camera: the landmark's normal vs. landmark→camera.
        view = np.angle(np.exp(1j * (np.arctan2(-rel[:, 1], -rel[:, 0]) - self.facing_rad)))
        m = self.model
        return ((dist_m >= m.min_range_m) & (dist_m <= m.max_range_m)
                & (np.abs(azimuth) <= self.half_hfov_rad) & (np.abs(elevation) <= self.half_vfov_rad)
                & (np.abs(view) <= m.max_view_angle_rad))


class SmartCamera:
    """Observation-mode camera: noisy range/bearing of the visible landmarks."""

    def __init__(self, visibility: Visibility, rng: np.random.Generator):
        self.visibility = visibility
        self.rng = rng

    def observe(self, pose: Pose, pan_rad: float, tilt_rad: float, stamp_us: int,
                seen: np.ndarray | None = None) -> list[Observation]:
        """Observations at stamp_us; `seen` may pass a visibility mask already computed."""
        vis = self.visibility
        mask = vis.visible(pose, pan_rad, tilt_rad) if seen is None else seen
        idx = np.flatnonzero(mask)
        if idx.size == 0:
            return []
        x, y, th = pose
        rel = vis.xy_m[idx] - (x, y)
        range_m = np.hypot(rel[:, 0], rel[:, 1])
        bearing_rad = np.arctan2(rel[:, 1], rel[:, 0]) - th
        m = vis.model
        sigma_r = m.range_sigma_frac * range_m + m.range_sigma_floor_m
        noise = self.rng.standard_normal((idx.size, 2))
        range_m = np.maximum(range_m + noise[:, 0] * sigma_r, 0.0)
        bearing_rad = np.angle(np.exp(1j * (bearing_rad + noise[:, 1] * m.bearing_sigma_rad)))
        ids = vis.world.ids()
        return [
            Observation(ids[i], float(r), float(b),
                        np.diag([s ** 2, m.bearing_sigma_rad ** 2]), stamp_us)
            for i, r, b, s in zip(idx, range_m, bearing_rad, sigma_r, strict=True)
        ]
