"""Typed messages that cross module boundaries (frozen, with units in names), and the one rule of
a valid 2×2 covariance that observations and maps carry (`covariance_flaws`).

Frames follow ROS REP-103: x forward, y left, angles counter-clockwise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

EnvState = Literal["undefined", "unknown", "identified"]

#: Why a 2×2 covariance is refused, indexed by the code `covariance_flaws` gives (0: valid).
COVARIANCE_FLAWS = ("", "is not finite", "is not symmetric", "is not positive definite")
# Asymmetry allowed, relative to the largest entry (at least 1): round-off of a symmetric product.
_SYMMETRY_TOL = 1e-9


def covariance_flaws(covs: ArrayLike) -> NDArray[np.int8]:
    """The one rule of a valid 2×2 covariance, for a stack of shape (..., 2, 2).

    Per matrix: 0 when it is finite, symmetric and positive definite, else the index in
    COVARIANCE_FLAWS of its first flaw. Shape (...); a single matrix gives a 0-d array.
    """
    c = np.asarray(covs, dtype=np.float64)
    finite = np.asarray(np.isfinite(c).all(axis=(-2, -1)))
    # Non-finite entries zeroed and the rest scaled to at most 1: no test below warns or overflows.
    c = np.where(finite[..., None, None], c, 0.0)
    u = c / np.maximum(1.0, np.abs(c).max(axis=(-2, -1)))[..., None, None]
    symmetric = np.abs(u[..., 0, 1] - u[..., 1, 0]) <= _SYMMETRY_TOL
    definite = (u[..., 0, 0] > 0) & (u[..., 0, 0] * u[..., 1, 1] - u[..., 0, 1] * u[..., 1, 0] > 0)
    return np.where(finite, np.where(symmetric, np.where(definite, 0, 3), 2), 1).astype(np.int8)


def is_covariance(cov: ArrayLike) -> bool:
    """True for one valid 2×2 covariance (the rule of `covariance_flaws`).

    The rule is evaluated on four Python floats, the same operations in the same order as the
    array form: it runs once per observation, where a dozen numpy calls on a 2×2 cost more
    than the filter update that follows."""
    c = np.asarray(cov)
    if c.shape != (2, 2):
        return False
    entries: list[list[float]] = c.astype(np.float64, copy=False).tolist()
    (a, b), (d, e) = entries
    return is_covariance_entries(a, b, d, e)


def is_covariance_entries(a: float, b: float, d: float, e: float) -> bool:
    """`is_covariance` of [[a, b], [d, e]] given as four Python floats: for a caller that holds
    them already (the per-observation check of the stochastic map), without the array calls."""
    if not (math.isfinite(a) and math.isfinite(b) and math.isfinite(d) and math.isfinite(e)):
        return False
    scale = max(1.0, abs(a), abs(b), abs(d), abs(e))
    a, b, d, e = a / scale, b / scale, d / scale, e / scale
    return abs(b - d) <= _SYMMETRY_TOL and a > 0 and a * e - b * d > 0


@dataclass(frozen=True)
class Observation:
    """One landmark seen from the robot, in the robot's 2-D frame.

    `cov_rb` is the 2×2 covariance of (range_m, bearing_rad) in (m², m·rad, rad²).
    `box_px` is (x, y, width, height) in the frame, when the observation came from an image.
    `class_id` non-empty: the sender saw a landmark of that class but cannot tell the instances
    of its class apart (look-alike landmarks), so `landmark_id` is only its label (e.g.
    `<class>#?`) and the map associates the observation (agent/method/association.py); "" (every
    detector that reports unique ids): `landmark_id` names the landmark, and is its class.
    `facing_rad` is the direction the landmark's face points relative to the line of sight: 0
    when it faces the robot squarely, CCW positive (in the robot frame the face points at
    bearing_rad + π + facing_rad); its variance is `facing_var_rad2` (rad²); both NaN where the
    facing was not measured.
    """

    landmark_id: str
    range_m: float
    bearing_rad: float
    cov_rb: np.ndarray
    stamp_us: int
    box_px: tuple[int, int, int, int] | None = None
    class_id: str = ""
    facing_rad: float = math.nan
    facing_var_rad2: float = math.nan


@dataclass(frozen=True)
class OdometryDelta:
    """Relative motion since the previous odometry sample, in the previous robot frame.

    dx_m forward, dy_m left, dtheta_rad counter-clockwise; `stamp_us` is the end of the
    interval and `dt_s` its length.
    """

    stamp_us: int
    dx_m: float
    dy_m: float
    dtheta_rad: float
    dt_s: float


@dataclass(frozen=True)
class MatchScore:
    """How one stored map fits the current map (one row of the ranking).

    exact: False where the map was screened out (it cannot be among the best two) and `score`
    is a lower bound of its error, `residual_m` taken at the closed-form alignment.
    outliers: ids of current-map landmarks more likely changed than agreeing with this stored map.
    log_lr: log-likelihood ratio of this map against a new place (agent/method/evidence.py; −inf
    where not judged); log_lr_twin: the same for a twin room laid out like it; posterior: its
    posterior probability of being the place visited.
    """

    env_id: int
    env_name: str
    score: float
    residual_m: float
    n_matched: int
    exact: bool = True
    outliers: tuple[str, ...] = ()
    log_lr: float = float("-inf")
    log_lr_twin: float = float("-inf")
    posterior: float = 0.0


@dataclass(frozen=True)
class EnvEstimate:
    """The answer of environment identification.

    state: `undefined` (too few associated landmarks in every stored map, or the database is
    empty), `unknown` (no stored map is likely enough) or `identified`.
    confidence: the probability that the answer is right (agent/method/identify.py): for
    `identified` the posterior of the environment named, for `unknown` that of a new place, 0
    for `undefined` (no answer yet). p_new: the posterior that the place is not in the database.
    score / second_score: the matching error of the best and second-best stored map
    (`inf` where there is none). `reason` says in a word why the state was chosen.
    changed_landmarks: ids of the landmarks in which the identified environment differs from its
    stored map, so that a user can decide to update it (`envid db update`): pairs that disagree
    and were left out of the score (moved, or exchanged with another); landmarks of the stored
    map missing from the current map belong here too once they are scored. Empty unless
    `identified`.
    map_time_us: the robot time (µs) of the map this answers, set by the runtime when it hands the
    map to identification (agent/runtime/identifier.py); None for a map without robot time (a map
    file identified offline, or no odometry yet).
    """

    state: EnvState
    env_id: int | None
    env_name: str | None
    confidence: float
    score: float
    second_env_id: int | None
    second_env_name: str | None
    second_score: float
    n_matched: int
    n_landmarks: int
    reason: str
    ranking: tuple[MatchScore, ...] = field(default=())
    p_new: float = 1.0
    changed_landmarks: tuple[str, ...] = ()
    map_time_us: int | None = None

    @property
    def changed(self) -> bool:
        """True when the identified environment fits its stored map except for some landmarks."""
        return bool(self.changed_landmarks)


@dataclass(frozen=True)
class OdometrySample:
    """The robot's odometric pose as its firmware integrates it (odometry frame, drifts).

    The agent differences consecutive samples into OdometryDelta; only increments are trusted.
    """

    stamp_us: int
    x_m: float
    y_m: float
    theta_rad: float


@dataclass(frozen=True)
class HeadState:
    """Head joint angles at `stamp_us`: pan CCW about +z, tilt positive looking down (rad)."""

    stamp_us: int
    pan_rad: float
    tilt_rad: float


@dataclass(frozen=True, eq=False)
class CameraFrame:
    """One camera frame: `image` (H, W, 3) uint8 BGR, or still-encoded bytes in `encoded`.

    `stamp_us` is the source's capture time, else the arrival time.
    """

    stamp_us: int
    image: np.ndarray | None = None
    encoded: bytes | None = None
    source: str = ""


@dataclass(frozen=True)
class ExplorationStatus:
    """The exploration controller's state (paper Fig. 1: the "finished" signal)."""

    stamp_us: int
    finished: bool
    landmarks_seen: int = 0


@dataclass
class LinkCounters:
    """What a link's codec saw. bad_crc counts candidate frames that failed the checksum or framing.

    Per sender, seq_gaps counts sequence numbers never received (a late frame takes its gap
    back and counts as seq_reordered; a number received twice counts as seq_duplicates).
    foreign_messages: valid frames from another system id, or echoes of the link's own id,
    dropped. ignored_heartbeats: heartbeats that do not keep the peer alive (not the peer's
    system and component id).
    """

    messages_in: int = 0
    messages_out: int = 0
    bad_crc: int = 0
    unknown_ids: int = 0
    seq_gaps: int = 0
    rejected_signature: int = 0
    malformed: int = 0
    seq_duplicates: int = 0
    seq_reordered: int = 0
    foreign_messages: int = 0
    ignored_heartbeats: int = 0


@dataclass
class LinkHealth(LinkCounters):
    """A snapshot of a link to the robot: the codec's counters, peer state and reconnections.

    transport_losses: how often the transport broke (EOF, hang-up, read or write error).
    peer_power_offs: how often the peer said it powers off (its last HEARTBEAT, MAV_STATE_POWEROFF).
    """

    peer_alive: bool = False
    reconnects: int = 0
    transport_losses: int = 0
    peer_power_offs: int = 0
