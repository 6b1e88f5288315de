"""The odometry increment covariance: symmetric PSD, rotation-equivariant, proportional to motion."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.models.motion_model import increment_covariance
from agent.models.robot_profile import MotionNoise, load_robot_profile
from agent.types import OdometryDelta

NOISE = MotionNoise(trans_per_m=0.1, rot_per_rad=0.05, rot_per_m=0.02, slip_per_m=0.03,
                    floor_m=0.001, floor_rad=0.002)
moves = st.floats(-0.5, 0.5, allow_nan=False)


def delta(dx: float, dy: float, dth: float) -> OdometryDelta:
    return OdometryDelta(0, dx, dy, dth, 0.02)


@settings(max_examples=100, derandomize=True, deadline=None)
@given(dx=moves, dy=moves, dth=st.floats(-1.0, 1.0), phi=st.floats(-math.pi, math.pi))
def test_covariance_is_spd_and_rotates_with_the_direction_of_travel(dx, dy, dth, phi) -> None:
    Q = increment_covariance(delta(dx, dy, dth), NOISE)
    np.testing.assert_array_equal(Q, Q.T)
    moving = dx != 0.0 or dy != 0.0 or dth != 0.0
    assert np.linalg.eigvalsh(Q).min() >= (NOISE.floor_m**2 * (1 - 1e-9) if moving else 0.0)
    c, s = math.cos(phi), math.sin(phi)
    Qr = increment_covariance(delta(c * dx - s * dy, s * dx + c * dy, dth), NOISE)
    R = np.array([[c, -s], [s, c]])
    np.testing.assert_allclose(Qr[:2, :2], R @ Q[:2, :2] @ R.T, atol=1e-15)
    assert Qr[2, 2] == pytest.approx(Q[2, 2], rel=1e-12)


def test_variances_grow_with_motion_so_the_error_does_not_depend_on_the_rate() -> None:
    for d in (0.1, 0.2, 0.4):
        Q = increment_covariance(delta(d, 0.0, 0.3), NOISE)
        rot = NOISE.rot_per_rad**2 * 0.3 + NOISE.rot_per_m**2 * d
        expected = [NOISE.trans_per_m**2 * d, NOISE.slip_per_m**2 * d, rot]
        floors = [NOISE.floor_m**2, NOISE.floor_m**2, NOISE.floor_rad**2]
        np.testing.assert_allclose(np.diag(Q) - floors, expected, rtol=1e-12)
    # One metre in ten or in a hundred increments: the same variance once the floors are removed.
    for steps in (10, 100):
        Q = steps * increment_covariance(delta(1.0 / steps, 0.0, 0.0), NOISE)
        assert Q[0, 0] - steps * NOISE.floor_m**2 == pytest.approx(NOISE.trans_per_m**2, rel=1e-12)
    np.testing.assert_array_equal(increment_covariance(delta(0.0, 0.0, 0.0), NOISE), np.zeros((3, 3)))


def test_every_shipped_profile_has_a_usable_motion_noise() -> None:
    for name in ("aibo", "sdr4x", "rover", "mrclam"):
        noise = load_robot_profile(name).motion_noise
        Q = increment_covariance(delta(0.01, 0.0, 0.01), noise)
        assert np.linalg.eigvalsh(Q).min() > 0
