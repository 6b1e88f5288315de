"""Robot profiles: camera intrinsics, head kinematics, odometry noise and locomotion limits.

One YAML file per robot in configs/robots/ (see configs/README.md). Every section is a
frozen dataclass so the vision, mapping and emulator code read typed values only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from agent.config_files import CONFIG_DIR, Section, load_yaml
from agent.errors import ConfigError


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole camera: image size (px), focal lengths and principal point (px), distortion.

    distortion: OpenCV's (k1, k2, p1, p2, k3). rate_hz: frames per second the camera delivers.
    """

    width_px: int
    height_px: int
    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    distortion: tuple[float, float, float, float, float]
    rate_hz: float

    @property
    def half_fov_rad(self) -> float:
        """Horizontal half field of view (rad), to the farther image edge (distortion ignored)."""
        return math.atan2(max(self.cx_px, self.width_px - self.cx_px), self.fx_px)


@dataclass(frozen=True)
class HeadKinematics:
    """Pan/tilt head on the robot body.

    neck_xy_m: pan axis position in the robot frame (x forward, y left).
    neck_height_m: height of the tilt axis above the floor.
    camera_offset_m: optical centre from the tilt axis, (forward, left, up), in the head frame.
    Angles: pan CCW about +z, tilt positive looking DOWN (as head joints usually report).
    angle_sigma_rad: standard deviation of the reported pan and tilt angles (encoder error,
    body sway), used by the vision's covariance and its ground-plane range weight.
    """

    neck_xy_m: tuple[float, float]
    neck_height_m: float
    camera_offset_m: tuple[float, float, float]
    pan_limits_rad: tuple[float, float]
    tilt_limits_rad: tuple[float, float]
    angle_sigma_rad: float = math.radians(0.2)


@dataclass(frozen=True)
class MotionNoise:
    """Odometry error model: variances grow with the motion (a random walk, agent/models/motion_model.py).

    trans_per_m: translation error (σ) after one metre travelled; rot_per_rad: heading error
    after one radian turned; rot_per_m: heading error after one metre travelled; slip_per_m:
    sideways slip after one metre (legged robots); floor_m / floor_rad: noise floors per moving
    increment.
    """

    trans_per_m: float
    rot_per_rad: float
    rot_per_m: float
    slip_per_m: float
    floor_m: float
    floor_rad: float


@dataclass(frozen=True)
class Locomotion:
    """Motion limits and odometry rate of the robot."""

    kind: str
    max_speed_m_s: float
    max_turn_rad_s: float
    odometry_rate_hz: float


@dataclass(frozen=True)
class RobotProfile:
    name: str
    camera: CameraIntrinsics
    head: HeadKinematics
    motion_noise: MotionNoise
    locomotion: Locomotion


def _camera(s: Section) -> CameraIntrinsics:
    k1, k2, p1, p2, k3 = s.floats("distortion", 5, [0.0] * 5)
    cam = CameraIntrinsics(
        s.int("width_px", min=16, max=8192), s.int("height_px", min=16, max=8192),
        s.float("fx_px", positive=True), s.float("fy_px", positive=True),
        s.float("cx_px"), s.float("cy_px"),
        (k1, k2, p1, p2, k3),
        s.float("rate_hz", 30.0, positive=True),
    )
    s.done()
    return cam


def _head(s: Section) -> HeadKinematics:
    def limits(key: str) -> tuple[float, float]:
        lo, hi = s.floats(key, 2)
        if lo > hi:
            raise s.error(key, "expected [min_deg, max_deg] with min <= max")
        return math.radians(lo), math.radians(hi)

    neck_x, neck_y = s.floats("neck_xy_m", 2, [0.0, 0.0])
    offset_x, offset_y, offset_z = s.floats("camera_offset_m", 3, [0.0, 0.0, 0.0])
    head = HeadKinematics(
        (neck_x, neck_y),
        s.float("neck_height_m", positive=True),
        (offset_x, offset_y, offset_z),
        limits("pan_limits_deg"), limits("tilt_limits_deg"),
        math.radians(s.float("angle_sigma_deg", 0.2, min=0.0, max=10.0)),
    )
    s.done()
    return head


def _motion_noise(s: Section) -> MotionNoise:
    noise = MotionNoise(
        s.float("trans_per_m", min=0.0), s.float("rot_per_rad", min=0.0),
        s.float("rot_per_m", min=0.0), s.float("slip_per_m", 0.0, min=0.0),
        s.float("floor_m", 1e-4, min=0.0), s.float("floor_rad", 1e-4, min=0.0),
    )
    s.done()
    return noise


def _locomotion(s: Section) -> Locomotion:
    loco = Locomotion(
        s.choice("kind", ("legged", "humanoid", "wheeled")),
        s.float("max_speed_m_s", positive=True), s.float("max_turn_rad_s", positive=True),
        s.float("odometry_rate_hz", 50.0, positive=True),
    )
    s.done()
    return loco


def load_robot_profile(name_or_path: str | Path) -> RobotProfile:
    """Load a profile by name (configs/robots/NAME.yaml) or by path."""
    path = Path(name_or_path)
    if not path.suffix:
        path = CONFIG_DIR / "robots" / f"{name_or_path}.yaml"
        if not path.exists():
            known = sorted(p.stem for p in (CONFIG_DIR / "robots").glob("*.yaml"))
            raise ConfigError(str(name_or_path), "", f"no such robot profile; known: {', '.join(known)}")
    top = Section(load_yaml(path), str(path))
    profile = RobotProfile(
        top.str("name"), _camera(top.section("camera")), _head(top.section("head")),
        _motion_noise(top.section("motion_noise")), _locomotion(top.section("locomotion")),
    )
    top.done()
    return profile
