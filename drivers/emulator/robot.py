"""True kinematics of the emulated robot and the odometry its firmware reports.

Poses are (x_m, y_m, theta_rad) in the world frame (REP-103: x forward, y left, CCW).
A motion increment is (dx_m, dy_m, dtheta_rad) in the robot frame at the start of the step.

Odometry error model (`RobotProfile.motion_noise`), per increment with travelled distance
d = |(dx, dy)| and turn |dθ|; errors are independent and zero-mean, in the start frame:

    σ_along² = trans_per_m² · d + floor_m²
    σ_side²  = slip_per_m² · d + floor_m²
    σ_θ²     = rot_per_rad² · |dθ| + rot_per_m² · d + floor_rad²

VARIANCE grows with the motion (a random walk), so the error after one metre has standard
deviation `trans_per_m` whatever the odometry rate; the floors apply to moving increments
only (a robot standing still does not slip).

Where the error goes depends on how the robot knows its motion (`Locomotion.kind`):
- legged, humanoid: odometry is interpreted from the walking COMMANDS. The firmware reports
  the commanded motion exactly; the body really moves by the command plus the error (legs
  slip). This is the AIBO's situation in the paper.
- wheeled: the body executes the command; the encoders report it plus the error.

`drivers.emulator.odometry_faults` can make the true error differ from this model (a scale
on the noise, drifting biases, slip bursts); they act on the same side as the model's error.

The body stays `body_radius_m` inside the world's floor rectangle: a step that would leave
it is clipped (the robot walks against the wall), while odometry keeps reporting the motion
it believes in, as real robots do.
"""

from __future__ import annotations

import math

import numpy as np

from agent.models.angles import wrap_angle
from agent.models.robot_profile import MotionNoise, RobotProfile
from agent.models.world import World
from agent.types import OdometrySample
from drivers.emulator.odometry_faults import LyingOdometry, OdometryFaults, scaled_noise

Pose = tuple[float, float, float]
Increment = tuple[float, float, float]

_REPORTS_COMMAND = {"legged": True, "humanoid": True, "wheeled": False}


def compose(pose: Pose, inc: Increment) -> Pose:
    """pose ⊕ inc: apply an increment given in the pose's own frame."""
    x, y, th = pose
    c, s = math.cos(th), math.sin(th)
    return (x + c * inc[0] - s * inc[1], y + s * inc[0] + c * inc[1], wrap_angle(th + inc[2]))


def between(a: Pose, b: Pose) -> Increment:
    """The increment from pose a to pose b in a's frame, so that compose(a, between(a, b)) == b."""
    c, s = math.cos(a[2]), math.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    return (c * dx + s * dy, -s * dx + c * dy, wrap_angle(b[2] - a[2]))


def commanded_increment(v_m_s: float, w_rad_s: float, dt_s: float) -> Increment:
    """Constant-velocity arc over dt_s, approximated by a chord at the mid-heading."""
    dth = w_rad_s * dt_s
    d = v_m_s * dt_s
    return (d * math.cos(dth / 2.0), d * math.sin(dth / 2.0), dth)


def increment_std(noise: MotionNoise, inc: Increment) -> tuple[float, float, float]:
    """(σ_along_m, σ_side_m, σ_θ_rad) of the odometry error of one increment (model above)."""
    d = math.hypot(inc[0], inc[1])
    turn = abs(inc[2])
    if d == 0.0 and turn == 0.0:
        return (0.0, 0.0, 0.0)
    return (
        math.sqrt(noise.trans_per_m ** 2 * d + noise.floor_m ** 2),
        math.sqrt(noise.slip_per_m ** 2 * d + noise.floor_m ** 2),
        math.sqrt(noise.rot_per_rad ** 2 * turn + noise.rot_per_m ** 2 * d + noise.floor_rad ** 2),
    )


def perturb(noise: MotionNoise, inc: Increment, rng: np.random.Generator) -> Increment:
    """inc plus one draw of the odometry error (along-track, sideways slip, heading)."""
    s_along, s_side, s_th = increment_std(noise, inc)
    e_along, e_side, e_th = rng.standard_normal(3) * (s_along, s_side, s_th)
    d = math.hypot(inc[0], inc[1])
    ux, uy = (inc[0] / d, inc[1] / d) if d > 0.0 else (1.0, 0.0)
    return (inc[0] + ux * e_along - uy * e_side, inc[1] + uy * e_along + ux * e_side, inc[2] + e_th)


class RobotBody:
    """The robot's true pose in a world and the odometric pose its firmware integrates.

    `step(v_m_s, w_rad_s, dt_s)` moves both; commands are clipped to the profile's speed
    limits. The odometry frame starts at (0, 0, 0) at boot; only its increments mean anything.
    `faults` make the error lie about the profile's model; their biases and slips draw from
    `fault_rng` (required when they are on), the model's error from `rng`.
    """

    def __init__(self, profile: RobotProfile, world: World, rng: np.random.Generator,
                 body_radius_m: float = 0.15, faults: OdometryFaults | None = None,
                 fault_rng: np.random.Generator | None = None):
        self.profile = profile
        self.world = world
        self.rng = rng
        self.body_radius_m = body_radius_m
        faults = faults or OdometryFaults()
        self.noise = scaled_noise(profile.motion_noise, faults.noise_scale)
        self.lies: LyingOdometry | None = None
        if faults.biased:
            if fault_rng is None:
                raise ValueError("odometry biases or slips need a fault_rng")
            self.lies = LyingOdometry(faults, fault_rng)
        self.true_pose: Pose = self._inside(world.start_pose)
        self.odom_pose: Pose = (0.0, 0.0, 0.0)
        self.reports_command = _REPORTS_COMMAND[profile.locomotion.kind]

    def step(self, v_m_s: float, w_rad_s: float, dt_s: float, stamp_us: int) -> OdometrySample:
        """Advance by dt_s under the command; returns the odometric pose at stamp_us."""
        loco = self.profile.locomotion
        v = min(max(v_m_s, -loco.max_speed_m_s), loco.max_speed_m_s)
        w = min(max(w_rad_s, -loco.max_turn_rad_s), loco.max_turn_rad_s)
        command = commanded_increment(v, w, dt_s)
        noisy = perturb(self.noise, command, self.rng)
        if self.lies is not None:
            noisy = self.lies.apply(noisy, dt_s)
        true_inc, reported_inc = (noisy, command) if self.reports_command else (command, noisy)
        self.true_pose = self._inside(compose(self.true_pose, true_inc))
        self.odom_pose = compose(self.odom_pose, reported_inc)
        return OdometrySample(stamp_us, *self.odom_pose)

    def _inside(self, pose: Pose) -> Pose:
        x_min, y_min, x_max, y_max = self.world.bounds_m
        r = min(self.body_radius_m, (x_max - x_min) / 2.0, (y_max - y_min) / 2.0)
        return (min(max(pose[0], x_min + r), x_max - r), min(max(pose[1], y_min + r), y_max - r),
                pose[2])
