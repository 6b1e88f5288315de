"""What the pipeline lets in: physical bounds on every field of a measurement, and robot time.

Every message from the robot is checked here BEFORE it reaches the filter; what fails is dropped
and counted by reason (the pipeline's `dropped` counters), never raised.

- Landmark observations: an id (and class, where given) the link can carry (1–16 printable
  ASCII characters) whose code the palette allows (the class where given, else the id), a range
  in (0, `max_range_m`], a bearing in [−π, π], and a covariance that is valid
  (`agent.types.covariance_flaws`) with standard deviations between the configured floors and
  ceilings (a variance of 1e30 carries no information and breaks the map's arithmetic; one of
  1e-30 claims a precision no sensor has).
- Head states: finite angles within the profile's joint limits, widened by five times the
  profile's angle error.
- Odometry: finite, stamped after the previous sample and at most `max_time_jump_s` later, and
  no faster than `speed_margin` times the profile's speed and turn-rate limits.

Robot time (`OdometryClock`): the robot's clock is the stamp of its odometry. A sample that does
not continue the accepted stream is dropped, and the stream is NOT moved by it, so one outlier
(a stamp a year ahead, a reordered packet) costs only itself. A sample more than
`max_odometry_gap_s` after the previous one is not taken alone either: an outlier a few seconds
ahead that moved plausibly would otherwise hold the genuine stream back as "out of order" and
then pass it for a reboot. Such a gap is taken (same map session) once `new_clock_samples`
samples continue it. Only when `new_clock_samples` consecutive rejected samples agree among
themselves and do not continue the stream is the discontinuity real: a clock that went back (by
more than `max_odometry_gap_s`) is a firmware reboot, one that jumped forward beyond
`max_time_jump_s` (or an odometric pose that jumped) is a break in the robot's record; either way
the pipeline starts a new map session.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from agent.models.angles import wrap_angle
from agent.models.palette import Palette
from agent.models.robot_profile import HeadKinematics, Locomotion
from agent.types import HeadState, Observation, OdometrySample, is_covariance

#: Longest landmark id the link carries (ENV_LANDMARK_OBSERVATION.id_code).
MAX_ID_CHARS = 16
# Head angles may exceed the joint limits by this many standard deviations of their error.
_HEAD_LIMIT_SIGMAS = 5.0


@dataclass(frozen=True)
class IntakeParams:
    """The `intake:` section of configs/agent.yaml (bounds on what the robot sends).

    max_range_m: farthest plausible landmark range. min/max_range_sigma_m, min/max_bearing_sigma_deg:
    bounds of an observation's standard deviations. speed_margin: odometry may move this many times
    faster than the profile's limits. max_time_jump_s: largest forward step of robot time between
    two odometry samples. max_odometry_gap_s: longest step taken from one sample alone; a longer
    one (up to max_time_jump_s) is taken once the next samples continue it, and a sample less than
    this far behind the stream is merely out of order (never the start of a reboot).
    new_clock_samples: agreeing samples that confirm a discontinuity
    (reboot, time jump). finished_confirmations: consecutive "finished" exploration statuses
    needed, finished_hold_s: loop time they must stand uncontradicted (from the first of them;
    longer than the robot's status period, so that the next genuine status can contradict a
    stray one), and min_exploration_s: robot time the map must have been built for, before the
    exploration counts as finished.
    """

    max_range_m: float = 10.0
    min_range_sigma_m: float = 1e-3
    max_range_sigma_m: float = 5.0
    min_bearing_sigma_deg: float = 0.01
    max_bearing_sigma_deg: float = 90.0
    speed_margin: float = 3.0
    max_time_jump_s: float = 30.0
    max_odometry_gap_s: float = 0.5
    new_clock_samples: int = 3
    finished_confirmations: int = 2
    finished_hold_s: float = 2.0
    min_exploration_s: float = 10.0


def link_id_ok(code: str) -> bool:
    """An id the link can carry: 1–16 printable ASCII characters."""
    return 0 < len(code) <= MAX_ID_CHARS and code.isascii() and code.isprintable()


def observation_flaw(obs: Observation, params: IntakeParams, palette: Palette | None) -> str:
    """Why `obs` is refused ("" when it is acceptable): id, range, bearing or variance."""
    lid = obs.landmark_id
    shown = obs.class_id or lid  # the code the sender saw: an ambiguous observation's id is a label
    if not (isinstance(lid, str) and isinstance(shown, str) and link_id_ok(lid) and link_id_ok(shown)
            and (palette is None or palette.is_valid_id(shown))):
        return "observation_id"
    if not 0.0 < obs.range_m <= params.max_range_m:  # also False for NaN
        return "observation_range"
    if not abs(obs.bearing_rad) <= math.pi:
        return "observation_bearing"
    try:
        cov = np.asarray(obs.cov_rb, dtype=float)
    except (TypeError, ValueError):
        return "observation_variance"
    if not is_covariance(cov):
        return "observation_variance"
    r_lo, r_hi = params.min_range_sigma_m ** 2, params.max_range_sigma_m ** 2
    b_lo, b_hi = math.radians(params.min_bearing_sigma_deg) ** 2, math.radians(params.max_bearing_sigma_deg) ** 2
    if not (r_lo <= cov[0, 0] <= r_hi and b_lo <= cov[1, 1] <= b_hi):
        return "observation_variance"
    return ""


def head_flaw(head: HeadState, kinematics: HeadKinematics) -> str:
    """Why a head state is refused ("" when its angles are finite and within the joint limits)."""
    margin = _HEAD_LIMIT_SIGMAS * kinematics.angle_sigma_rad
    (pan_lo, pan_hi), (tilt_lo, tilt_hi) = kinematics.pan_limits_rad, kinematics.tilt_limits_rad
    if pan_lo - margin <= head.pan_rad <= pan_hi + margin and tilt_lo - margin <= head.tilt_rad <= tilt_hi + margin:
        return ""
    return "head_angles"


Verdict = Literal["accept", "out_of_order", "time_ahead", "gap_unconfirmed", "too_fast", "not_finite",
                  "reboot", "time_jump", "odometry_jump"]
#: Verdicts that start a new map session (the samples that confirmed it begin the new stream).
DISCONTINUITIES = ("reboot", "time_jump", "odometry_jump")


class OdometryClock:
    """Accepts odometry that continues the robot's stream; confirms discontinuities (module docstring)."""

    def __init__(self, params: IntakeParams, locomotion: Locomotion):
        self.params = params
        self.locomotion = locomotion
        self.last: OdometrySample | None = None
        self._candidates: list[OdometrySample] = []

    def reset(self) -> None:
        """Forget the stream: the next finite sample is accepted as its start."""
        self.last = None
        self._candidates.clear()

    def check(self, sample: OdometrySample) -> tuple[Verdict, list[OdometrySample]]:
        """The verdict on one sample and, for a discontinuity, the samples that begin the new stream."""
        if not all(math.isfinite(v) for v in (sample.x_m, sample.y_m, sample.theta_rad)):
            return "not_finite", []
        last = self.last
        gap_us = self.params.max_odometry_gap_s * 1e6
        if last is None or (self._follows(last, sample) and sample.stamp_us - last.stamp_us <= gap_us):
            self.last = sample
            self._candidates.clear()
            return "accept", [sample]
        if last.stamp_us - gap_us < sample.stamp_us <= last.stamp_us:
            return "out_of_order", []
        if self._candidates and self._follows(self._candidates[-1], sample):
            self._candidates.append(sample)
        else:
            self._candidates = [sample]
        if len(self._candidates) >= self.params.new_clock_samples:
            began, self._candidates = self._candidates, []
            self.last = began[-1]
            if self._follows(last, began[0]):  # a longer gap that the samples after it continue
                return "accept", began
            if began[0].stamp_us <= last.stamp_us:
                return "reboot", began
            if began[0].stamp_us - last.stamp_us > self.params.max_time_jump_s * 1e6:
                return "time_jump", began
            return "odometry_jump", began
        if sample.stamp_us <= last.stamp_us:
            return "out_of_order", []
        if sample.stamp_us - last.stamp_us > self.params.max_time_jump_s * 1e6:
            return "time_ahead", []
        if self._follows(last, sample):
            return "gap_unconfirmed", []
        return "too_fast", []

    def _follows(self, a: OdometrySample, b: OdometrySample) -> bool:
        """b continues a: later, within the time-jump limit, and within the motion limits."""
        dt_s = (b.stamp_us - a.stamp_us) * 1e-6
        if not 0.0 < dt_s <= self.params.max_time_jump_s:
            return False
        margin, loco = self.params.speed_margin, self.locomotion
        moved_m = math.hypot(b.x_m - a.x_m, b.y_m - a.y_m)
        turned_rad = abs(wrap_angle(b.theta_rad - a.theta_rad))
        return moved_m <= margin * loco.max_speed_m_s * dt_s and turned_rad <= margin * loco.max_turn_rad_s * dt_s
