"""Camera and head geometry: projection and back-projection agree through the pan/tilt chain."""

import math
from dataclasses import replace

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.models.camera_model import CameraModel, robot_from_world
from agent.models.robot_profile import load_robot_profile

PROFILES = {name: load_robot_profile(name) for name in ("aibo", "sdr4x", "rover")}


def distorted(name: str) -> CameraModel:
    p = PROFILES[name]
    return CameraModel(replace(p.camera, distortion=(-0.12, 0.03, 0.001, -0.0015, 0.0)), p.head)


def test_principal_point_ray_follows_the_head():
    model = CameraModel.from_profile(PROFILES["sdr4x"])
    c = model.camera
    d, _ = model.rays(np.array([[c.cx_px, c.cy_px]]), 0.0, 0.0)
    np.testing.assert_allclose(d[0], [1.0, 0.0, 0.0], atol=1e-12)
    d, _ = model.rays(np.array([[c.cx_px, c.cy_px]]), math.radians(30), math.radians(20))
    # pan 30° left, tilt 20° down (REP-103: y left, z up)
    expect = [math.cos(0.349066) * math.cos(0.523599), math.cos(0.349066) * math.sin(0.523599),
              -math.sin(0.349066)]
    np.testing.assert_allclose(d[0], expect, atol=1e-6)


def test_optical_centre_follows_the_offsets():
    head = PROFILES["sdr4x"].head
    model = CameraModel.from_profile(PROFILES["sdr4x"])
    _, centre = model.camera_pose(0.0, 0.0)
    np.testing.assert_allclose(centre, [head.neck_xy_m[0] + head.camera_offset_m[0],
                                        head.neck_xy_m[1] + head.camera_offset_m[1],
                                        head.neck_height_m + head.camera_offset_m[2]])
    _, centre = model.camera_pose(math.pi / 2, 0.0)  # panned left: the forward offset now points +y
    np.testing.assert_allclose(centre[:2], [head.neck_xy_m[0], head.camera_offset_m[0]], atol=1e-12)


def test_pixel_right_of_centre_has_negative_bearing():
    model = CameraModel.from_profile(PROFILES["aibo"])
    d, _ = model.rays(np.array([[150.0, 72.0], [20.0, 72.0], [88.0, 130.0]]), 0.0, 0.0)
    assert d[0, 1] < 0 < d[1, 1]  # right of centre = to the robot's right
    assert d[2, 2] < 0            # below centre = downwards


@settings(max_examples=60, derandomize=True, deadline=None)
@given(name=st.sampled_from(sorted(PROFILES)), is_distorted=st.booleans(),
       pan=st.floats(-1.2, 1.2), tilt=st.floats(-0.4, 0.6),
       u=st.floats(0.05, 0.95), v=st.floats(0.05, 0.95), dist=st.floats(0.3, 6.0))
def test_project_inverts_rays(name, is_distorted, pan, tilt, u, v, dist):
    model = distorted(name) if is_distorted else CameraModel.from_profile(PROFILES[name])
    uv = np.array([[u * model.camera.width_px, v * model.camera.height_px]])
    d, origin = model.rays(uv, pan, tilt)
    point = origin + dist * d[0]
    back, depth = model.project(point[None, :], pan, tilt)
    np.testing.assert_allclose(back, uv, atol=1e-6)
    assert 0 < depth[0] <= dist + 1e-9


def test_points_behind_the_camera_do_not_project():
    model = CameraModel.from_profile(PROFILES["rover"])
    uv, depth = model.project(np.array([[-3.0, 0.0, 0.3]]), 0.0, 0.0)
    assert depth[0] < 0 and np.isnan(uv).all()


def test_robot_from_world_is_the_inverse_pose():
    pose = (1.0, -2.0, math.radians(90))
    p = robot_from_world(np.array([[1.0, -1.0, 0.5], [2.0, -2.0, 0.0]]), pose)
    np.testing.assert_allclose(p, [[1.0, 0.0, 0.5], [0.0, -1.0, 0.0]], atol=1e-12)
