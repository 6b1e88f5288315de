"""The head's pan/tilt scanning pattern.

Pan sweeps a triangle wave over the profile's pan range at a constant joint speed, so the
camera keeps looking around while the body moves; tilt is held at the angle that centres a
landmark of the world's mean mounting height at a nominal viewing range. Angles follow
`HeadKinematics`: pan CCW about +z, tilt positive looking down, radians.
"""

from __future__ import annotations

import math

import numpy as np

from agent.models.robot_profile import HeadKinematics
from agent.types import HeadState


def look_tilt_rad(head: HeadKinematics, target_height_m: float, range_m: float) -> float:
    """Tilt (down positive) that points the optical axis at target_height_m, range_m ahead,
    clipped to the tilt limits."""
    camera_height_m = head.neck_height_m + head.camera_offset_m[2]
    tilt = math.atan2(camera_height_m - target_height_m, range_m)
    return float(np.clip(tilt, *head.tilt_limits_rad))


class HeadScanner:
    """Deterministic scan: `state(stamp_us)` gives the joint angles at that time.

    The sweep starts at the centre of the pan range heading to its upper limit;
    pan_speed_rad_s is the joint speed, tilt_rad the fixed tilt.
    """

    def __init__(self, head: HeadKinematics, tilt_rad: float, pan_speed_rad_s: float = 0.8):
        self.pan_min_rad, self.pan_max_rad = head.pan_limits_rad
        self.tilt_rad = float(np.clip(tilt_rad, *head.tilt_limits_rad))
        self.pan_speed_rad_s = pan_speed_rad_s

    def state(self, stamp_us: int) -> HeadState:
        span = self.pan_max_rad - self.pan_min_rad
        if span <= 0.0 or self.pan_speed_rad_s <= 0.0:
            return HeadState(stamp_us, self.pan_min_rad, self.tilt_rad)
        # Phase along a 2·span round trip, starting mid-range moving up.
        phase = (stamp_us / 1e6 * self.pan_speed_rad_s + span / 2.0) % (2.0 * span)
        offset = phase if phase <= span else 2.0 * span - phase
        return HeadState(stamp_us, self.pan_min_rad + offset, self.tilt_rad)
