"""What the emulated camera can see, and the "smart camera" that reports it as observations.

Visibility is the emulator's own geometry (it plays the robot and never asks the agent's
vision), through the shared camera model (`agent.models.camera_model`, the one the renderer uses):
a landmark is visible when the four corners of its rectangle (the palette's layout) project
in front of the camera and inside the image, `border_px` clear of its edges; its centre is
within [min_range_m, max_range_m] of the robot; and its face is turned towards the camera by
at most `max_view_angle_rad`. Walls are assumed free of occluders.

The smart camera (observation mode, for fast evaluation) reports every visible landmark as
an `agent.types.Observation`: range and bearing from the robot origin in the robot's 2-D
frame, with Gaussian noise σ_r = range_sigma_frac · r + range_sigma_floor_m and
σ_b = bearing_sigma_rad, and `cov_rb` = diag(σ_r², σ_b²). A landmark whose class differs
from its id (a world's `class:`, landmarks that look alike) is reported as what a camera sees
of it, its class and nothing more: `class_id` = the class, `landmark_id` = `<class>#?`, a label
the agent must not take for an identity (on the wire a class equal to the id is no class of its
own, so the label cannot be the bare class).

With `facing_sigma_rad` > 0 it also reports each landmark's facing relative to the line of sight
(agent.types.Observation: 0 for a face seen squarely, minus the view angle v), with noise
σ_f = min(facing_sigma_rad / cos v, facing_sigma_max_rad) and `facing_var_rad2` = σ_f²: a face
turned away foreshortens, so its orientation is measured the less well the more edge-on it is,
as the ratio of its projected to its true width, cos v, shrinks. Off (0, the default) it reports
no facing and draws no extra random numbers, so a run's observations are those it always gave.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agent.models.angles import wrap_angle
from agent.models.camera_model import CameraModel, robot_from_world
from agent.models.palette import LandmarkLayout
from agent.models.robot_profile import RobotProfile
from agent.models.world import World
from agent.types import Observation
from drivers.emulator.robot import Pose


@dataclass(frozen=True)
class SensorModel:
    """Visibility limits and observation noise (see the module docstring)."""

    min_range_m: float = 0.15
    max_range_m: float = 3.0
    max_view_angle_rad: float = math.radians(70.0)
    border_px: float = 2.0
    range_sigma_frac: float = 0.05
    range_sigma_floor_m: float = 0.01
    bearing_sigma_rad: float = math.radians(2.0)
    facing_sigma_rad: float = 0.0
    facing_sigma_max_rad: float = math.radians(30.0)


def landmark_corners_m(world: World, layout: LandmarkLayout) -> np.ndarray:
    """(n, 4, 3) world corners of each landmark's whole rectangle (all K primitives)."""
    span = layout.offsets_m()
    pitch_extent = (span.max() - span.min()) / 2.0 if span.size else 0.0
    half_w = pitch_extent + layout.width_m / 2.0
    half_h = layout.height_m / 2.0
    if layout.stacked:
        half_w, half_h = layout.width_m / 2.0, pitch_extent + layout.height_m / 2.0
    out = np.empty((len(world.landmarks), 4, 3))
    for i, lm in enumerate(world.landmarks):
        right = np.array([-math.sin(lm.facing_rad), math.cos(lm.facing_rad), 0.0])
        centre = np.array([lm.x_m, lm.y_m, lm.height_m])
        for j, (a, b) in enumerate(((-1, -1), (1, -1), (1, 1), (-1, 1))):
            out[i, j] = centre + a * half_w * right + (0.0, 0.0, b * half_h)
    return out


class Visibility:
    """Vectorised visibility of all landmarks of a world from one body pose and head state."""

    def __init__(self, world: World, profile: RobotProfile, layout: LandmarkLayout,
                 model: SensorModel):
        self.world = world
        self.model = model
        self.camera = CameraModel.from_profile(profile)
        self.xy_m = world.positions_m()
        self.facing_rad = np.array([lm.facing_rad for lm in world.landmarks], dtype=float)
        self.corners_m = landmark_corners_m(world, layout).reshape(-1, 3)

    def visible(self, pose: Pose, pan_rad: float, tilt_rad: float) -> np.ndarray:
        """(n,) bool: which landmarks the camera sees from this body pose and head state."""
        n = len(self.xy_m)
        if n == 0:
            return np.zeros(0, dtype=bool)
        m = self.model
        uv, depth = self.camera.project(robot_from_world(self.corners_m, pose), pan_rad, tilt_rad)
        width, height = self.camera.size_px
        with np.errstate(invalid="ignore"):
            inside = ((depth > 0) & (uv[:, 0] >= m.border_px) & (uv[:, 0] <= width - m.border_px)
                      & (uv[:, 1] >= m.border_px) & (uv[:, 1] <= height - m.border_px))
        in_image = inside.reshape(n, 4).all(axis=1)
        rel = self.xy_m - pose[:2]
        dist_m = np.hypot(rel[:, 0], rel[:, 1])
        # The face must be turned to the robot: the landmark's normal vs. landmark→robot.
        view = wrap_angle(np.arctan2(-rel[:, 1], -rel[:, 0]) - self.facing_rad)
        return (in_image & (dist_m >= m.min_range_m) & (dist_m <= m.max_range_m)
                & (np.abs(view) <= m.max_view_angle_rad))


#: What the smart camera names an observation of a landmark it cannot tell from others of its class.
UNKNOWN_INSTANCE = "#?"


class SmartCamera:
    """Observation-mode camera: noisy range/bearing of the visible landmarks."""

    def __init__(self, visibility: Visibility, rng: np.random.Generator):
        self.visibility = visibility
        self.rng = rng
        landmarks = visibility.world.landmarks
        # (landmark_id, class_id) each landmark is reported with (module docstring).
        self.labels = [(lm.class_code + UNKNOWN_INSTANCE, lm.class_code) if lm.ambiguous else (lm.landmark_id, "")
                       for lm in landmarks]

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
        bearing_rad = wrap_angle(bearing_rad + noise[:, 1] * m.bearing_sigma_rad)
        facing_rad = facing_var = np.full(idx.size, math.nan)
        if m.facing_sigma_rad > 0.0:
            view = wrap_angle(np.arctan2(-rel[:, 1], -rel[:, 0]) - vis.facing_rad[idx])
            # min(σ0 / cos v, σ_max), also where cos v ≤ 0 (a `seen` mask may pass such a face)
            sigma_f = m.facing_sigma_rad / np.maximum(np.cos(view), m.facing_sigma_rad / m.facing_sigma_max_rad)
            facing_rad = wrap_angle(-view + self.rng.standard_normal(idx.size) * sigma_f)
            facing_var = sigma_f ** 2
        labels = self.labels
        return [
            Observation(labels[i][0], float(r), float(b), np.diag([s ** 2, m.bearing_sigma_rad ** 2]), stamp_us,
                        class_id=labels[i][1], facing_rad=float(f), facing_var_rad2=float(v))
            for i, r, b, s, f, v in zip(idx, range_m, bearing_rad, sigma_r, facing_rad, facing_var, strict=True)
        ]
