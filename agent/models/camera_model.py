"""Camera and head geometry: pixel ↔ ray in the robot frame, through the pan/tilt chain.

Frames. Robot base (REP-103): x forward, y left, z up, origin on the floor. Head: rotated by
pan about +z at `neck_xy_m`, then by tilt about the head's +y at `neck_height_m` (a positive
rotation about +y turns +x downwards, so positive tilt looks down as the joints report it);
the optical centre sits `camera_offset_m` (forward, left, up) from the tilt axis in the head
frame. Optical frame (OpenCV): x right, y down, z along the optical axis = the head's +x.

The detector (back-projection) and the emulator's renderer (projection) both use this module,
so what one draws the other measures with the same model.
"""

from __future__ import annotations

import math

import numpy as np

from agent.models.robot_profile import CameraIntrinsics, HeadKinematics, RobotProfile

_UNDISTORT_ITERATIONS = 20  # fixed-point iterations; converges to <1e-9 for |k| < 0.5 inside the frame


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class CameraModel:
    """Pinhole + OpenCV (k1, k2, p1, p2, k3) distortion, mounted on a pan/tilt head."""

    def __init__(self, camera: CameraIntrinsics, head: HeadKinematics):
        self.camera = camera
        self.head = head
        self._k = np.array(camera.distortion, dtype=float)
        self._distorted = bool(np.any(self._k != 0.0))
        self._principal_px = np.array([camera.cx_px, camera.cy_px])
        self._focal_px = np.array([camera.fx_px, camera.fy_px])

    @classmethod
    def from_profile(cls, profile: RobotProfile) -> CameraModel:
        return cls(profile.camera, profile.head)

    @property
    def size_px(self) -> tuple[int, int]:
        """(width, height) of the image, px."""
        return self.camera.width_px, self.camera.height_px

    def camera_pose(self, pan_rad: float, tilt_rad: float) -> tuple[np.ndarray, np.ndarray]:
        """(R, c): R (3, 3) rotates optical-frame vectors into the robot frame; c (3,) optical centre, m."""
        cp, sp, ct, st = math.cos(pan_rad), math.sin(pan_rad), math.cos(tilt_rad), math.sin(tilt_rad)
        # Columns of Rz(pan)·Ry(tilt): the head's forward, left and up axes in the robot frame.
        fwd, left, up = (cp * ct, sp * ct, -st), (-sp, cp, 0.0), (cp * st, sp * st, ct)
        ox, oy, oz = self.head.camera_offset_m
        nx, ny = self.head.neck_xy_m
        centre = np.array([nx + fwd[0] * ox + left[0] * oy + up[0] * oz,
                           ny + fwd[1] * ox + left[1] * oy + up[1] * oz,
                           self.head.neck_height_m + fwd[2] * ox + left[2] * oy + up[2] * oz])
        # Optical x = −left (right), y = −up (down), z = forward.
        rot = np.array(((-left[0], -up[0], fwd[0]), (-left[1], -up[1], fwd[1]), (-left[2], -up[2], fwd[2])))
        return rot, centre

    # -- optical frame <-> pixels -------------------------------------------------------------

    def _distort(self, xy: np.ndarray) -> np.ndarray:
        k1, k2, p1, p2, k3 = self._k
        x, y = xy[:, 0], xy[:, 1]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        return np.stack([x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
                         y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y], axis=1)

    def _undistort(self, xy_d: np.ndarray) -> np.ndarray:
        xy = xy_d.copy()
        for _ in range(_UNDISTORT_ITERATIONS):
            xy = xy + (xy_d - self._distort(xy))
        return xy

    def pixels_to_normalised(self, uv_px: np.ndarray) -> np.ndarray:
        """(n, 2) pixels → (n, 2) undistorted normalised image coordinates (x/z, y/z)."""
        xy = (np.asarray(uv_px, dtype=float).reshape(-1, 2) - self._principal_px) / self._focal_px
        return self._undistort(xy) if self._distorted else xy

    def normalised_to_pixels(self, xy: np.ndarray) -> np.ndarray:
        """(n, 2) undistorted normalised coordinates → (n, 2) pixels (distortion applied)."""
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        if self._distorted:
            xy = self._distort(xy)
        c = self.camera
        return np.stack([xy[:, 0] * c.fx_px + c.cx_px, xy[:, 1] * c.fy_px + c.cy_px], axis=1)

    # -- robot frame <-> pixels ---------------------------------------------------------------

    def to_optical(self, points_robot_m: np.ndarray, pan_rad: float, tilt_rad: float) -> np.ndarray:
        """(n, 3) robot-frame points → (n, 3) optical-frame points (z = depth along the axis), m."""
        rot, centre = self.camera_pose(pan_rad, tilt_rad)
        optical_m: np.ndarray = (np.asarray(points_robot_m, dtype=float).reshape(-1, 3) - centre) @ rot
        return optical_m

    def project(self, points_robot_m: np.ndarray, pan_rad: float, tilt_rad: float
                ) -> tuple[np.ndarray, np.ndarray]:
        """(n, 3) robot-frame points → ((n, 2) pixels, (n,) depth m). Pixels are NaN where depth <= 0."""
        p = self.to_optical(points_robot_m, pan_rad, tilt_rad)
        depth = p[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = p[:, :2] / np.where(depth > 0, depth, np.nan)[:, None]
        return self.normalised_to_pixels(xy), depth

    def rays(self, uv_px: np.ndarray, pan_rad: float, tilt_rad: float) -> tuple[np.ndarray, np.ndarray]:
        """(n, 2) pixels → ((n, 3) unit ray directions in the robot frame, (3,) their origin), m."""
        xy = self.pixels_to_normalised(uv_px)
        d = np.ones((len(xy), 3))
        d[:, :2] = xy
        d /= np.sqrt((d * d).sum(axis=1, keepdims=True))
        rot, centre = self.camera_pose(pan_rad, tilt_rad)
        return d @ rot.T, centre


def robot_from_world(points_world_m: np.ndarray, pose: tuple[float, float, float]) -> np.ndarray:
    """(n, 3) world points → (n, 3) points in the frame of a robot at pose (x_m, y_m, theta_rad)."""
    x, y, theta = pose
    p = np.asarray(points_world_m, dtype=float).reshape(-1, 3) - np.array([x, y, 0.0])
    robot_m: np.ndarray = p @ _rot_z(theta)
    return robot_m
