"""The stochastic map (Smith, Self & Cheeseman): one Gaussian over the robot pose and all landmarks.

State x = [x_m, y_m, θ_rad, l1x_m, l1y_m, l2x_m, ...] (N = 3 + 2n), full covariance P (N, N),
map frame = the robot's pose when the map was started. Landmarks are keyed by id. A landmark
whose facing was observed also has its φ_rad in the state (see "Facings" below), appended where
it first came, so N = 3 + 2n + (landmarks with a facing).

Costs: predict touches the 3×3 robot block and the 3×2n robot–landmark rows, O(n); the update
of one observed landmark uses the sparse measurement Jacobian (robot and that landmark's columns
only), so it costs O(n²) — no dense (N, N) Jacobian product anywhere. P lives in a preallocated
buffer that doubles when full, so steps do not reallocate the state. At small n a step's cost is
per-call overhead rather than arithmetic, so everything of fixed size (the pose block, S, the
iterations on the measured states) runs on Python floats; the numpy calls left (about 25 per
predict and update) each move whole rows of P or read and write a few entries at once.

Update: iterated EKF (Bell & Cathey's Gauss–Newton form), re-linearising the range-bearing
measurement around the updated estimate up to `relinearisations` times (the paper used an iterated
filter; 0 gives the plain EKF), and no more once a step was linear enough that the next
linearisation could move the estimate by only `relinearisation_tolerance` of a σ (the usual
stopping rule of Gauss–Newton iterations: a known landmark's small step is final at once).

Staying consistent when the odometry is worse than its model. The robot profile's random walk
does not describe real odometry: its error is larger than modelled on one robot, correlated in
time (a scale error, a heading-rate bias, slip) on another. An overconfident filter then refuses
the very observations that would correct it, and its map's covariances are too small for the
matching that follows. Two mechanisms, both driven by the innovations and neither by a number
chosen for one dataset:
- Online noise adaptation (agent/method/consistency.py): the process noise Q of every prediction
  is scaled by λ_Q and the sighting noise (each observation's covariance, the coloured error's
  variance) by λ_R, both estimated by maximum likelihood from the innovations, each from the
  part of S it acts on now: the process noise added since the pose was last seen (`_fresh`,
  carried through the motion and shrunk by each sighting's gain as P_rr is) and the sighting
  noise new to that sighting. It follows a noise level 0.5×–4× the profile's and the mean
  effect of correlated errors, and publishes the consistency monitor (windowed NIS, its band,
  the gated share, both scales).
- Inflate before rejecting: an innovation beyond the χ² gate (2 dof) first asks how much more
  uncertain the robot's pose must be for it to pass — the β ≥ 0 with νᵀ(S + β H_r P_rr H_rᵀ)⁻¹ν =
  gate, a quadratic in β. If β ≤ `max_inflation` the pose block is inflated, P_rr ← (1 + β) P_rr
  (extra process noise β P_rr just before this measurement, so P stays positive semi-definite),
  and the observation is applied: a drift that built up since the last sighting is absorbed
  where it shows, as robust filters do with a pose error the model missed (cf. the fading-memory
  filter, Sorenson & Sacks 1971, applied here to the pose block only, so the map is not
  forgotten). The error came some time since the pose was last tied to a landmark mapped before,
  and the landmarks first seen in between inherited the part that came before them (a slip
  before a landmark's first sighting puts it off by as much, and no later sighting says so):
  each takes the share of the pose's inflation that had accrued, as the modelled noise accrues,
  when it was added (`_inflate_recent`). Beyond `max_inflation`, no plausible pose error explains
  the observation: it is rejected and counted per landmark. State augmentation with an odometry
  scale and a heading-rate bias was the alternative; it models only the error shapes it names
  and changes the state layout, while the two mechanisms above keep the state (3 + 2n) and the
  O(n²) update.

Coloured sighting error. A real sensor's error of one landmark is not independent from one
sighting to the next: the MRCLAM camera's range error, seen from a robot standing still, keeps a
correlation of 0.99 whatever the time between sightings, and decorrelates only as the viewpoint
changes (agent/offline/sighting_fit.py). A filter that takes such sightings as independent soaks
the slowly varying error into the landmark, its innovations then show only the white part while
S holds all of R (NIS far below its band), and its landmark covariances are too small. Given a
`ColouredSightingError`, each landmark carries its error c = (relative range error, bearing
error) in the state — state augmentation with a first-order Gauss–Markov process (Bryson &
Johansen, IEEE TAC 1965; Gelb, "Applied Optimal Estimation", 1974, §3.8), the measurement being
(r (1 + c_rel), bearing + c_b) plus the white cov_rb. The process runs over the viewpoint, not
time: between two sightings c ← Φ c + w, Φ = exp(−d / L), d how far the landmark moved in the
robot's frame; it is propagated lazily when its landmark is seen (exact: nothing else depends on
it), so predict stays O(n) and the update O(n²), with 4 states per landmark instead of 2.
Measurement differencing (Bryson & Henrikson 1968) avoids the extra states but needs the previous
sighting's linearisation kept per landmark; thinning the sightings until they decorrelate would
drop ~95 % of them at L ≈ 1 m. Without a coloured model the state and every number are as before.

Ambiguous observations (Observation.class_id non-empty: the sender saw a landmark of that class
but cannot tell which). `update` decides for the frame's ambiguous observations together which
mapped landmark of their class each one is, or that it is a new one (agent/method/association.py:
gated nearest neighbour where that is unambiguous, JCBB over the frame where it is not, within
`association_node_budget` hypotheses), at the state before any of them is applied; then applies
them one after another as observations of the landmarks chosen, and adds the new ones as
`<class>#<k>` (k = 1, 2, ... per class in creation order), whose class the exported map carries.
The prediction of a landmark with a coloured error uses that error as last propagated.
Observations with class_id "" are applied exactly as before, first and in their order.

Facings. The paper's maps hold a pose per landmark, an error ellipse and an error cone for its
orientation. A sighting may carry the facing f of the landmark's face relative to the line of
sight (agent.types.Observation; 0 when it faces the robot squarely); the landmark's state becomes
(x, y, φ), φ the direction its face points in the map frame, the first time one does: φ is
augmented from the state's own line of sight, φ = α + π + f with α = atan2(ly − py, lx − px), and
its cross-covariances (as Smith, Self & Cheeseman add a landmark; `_add_facing`). The measurement
is h = wrap(φ − (θ + bearing + π)) = wrap(φ − α − π): the robot's heading cancels. It is applied
after the same sighting's range and bearing as a scalar iterated update (`_update_facing`): the
facing's noise is independent of theirs, and processing independent parts of a measurement one
after another is the joint update (exactly for a linear model; Bar-Shalom, Li & Kirubarajan,
"Estimation with Applications to Tracking and Navigation", 2001, §3.4), so the range-bearing
update, its gate, the inflation, the monitor (which reads the range-bearing innovations only) and
the coloured error stay as they were, and a rank-1 step keeps the update O(n²). Its gate is the
χ²(1) quantile at `gate_probability`, tested at the state before the sighting: beyond it the whole
sighting is refused — it is not the face mapped — and counted; `back_facing` counts those whose
mapped face points away from the robot (|view angle| > 90°): no camera sees a face from behind,
so what it saw is the back of the landmark or another one (a flat face seen from behind looks
like a landmark on the opposite wall). Landmarks never seen with a facing keep 2 (or 4) states,
and a run without facings gives the same numbers as before facings existed, bit for bit.
"""

from __future__ import annotations

import dataclasses
import math
import statistics
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np

from agent.method.association import NEW, UNPAIRED, AssociationCounters, associate, inverse_cholesky2
from agent.method.consistency import Consistency, NoiseAdaptation
from agent.models.angles import wrap_angle
from agent.models.landmark_map import LandmarkMap
from agent.models.motion_model import increment_variances
from agent.models.robot_profile import MotionNoise
from agent.types import Observation, OdometryDelta, is_covariance_entries

# Smallest eigenvalue (m²) of an exported landmark covariance: round-off in long runs can make
# a marginal slightly indefinite; LandmarkMap requires positive definite.
_MIN_EIG_M2 = 1e-10
# Smallest exported facing variance (rad²), for the same reason (LandmarkMap requires it positive).
_MIN_VAR_RAD2 = 1e-12
# Plausibility limits: an odometry increment (m or rad) or a range (m) beyond these is garbage,
# counted as invalid, never applied (squares of absurd values overflow the covariance).
_MAX_STEP = 100.0
_MAX_RANGE_M = 1000.0
# Below this range (m) an observation of a known landmark is refused: its Jacobian is singular.
_MIN_RANGE_M = 1e-6
_MIN_RANGE_M2 = _MIN_RANGE_M**2  # its square (m²): the guards compare squared ranges, at every linearisation
# Elements of one block of the rank-2 covariance update (32768 doubles = 256 KiB, a typical L2).
_BLOCK_ELEMENTS = 32768


@dataclass(frozen=True)
class MappingParams:
    """Parameters of the stochastic map (`mapping:` section of configs/agent.yaml).

    relinearisations: extra iterated-EKF linearisations per observation (0 = plain EKF), at most.
    relinearisation_tolerance: the iterations stop early where the measurement is that linear over
    the step just taken: its second-order change, whitened by S, at most this many standard
    deviations (the next linearisation would move the estimate by no more). 0.01, the default, is
    far below what the consistency monitor can see; 0 always iterates `relinearisations` times.
    gate_probability: probability mass of the χ² (2 dof) innovation gate; larger accepts more.
    initial_landmarks: landmark capacity of the first covariance buffer (it doubles when full).
    nis_window: innovations in the consistency monitor's window.
    adapt_noise: scale the process and sighting noise online to keep the NIS consistent (False:
    monitor only).
    noise_scale_limits: (λ_min, λ_max) of that scale of the variances. λ_max = 16 covers an
    odometry σ up to 4× the profile's; λ_min = 0.5 lets it fall less far, because a Q too large
    costs a little precision and one too small costs consistency (in simulation a floor of 0.25
    let the noise of the estimate make a right model overconfident at times).
    max_inflation: largest β of the inflate-before-reject update (P_rr ← (1 + β) P_rr); 15 lets
    the pose σ grow 4× at one observation, as large as the adaptation's range; 0 turns it off.
    inflate_recent: an inflation of the pose also inflates the landmarks mapped since the pose was
    last tied to an older one, each by the share of the pose error that may have come before it
    (`_inflate_recent`); False inflates the pose alone (the filter before that).
    sighting_scale_limits: (λ_min, λ_max) of the scale of the sighting noise (each observation's
    cov_rb and the coloured error's variance); (1, 1), the default, keeps the sensor model as
    given. E.g. (0.25, 4) lets its σ be half to twice the model's: on the MRCLAM runs that brings
    the mean NIS nearer 2, but in the emulator, whose sighting noise is exactly the stated one,
    the scale ran to its floor (the innovations' shortfall there lies elsewhere) and shrank the
    landmarks' covariances that identification relies on, so it is off unless a site asks.
    association_node_budget: most hypotheses the joint compatibility search (JCBB) examines for
    one frame of ambiguous observations before the best found so far is taken. A hypothesis costs
    about 20 µs (17–23 µs measured on frames of 8 observations among 10 landmarks of one class),
    so 1000 bound a frame's search near 20 ms, within one period of the loop's 30 Hz; the
    `association_ms` frame (6 observations, 2 classes, 30 landmarks, a 10° heading error) needs 7.
    adaptation_window: innovations the noise adaptation's estimate of the scales remembers
    (agent/method/consistency.py); 0, the default, is the monitor's `nis_window`.
    """

    relinearisations: int = 1
    gate_probability: float = 0.999
    initial_landmarks: int = 16
    nis_window: int = 100
    adapt_noise: bool = True
    noise_scale_limits: tuple[float, float] = (0.5, 16.0)
    max_inflation: float = 15.0
    sighting_scale_limits: tuple[float, float] = (1.0, 1.0)
    association_node_budget: int = 1000
    adaptation_window: int = 0
    relinearisation_tolerance: float = 0.01
    inflate_recent: bool = True

    @property
    def gate_chi2(self) -> float:
        """Gate threshold on the squared Mahalanobis innovation: the χ²(2) quantile, −2 ln(1 − p)."""
        return -2.0 * math.log1p(-self.gate_probability)

    @property
    def facing_gate_chi2(self) -> float:
        """Gate threshold on a facing's squared Mahalanobis innovation (1 dof): the χ²(1) quantile at
        the same probability, the square of the standard normal's (1 + p) / 2 quantile."""
        return statistics.NormalDist().inv_cdf(0.5 + 0.5 * self.gate_probability) ** 2


@dataclass(frozen=True)
class ColouredSightingError:
    """The slowly varying part of a sensor's sighting error: a first-order Gauss–Markov process
    per landmark over the viewpoint (module docstring), on top of the white noise each
    Observation's cov_rb gives.

    range_rel: stationary σ of the relative range error (dimensionless: 0.04 = 4 % of the range);
    bearing_rad: stationary σ of the bearing error; range_length_m, bearing_length_m: correlation
    lengths L of each, the correlation of one landmark's error between two sightings being
    exp(−d / L), d (m) how far the landmark moved in the robot's frame between them.
    """

    range_rel: float
    bearing_rad: float
    range_length_m: float
    bearing_length_m: float

    def __post_init__(self) -> None:
        if not (self.range_rel >= 0.0 and self.bearing_rad >= 0.0 and self.range_rel + self.bearing_rad > 0.0):
            raise ValueError("coloured sighting error: σ must be >= 0 and not both zero")
        if not all(0.0 < length < math.inf for length in self.lengths_m):
            raise ValueError("coloured sighting error: correlation lengths must be > 0 and finite")

    @property
    def lengths_m(self) -> np.ndarray:
        """(L_range, L_bearing) in m, (2,)."""
        return np.array([self.range_length_m, self.bearing_length_m])

    @property
    def cov(self) -> np.ndarray:
        """Stationary covariance (2, 2) of (relative range error, bearing error_rad)."""
        return np.diag([self.range_rel**2, self.bearing_rad**2])


@dataclass(frozen=True)
class MapHealth:
    """Figures that tell whether the filter is healthy.

    updates: observations applied to known landmarks; rejected: observations the gate refused;
    invalid: observations with non-finite or impossible values (never applied);
    rejection_rate: rejected / (updates + rejected); inflated: updates applied after inflating the
    pose covariance; back_facing: the rejected whose facing was beyond its gate with the mapped face
    turned away from the robot (seen from behind: not the face mapped); facing_updates: observed
    facings applied to a mapped facing (the rest of `updates` had none, or added one); rejected_by_landmark: id →
    count; consistency: the NIS monitor
    (agent/method/consistency.Consistency); association: what the association of ambiguous
    observations decided (agent/method/association.AssociationCounters, by name).
    """

    landmarks: int
    updates: int
    rejected: int
    invalid: int
    rejection_rate: float
    inflated: int
    consistency: Consistency
    rejected_by_landmark: Mapping[str, int] = field(default_factory=dict)
    association: Mapping[str, int] = field(default_factory=dict)
    back_facing: int = 0
    facing_updates: int = 0

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return {"landmarks": self.landmarks, "updates": self.updates, "rejected": self.rejected,
                "invalid": self.invalid, "rejection_rate": self.rejection_rate, "inflated": self.inflated,
                "consistency": self.consistency.as_dict(), "rejected_by_landmark": dict(self.rejected_by_landmark),
                "association": dict(self.association), "back_facing": self.back_facing,
                "facing_updates": self.facing_updates}


@dataclass(frozen=True)
class LandmarkExport:
    """A stochastic map's landmarks as copied out of its state (`StochasticMap.landmark_export`):
    ids, means (n, 2) m, marginal covariances (n, 2, 2) m² as the filter holds them, classes
    (empty: the ids), and facing (n,) rad with its variance (n,) rad², NaN where none was
    observed (None: no landmark has one)."""

    ids: tuple[str, ...]
    means_m: np.ndarray
    covs_m2: np.ndarray
    classes: tuple[str, ...]
    facing_rad: np.ndarray | None = None
    facing_var_rad2: np.ndarray | None = None

    def landmark_map(self, name: str = "", metadata: Mapping[str, Any] | None = None) -> LandmarkMap:
        """The LandmarkMap of these landmarks: covariances made positive definite (round-off in long
        runs can leave a marginal slightly indefinite), facings wrapped and their variances positive."""
        covs = self.covs_m2
        if len(self.ids):
            w, V = np.linalg.eigh(covs)
            if w.min() < _MIN_EIG_M2:
                w = np.maximum(w, _MIN_EIG_M2)
                covs = np.einsum("nij,nj,nkj->nik", V, w, V)
                covs = 0.5 * (covs + covs.transpose(0, 2, 1))
        if self.facing_rad is None or self.facing_var_rad2 is None:
            return LandmarkMap(self.ids, self.means_m, covs, name, metadata or {}, self.classes)
        facing = wrap_angle(self.facing_rad)  # NaN stays NaN in both
        facing_var = np.maximum(self.facing_var_rad2, _MIN_VAR_RAD2)
        return LandmarkMap(self.ids, self.means_m, covs, name, metadata or {}, self.classes, facing, facing_var)


class StochasticMap:
    """EKF SLAM over a 2-D robot pose and point landmarks observed by range and bearing."""

    def __init__(self, motion_noise: MotionNoise, params: MappingParams | None = None,
                 coloured: ColouredSightingError | None = None):
        """coloured: the sensor's correlated sighting error, estimated in the state (module
        docstring); None when the sightings' errors are white (then each landmark is 2 states)."""
        self.motion_noise = motion_noise
        self.params = params or MappingParams()
        self.coloured = coloured
        # States per landmark: its position, and with a coloured error also that error's (rel, rad).
        self._stride = 2 if coloured is None else 4
        self.reset()

    @property
    def params(self) -> MappingParams:
        return self._params

    @params.setter
    def params(self, params: MappingParams) -> None:
        """New parameters apply from the next step (a running agent's reloaded configuration); the
        gates derived from them are computed here, once, not at every observation. New monitor or
        adaptation settings (window, memory, limits, the NIS cap at the gate) start the monitor
        and the noise scales afresh: an estimate made under the old settings does not carry over."""
        old = getattr(self, "_params", None)
        self._params = params
        self._gate_chi2 = params.gate_chi2
        self._facing_gate_chi2 = params.facing_gate_chi2
        if old is not None and _monitor_settings(old) != _monitor_settings(params):
            self._monitor = _new_monitor(params)

    # -- state -----------------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget every landmark; the robot is at the origin, known exactly (the map frame)."""
        cap = 3 + self._stride * self.params.initial_landmarks
        self._x = np.zeros(cap)
        # P is kept contiguous as an (N, N) view of a flat buffer: in-place O(N²) updates on a
        # contiguous block run about twice as fast as on a strided window of a larger matrix.
        # Adding a landmark re-lays P into the spare buffer (ping-pong), so nothing is allocated per
        # step and each buffer doubles when full (amortised O(1) growth per landmark).
        self._buf = np.zeros(cap * cap)
        self._spare = np.zeros(cap * cap)
        self._n = 3
        self._Pv = self._buf[:9].reshape(3, 3)
        self._pose_flat = _pose_block_flat(3)
        self._motion_rows = np.eye(2, 3)  # F's rows 0, 1 (predict writes their heading column)
        # (C⁻¹ H_y; g H_y) of an update over y, (3, k − 2), written through its flat buffer
        self._gain_flat = np.empty(3 * (self._stride + 1))
        self._gain_matrix = self._gain_flat.reshape(3, self._stride + 1)
        self._slots: dict[str, int] = {}
        # id → class of the landmarks made from ambiguous observations (any other's class is its id)
        self._class_of: dict[str, str] = {}
        self._instances: dict[str, int] = {}  # class → the k of its newest instance `<class>#<k>`
        self._association = AssociationCounters()
        # slot → the landmark's position (2,) in the robot frame when its coloured error was last propagated
        self._viewpoint: dict[int, np.ndarray] = {}
        # slot → the indices (3 + stride,) of the states a sighting of the landmark measures: the pose's
        # and the landmark's (`_update_known` reads P's rows by them; an index array made once, as
        # converting the list at each sighting costs more than the rows' copy)
        self._measured: dict[int, np.ndarray] = {}
        # slot → the state index of the landmark's facing φ, for the landmarks whose facing was observed
        self._facing: dict[int, int] = {}
        self._back_facing = 0
        self._facing_updates = 0
        self._updates = 0
        self._invalid = 0
        self._inflated = 0
        self._rejected: dict[str, int] = {}
        self._monitor = _new_monitor(self.params)
        # The process noise added to the pose since the sightings last saw it, (p00, p01, p02, p11,
        # p12, p22): the part of the next innovation's S that the process-noise scale acts on now.
        self._fresh = (0.0,) * 6
        # The process noise added since the pose was last tied to a landmark mapped before the recent
        # ones (as _fresh, but summed, not carried), and each recent landmark's slot → that sum when
        # it was added (`_inflate_recent`).
        self._noise_since_tie = (0.0,) * 6
        self._recent: dict[int, tuple[float, ...]] = {}

    @property
    def x(self) -> np.ndarray:
        """State mean (N,), a read-only view."""
        v = self._x[: self._n]
        v.flags.writeable = False
        return v

    @property
    def P(self) -> np.ndarray:
        """State covariance (N, N), a read-only view."""
        v = self._Pv.view()
        v.flags.writeable = False
        return v

    @property
    def landmark_ids(self) -> tuple[str, ...]:
        return tuple(self._slots)

    def landmark_state(self, landmark_id: str) -> tuple[np.ndarray, np.ndarray]:
        """A mapped landmark's (x_m, y_m[, φ_rad]) and their joint covariance ((2,) and (2, 2), or
        (3,) and (3, 3) where its facing is in the state): the marginal a consistency test needs,
        cross-covariance of position and facing included (φ wrapped)."""
        j = self._slots[landmark_id]
        idx = [j, j + 1] + ([self._facing[j]] if j in self._facing else [])
        mean = self._x[idx]
        if len(idx) == 3:
            mean[2] = wrap_angle(float(mean[2]))
        return mean, self._Pv[np.ix_(idx, idx)]

    def robot_pose(self) -> tuple[float, float, float]:
        """(x_m, y_m, θ_rad) of the robot in the map frame."""
        return float(self._x[0]), float(self._x[1]), float(self._x[2])

    def robot_cov(self) -> np.ndarray:
        """Covariance (3, 3) of the robot pose."""
        return self._Pv[:3, :3].copy()

    # -- predict ---------------------------------------------------------------------------------
    def predict(self, delta: OdometryDelta) -> None:
        """Move the robot by an odometry increment (previous robot frame); O(n).

        x' = x ⊕ u;  P_rr' = F P_rr Fᵀ + G Q Gᵀ;  P_rl' = F P_rl, with F = ∂x'/∂x, G = ∂x'/∂u.
        """
        u = (delta.dx_m, delta.dy_m, delta.dtheta_rad)
        if not (abs(u[0]) <= _MAX_STEP and abs(u[1]) <= _MAX_STEP and abs(u[2]) <= _MAX_STEP):  # False for NaN
            self._invalid += 1
            return
        x, P = self._x, self._Pv
        px, py, th = x[:3].tolist()
        c, s = math.cos(th), math.sin(th)
        dxw = c * u[0] - s * u[1]
        dyw = s * u[0] + c * u[1]
        # F = I + e0 (−dyw) e2ᵀ + e1 (dxw) e2ᵀ. The pose block, on nine floats: F P_rr Fᵀ + G Q Gᵀ, where
        # G Q Gᵀ is Q's (along, across, heading) variances with the direction of travel turned into the
        # map frame (G rotates by θ).
        p00, p01, p02, _, p11, p12, _, _, p22 = self._buf[self._pose_flat].tolist()
        scale = self._monitor.noise_scale
        var_along, var_across, var_rot = increment_variances(delta, self.motion_noise)
        d = math.hypot(dxw, dyw)
        cw, sw = (dxw / d, dyw / d) if d > 0.0 else (c, s)
        diff = (var_along - var_across) * scale
        var_across *= scale
        q = (var_across + diff * cw * cw, diff * cw * sw, 0.0, var_across + diff * sw * sw, 0.0, var_rot * scale)
        self._fresh = _moved(self._fresh, dxw, dyw, q)
        n00, n01, n02, n11, n12, n22 = self._noise_since_tie
        self._noise_since_tie = (n00 + q[0], n01 + q[1], n02, n11 + q[3], n12, n22 + q[5])  # q[2] = q[4] = 0
        p00, p01, p02, p11, p12, p22 = _moved((p00, p01, p02, p11, p12, p22), dxw, dyw, q)
        # Robot–landmark rows: F P_rl, one (2, 3) × (3, N) product (row 2 is unchanged); the columns
        # mirror them (P symmetric); then the pose block computed above.
        F = self._motion_rows
        F[0, 2], F[1, 2] = -dyw, dxw
        P[:2] = F @ P[:3]
        P[3:, :2] = P[:2, 3:].T
        self._buf[self._pose_flat] = p00, p01, p02, p01, p11, p12, p02, p12, p22
        x[:3] = px + dxw, py + dyw, wrap_angle(th + u[2])

    # -- update ----------------------------------------------------------------------------------
    def update(self, observations: Iterable[Observation]) -> tuple[str, ...]:
        """Apply range-bearing observations one after another (known landmarks) or add them (new).

        Those with a class_id are one frame's ambiguous observations: associated together, after
        the others (module docstring). Returns per observation the id of the landmark it was taken
        for (the gate may still refuse it), or added as; "" when it was invalid or left unpaired.
        """
        observations = list(observations)
        taken = [""] * len(observations)
        ambiguous = []
        for k, obs in enumerate(observations):
            if obs.class_id:
                ambiguous.append(k)
                continue
            R = np.asarray(obs.cov_rb, dtype=float)
            if not _valid_observation(obs, R):
                self._invalid += 1
                continue
            if obs.landmark_id in self._slots:
                self._observe_known(self._slots[obs.landmark_id], obs, R)
            else:
                self._add(obs, R)
            taken[k] = obs.landmark_id
        if not ambiguous:
            return tuple(taken)
        frame = [observations[k] for k in ambiguous]
        for k, obs, landmark_id in zip(ambiguous, frame, self.associate(frame), strict=True):
            if landmark_id is None:
                taken[k] = self.add_instance(obs)
            elif landmark_id:
                known = dataclasses.replace(obs, landmark_id=landmark_id, class_id="")
                self._observe_known(self._slots[landmark_id], known, np.asarray(obs.cov_rb, dtype=float))
                taken[k] = landmark_id
        return tuple(taken)

    def class_of(self, landmark_id: str) -> str:
        """The class of a mapped landmark (its id unless it was made from ambiguous observations)."""
        return self._class_of.get(landmark_id, landmark_id)

    def associate(self, observations: Sequence[Observation]) -> tuple[str | None, ...]:
        """Which mapped landmark each of one frame's ambiguous observations is (module docstring
        of agent/method/association.py), at the current state; counted in `health().association`.

        Returns per observation a mapped landmark's id, None for a new landmark (no compatible one
        of its class), or "" when it is not to be used: invalid (counted as such) or left unpaired.
        """
        if not observations:
            return ()
        valid = [_valid_observation(obs, np.asarray(obs.cov_rb, dtype=float)) for obs in observations]
        invalid = valid.count(False)
        self._invalid += invalid
        self._association.invalid += invalid
        frame = [obs for obs, ok in zip(observations, valid, strict=True) if ok]
        frame_classes = {obs.class_id for obs in frame}
        ids = [lid for lid in self._slots if self.class_of(lid) in frame_classes]
        h, H, P = self._predicted(ids)
        decision = associate(
            np.array([[obs.range_m, obs.bearing_rad] for obs in frame]).reshape(-1, 2),
            np.array([obs.cov_rb for obs in frame], dtype=float).reshape(-1, 2, 2) * self._monitor.sighting_scale,
            [obs.class_id for obs in frame], h, H, P, [self.class_of(lid) for lid in ids],
            self.params.gate_probability, self.params.association_node_budget)
        self._association.count(decision)
        chosen = iter(decision.landmark)
        out: list[str | None] = []
        for ok in valid:
            c = next(chosen) if ok else UNPAIRED
            out.append(ids[c] if c >= 0 else None if c == NEW else "")
        return tuple(out)

    def add_instance(self, obs: Observation) -> str:
        """Add a new landmark of class obs.class_id from this sighting, named `<class>#<k>`; its id."""
        k = self._instances.get(obs.class_id, 0) + 1
        while f"{obs.class_id}#{k}" in self._slots:  # an id a unique-id sender already used
            k += 1
        self._instances[obs.class_id] = k
        landmark_id = f"{obs.class_id}#{k}"
        self._class_of[landmark_id] = obs.class_id
        self._add(dataclasses.replace(obs, landmark_id=landmark_id, class_id=""), np.asarray(obs.cov_rb, dtype=float))
        return landmark_id

    def _predicted(self, ids: Sequence[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The landmarks `ids` as range-bearing measurements from the robot: h (n, 2), their
        Jacobians H (n, 2, K) over the robot's and these landmarks' states, and those states'
        covariance P (K, K), K = 3 + stride n. A landmark the robot stands on predicts NaN."""
        n, s = len(ids), self._stride
        slots = np.array([self._slots[lid] for lid in ids], dtype=int)
        idx = np.concatenate([np.arange(3), (slots[:, None] + np.arange(s)).ravel()])
        x = self._x
        dx, dy = x[slots] - x[0], x[slots + 1] - x[1]
        q = dx * dx + dy * dy
        q = np.where(q > _MIN_RANGE_M2, q, np.nan)
        r = np.sqrt(q)
        bearing = np.arctan2(dy, dx) - x[2]
        coloured = self.coloured is not None
        scale = 1.0 + x[slots + 2] if coloured else np.ones(n)
        if coloured:
            bearing = bearing + x[slots + 3]
        h = np.column_stack([r * scale, (bearing + math.pi) % (2.0 * math.pi) - math.pi])
        H = np.zeros((n, 2, len(idx)))
        rows = np.arange(n)
        own = 3 + s * rows  # this landmark's first column in the compact state
        H[:, 0, 0], H[:, 0, 1] = -dx / r * scale, -dy / r * scale
        H[:, 1, 0], H[:, 1, 1], H[:, 1, 2] = dy / q, -dx / q, -1.0
        H[rows, 0, own], H[rows, 0, own + 1] = dx / r * scale, dy / r * scale
        H[rows, 1, own], H[rows, 1, own + 1] = -dy / q, dx / q
        if coloured:
            H[rows, 0, own + 2], H[rows, 1, own + 3] = r, 1.0
        return h, H, self._Pv[np.ix_(idx, idx)]

    def _update_known(self, j: int, obs: Observation, R: np.ndarray, facing: int = -1) -> bool:
        """Iterated EKF update of the range and bearing, with the sparse H = [Hr 0 … Hl … 0]: O(n²);
        True when applied (False: refused by the gate, or invalid, and counted). facing ≥ 0: the
        state index of the landmark's φ, updated by the sighting's facing after them
        (`_update_facing`), in the same pass over P.

        Iteration i linearises at x_i (x_0 = prior mean):
            S_i = H_i P H_iᵀ + R,  K_i = P H_iᵀ S_i⁻¹,
            x_{i+1} = x_0 + K_i (z − h(x_i) − H_i (x_0 − x_i)).
        The measurement sees the measured states only through y = T x_m = (θ, lx − px, ly − py[,
        c_rel, c_b]), so H = H_y T and H P = H_y D with D = T P[idx] (P's heading row, and the
        landmark's rows minus the robot's: (k − 2, N); P is symmetric, so rows are read instead of
        strided columns). The iterations move y alone, on the (k − 2)² floats of G = T P_mm Tᵀ
        (y ← y_0 + (H_y G)ᵀ gᵀ), and the whole state moves once. With S = C Cᵀ (Cholesky),
        Lᵀ = C⁻¹ H P gives K ν = L (C⁻¹ ν) = (H P)ᵀ gᵀ with g = (C⁻¹ ν)ᵀ C⁻¹, and K S Kᵀ = L Lᵀ.
        The first linearisation is gated (module docstring).
        """
        N = self._n
        P, x = self._Pv, self._x
        fresh_error = self._propagate_error(j) if self.coloured is not None else (0.0, 0.0)
        idx = self._measured[j]
        D, G = _relative_rows(P, idx)
        y0 = _relative(x.take(idx).tolist())
        yi = y0
        z = (float(obs.range_m), float(obs.bearing_rad))  # numpy scalars would make every step below slow
        (r00, r01), (_, r11) = R.tolist()
        ks = self._monitor.sighting_scale
        r_cov = (r00 * ks, r01 * ks, r11 * ks)
        last = self._params.relinearisations
        for i in range(last + 1):
            lin = _linearise(G, yi, y0, z, r_cov)
            if lin is None:  # robot on the landmark, or S not positive definite (round-off)
                self._invalid += 1
                return False
            jac, HG, cinv, w = lin
            if i == 0:
                nis = w[0] ** 2 + w[1] ** 2
                W = _whitened_pose_rows(cinv, _pose_jacobian(jac))
                beta = 0.0
                if not nis <= self._gate_chi2:  # beyond the gate (or NaN): how much pose inflation would explain it
                    beta = self._inflation(_congruence(W, _sym3(P[:3, :3].tolist())), w, nis)
                refused = not beta <= self._params.max_inflation
                sighting = _NO_PART
                if self._monitor.adapts_sighting:
                    # The coloured error's fresh variance enters S through ∂range/∂c_rel = r and ∂bearing/∂c_b = 1.
                    r = jac[4] if len(idx) == 7 else 0.0
                    sighting = _whitened(cinv, (r_cov[0] + r * r * fresh_error[0], r_cov[1],
                                                    r_cov[2] + fresh_error[1]))
                self._monitor.add(w, _congruence(W, self._fresh), sighting, refused)
                if refused:
                    self._rejected[obs.landmark_id] = self._rejected.get(obs.landmark_id, 0) + 1
                    return False
                if beta > 0.0:
                    if self._params.inflate_recent:
                        self._inflate_recent(beta)
                    P[:3, :3] *= 1.0 + beta
                    self._inflated += 1
                    D, G = _relative_rows(P, idx)
                    lin = _linearise(G, yi, y0, z, r_cov)
                    if lin is None:
                        self._invalid += 1
                        return False
                    jac, HG, cinv, w = lin
            (w0, w1), (i00, i10, i11) = w, cinv
            g0, g1 = w0 * i00 + w1 * i10, w1 * i11
            if i < last:
                y_next = _iterated(y0, g0, g1, HG)
                if _linear_enough(yi, y_next, jac, cinv, self._params.relinearisation_tolerance):
                    break  # relinearising at y_next would move the estimate by less than the tolerance
                yi = y_next
        # One product gives Lᵀ = C⁻¹ H_y D (rows 0, 1) and the state's step K ν = g H_y D (row 2).
        self._gain_flat[:] = _gain_rows(cinv, (g0, g1), jac, len(idx) == 7)
        LT_step = self._gain_matrix @ D  # (3, N)
        (l00, l01, l02), (l10, l11, l12), (_, _, step_th) = LT_step[:, :3].tolist()
        gain_r = ((l00 * i00 + l10 * i10, l10 * i11), (l01 * i00 + l11 * i10, l11 * i11),
                  (l02 * i00 + l12 * i10, l12 * i11))  # K_r = (C⁻¹ H P_·r)ᵀ C⁻¹, (3, 2)
        self._fresh = _seen(self._fresh, gain_r, _pose_jacobian(jac))
        state = x[:N]
        state += LT_step[2]  # in place on a view (x[:N] += … would also copy the result onto itself)
        x[2] = wrap_angle(y0[0] + step_th)  # the same sum as x[2] now holds, on floats
        # Covariance: P ← P − K S Kᵀ = P − L Lᵀ with the final linearisation. With the optimal gain
        # this equals (I − KH)P and the Joseph form algebraically; the Joseph form keeps its PSD
        # guarantee only when evaluated as dense products (O(N³)) — expanded with a sparse H it is
        # the same sum of rank-2 terms. L Lᵀ is symmetric by construction (each entry is the same
        # two products), so P stays symmetric; an S that is not positive definite is refused before
        # anything is written; landmark_map() guards exported marginals against round-off.
        LT = LT_step[:2]  # (2, N)
        if facing >= 0:
            LT = self._update_facing(j, facing, obs, LT)
        L = np.ascontiguousarray(LT.T)  # (N, 2); with LT (2, N) both contiguous: BLAS's fast path
        step = max(_BLOCK_ELEMENTS // N, 1)  # at least a row per block, however large the map
        if step >= N:  # one block: no loop, the whole of P at once
            P -= L @ LT
        else:
            for r0 in range(0, N, step):  # row blocks keep each L Lᵀ block in cache: one pass over P
                P[r0 : r0 + step] -= L[r0 : r0 + step] @ LT
        self._updates += 1
        if j not in self._recent:  # the pose is tied to a landmark older than the recent ones again
            self._recent.clear()
            self._noise_since_tie = (0.0,) * 6
        return True

    def _inflate_recent(self, beta: float) -> None:
        """The landmarks mapped since the pose was last tied to an older landmark, inflated for the
        share of the pose error β P_rr that may have come before them.

        Inflating the pose alone says the error came just now. It came some time since the tie, and
        a landmark first seen after part of it inherited that part in full (a slip before a
        landmark was first seen puts it off by as much, and no later sighting tells it otherwise).
        The error is taken to have accrued as the modelled process noise did: a landmark gets the
        share of it that had accrued when it was added, a = tr(J Q_a Jᵀ) / tr(J Q Jᵀ) (Q_a, Q the
        process noise summed from the tie to its addition and to now; J = ∂l/∂(x, y, θ) of a point
        moved rigidly with the robot, [[1, 0, −(l_y − y)], [0, 1, l_x − x]]), and its covariance grows
        by a J β P_rr Jᵀ (its facing's, where it has one, with the heading's). The growth is
        block-diagonal, so P stays positive semi-definite; a landmark mapped before any noise had
        accrued since the tie is never inflated so.
        """
        P, x = self._Pv, self._x
        pose_cov = P[:3, :3] * beta
        now = _sym3_array(self._noise_since_tie)
        for i, at_add in self._recent.items():
            J = np.array([[1.0, 0.0, x[1] - x[i + 1]], [0.0, 1.0, x[i] - x[0]]])
            total = float(np.trace(J @ now @ J.T))
            if not total > 0.0:
                continue
            share = float(np.trace(J @ _sym3_array(at_add) @ J.T)) / total
            P[i : i + 2, i : i + 2] += share * (J @ pose_cov @ J.T)
            k = self._facing.get(i, -1)
            if k >= 0:  # its facing turns with the heading
                P[k, k] += share * pose_cov[2, 2]
                P[i : i + 2, k] += share * (J @ pose_cov[:, 2])
                P[k, i : i + 2] = P[i : i + 2, k]

    def _observe_known(self, j: int, obs: Observation, R: np.ndarray) -> None:
        """A valid sighting of the mapped landmark at slot j: its range and bearing (`_update_known`),
        then its facing where one was measured, added to the state at the landmark's first facing
        (`_add_facing`) and applied at the later ones (`_update_facing`); beyond the facing's gate
        the whole sighting is refused (`_facing_refused`). Without a facing: `_update_known` alone."""
        if obs.facing_rad != obs.facing_rad:  # NaN: no facing measured (valid: both NaN)
            self._update_known(j, obs, R)
            return
        k = self._facing.get(j, -1)
        if k >= 0 and self._facing_refused(j, k, obs):
            return
        if self._update_known(j, obs, R, k) and k < 0:
            self._add_facing(j, obs)

    def _add(self, obs: Observation, R: np.ndarray) -> None:
        """A new landmark from a valid sighting: its position, and its facing where one was measured."""
        self._add_landmark(obs, R)
        if not math.isnan(obs.facing_rad):
            self._add_facing(self._slots[obs.landmark_id], obs)

    def _facing_refused(self, j: int, k: int, obs: Observation) -> bool:
        """True (and counted) when the sighting's facing is beyond the χ² (1 dof) gate at the state
        before the sighting: it is not the face mapped. `back_facing` counts those whose mapped face
        is turned away from the robot (|view angle| > 90°, the facing predicted beyond ±90°), which
        no camera can see: a landmark seen from behind."""
        _, G, y0 = _facing_rows(self._Pv, self._x, j, k)
        lin = _linearise_facing(G, y0, y0, obs.facing_rad, obs.facing_var_rad2)
        if lin is None or lin[3] * lin[3] <= self._facing_gate_chi2 * lin[2]:
            return False
        self._rejected[obs.landmark_id] = self._rejected.get(obs.landmark_id, 0) + 1
        if abs(wrap_angle(obs.facing_rad - lin[3])) > 0.5 * math.pi:  # z − ν: the facing predicted
            self._back_facing += 1
        return True

    def _update_facing(self, j: int, k: int, obs: Observation, LT: np.ndarray) -> np.ndarray:
        """Iterated EKF update of landmark j's facing φ (state k) by an observed facing, after the
        range-bearing update whose covariance step P − L Lᵀ is still to come (LT (2, N)): O(n).
        Returns that step's Lᵀ with the facing's row added ((3, N); LT itself when invalid), for
        `_update_known` to sweep P once for both.

        h = φ − α − π, α = atan2(ly − py, lx − px) the line of sight (the robot's heading cancels:
        the facing is relative to the line of sight). It sees the state through y = (lx − px,
        ly − py, φ), H_y = (dy / q, −dx / q, 1), q = dx² + dy²: the same Gauss–Newton iterations as
        `_update_known` on the 3 × 3 floats of G = T P_mm Tᵀ, then one step of x, and P's rank-1
        step joins the pending one. It follows the range-bearing update of the same sighting: with
        the facing's noise independent of theirs, applying the two in turn is the joint update
        (exactly so for a linear model). P after the first is read only where needed, the five rows
        of the measured states (P − L Lᵀ)[idx], so P is swept once for both.
        """
        P, x, N = self._Pv, self._x, self._n
        D, G, y0 = _facing_rows(P, x, j, k, LT)
        z, var = obs.facing_rad, obs.facing_var_rad2
        yi = y0
        last = self._params.relinearisations
        for i in range(last + 1):
            lin = _linearise_facing(G, yi, y0, z, var)
            if lin is None:  # the robot on the landmark
                self._invalid += 1
                return LT
            h, hg, s, nu = lin
            if i < last:
                g = nu / s
                yi = [y0[0] + g * hg[0], y0[1] + g * hg[1], wrap_angle(y0[2] + g * hg[2])]
        HP = h[0] * D[0] + h[1] * D[1] + D[2]  # H P (N,)
        state = x[:N]
        state += HP * (nu / s)  # K ν, K = (H P)ᵀ / s
        x[2], x[k] = wrap_angle(float(x[2])), wrap_angle(float(x[k]))
        self._facing_updates += 1
        return np.vstack([LT, HP / math.sqrt(s)])  # K S Kᵀ = L Lᵀ for the facing's row

    def _propagate_error(self, j: int) -> tuple[float, float]:
        """Carry landmark j's coloured error to the current viewpoint: O(N).

        c ← Φ c + w, Φ = diag(exp(−d / L)), cov(w) = Σ_c − Φ Σ_c Φ (so c stays stationary), with d
        how far the landmark moved in the robot's frame (at the state mean) since the last time.
        Nothing else in the state depends on c, so propagating it only when its landmark is seen is
        exact (the predictions in between act on the robot rows alone). Returns the variances of w
        (relative range², rad²): the fresh sighting noise of this innovation."""
        c = self.coloured
        assert c is not None
        x = self._x
        view = _in_robot_frame(x[:3], x[j : j + 2])
        d_m = float(np.hypot(*(view - self._viewpoint[j])))
        self._viewpoint[j] = view
        if d_m == 0.0:
            return 0.0, 0.0
        phi = np.exp(-d_m / c.lengths_m)
        e = slice(j + 2, j + 4)
        P, N = self._Pv, self._n
        P[e, :N] *= phi[:, None]
        P[:N, e] *= phi
        cov = c.cov * self._monitor.sighting_scale
        added = cov - phi[:, None] * cov * phi
        P[e, e] += added
        x[e] *= phi
        return float(added[0, 0]), float(added[1, 1])

    def _inflation(self, pose_part: tuple[float, float, float], w: tuple[float, float], nis: float) -> float:
        """Smallest β ≥ 0 with νᵀ (S + β A)⁻¹ ν = gate, A = H_r P_rr H_rᵀ; inf when no β reaches it.

        In the whitened frame (S = C Cᵀ, w = C⁻¹ ν), pose_part = C⁻¹ A C⁻ᵀ = V diag(μ) Vᵀ (its entries
        00, 01, 11) and y = Vᵀ w give
        NIS(β) = Σ y_k² / (1 + β μ_k), decreasing in β; NIS(β) = g is the quadratic
        g μ₁μ₂ β² + (g (μ₁ + μ₂) − y₁² μ₂ − y₂² μ₁) β + (g − NIS(0)) = 0, whose positive root is
        β = −2c / (b + √(b² − 4ac)) (c < 0 ≤ a, so it is the only one).
        """
        if self.params.max_inflation <= 0.0 or not np.isfinite(nis):
            return math.inf
        m00, m01, m11 = pose_part
        mu, V = np.linalg.eigh(np.array(((m00, m01), (m01, m11))))
        y2 = (V.T @ np.array(w)) ** 2
        g = self.params.gate_chi2
        a = g * mu[0] * mu[1]
        b = g * (mu[0] + mu[1]) - y2[0] * mu[1] - y2[1] * mu[0]
        c = g - nis
        denominator = b + math.sqrt(max(b * b - 4.0 * a * c, 0.0))
        return -2.0 * c / denominator if denominator > 0.0 else math.inf

    def _add_landmark(self, obs: Observation, R: np.ndarray) -> None:
        """Initialise a landmark from its first range-bearing sighting, with cross-covariances.

        l = (x + r cos(θ + b), y + r sin(θ + b));  P_ll = Gx P_rr Gxᵀ + Gz R Gzᵀ;  P_l· = Gx P_r·,
        with Gx = ∂l/∂(x, y, θ) and Gz = ∂l/∂(r, b).
        """
        N, old = self._n, self._Pv
        P = self._grow(self._stride)
        x = self._x
        r, a = obs.range_m, x[2] + obs.bearing_rad
        c, s = math.cos(a), math.sin(a)
        Gx = np.array([[1.0, 0.0, -r * s], [0.0, 1.0, r * c]])
        Gz = np.array([[c, -r * s], [s, r * c]])
        x[N] = x[0] + r * c
        x[N + 1] = x[1] + r * s
        cross = Gx @ old[:3]  # (2, N)
        P[N : N + 2, :N] = cross
        P[:N, N:] = P[N:, :N].T
        sighting_scale = self._monitor.sighting_scale
        P[N : N + 2, N : N + 2] = Gx @ old[:3, :3] @ Gx.T + Gz @ (R * sighting_scale) @ Gz.T
        if self.coloured is not None:
            # z = (r (1 + c_rel), b + c_b) + white, so l moves by −Gz D c, D = diag(r, 1): the
            # landmark starts correlated with its own error, which starts stationary (mean 0).
            error_cov = self.coloured.cov * sighting_scale
            GzD_Sc = Gz @ np.diag([r, 1.0]) @ error_cov
            P[N : N + 2, N : N + 2] += GzD_Sc @ np.diag([r, 1.0]) @ Gz.T
            P[N : N + 2, N + 2 :] = -GzD_Sc
            P[N + 2 :, N : N + 2] = -GzD_Sc.T
            P[N + 2 :, N + 2 :] = error_cov
            x[N + 2 : N + 4] = 0.0
            self._viewpoint[N] = _in_robot_frame(x[:3], x[N : N + 2])
        self._slots[obs.landmark_id] = N
        self._measured[N] = np.array([0, 1, 2, *range(N, N + self._stride)])
        if any(self._noise_since_tie):  # some noise accrued since the tie: the pose may have erred before it
            self._recent[N] = self._noise_since_tie

    def _add_facing(self, j: int, obs: Observation) -> None:
        """Add the facing φ of the landmark at slot j from its first observed facing: O(N).

        φ = α + π + f, α = atan2(ly − py, lx − px) the line of sight at the state's mean (the map's
        own estimate, not this sighting's bearing: its range and bearing are already applied, so φ
        shares no noise with them); P_φ· = J P_m·, P_φφ = J P_mm Jᵀ + σ_f², J = ∂α/∂(px, py, lx, ly)
        = (u0, u1, −u0, −u1), (u0, u1) = (dy, −dx) / q. φ takes the next state index (appended: the
        landmark's other states keep their places)."""
        x, old = self._x, self._Pv
        dx, dy = float(x[j] - x[0]), float(x[j + 1] - x[1])
        q = dx * dx + dy * dy
        if not q > _MIN_RANGE_M2:  # the robot on the landmark: no line of sight
            self._invalid += 1
            return
        u0, u1 = dy / q, -dx / q
        row = u0 * (old[0] - old[j]) + u1 * (old[1] - old[j + 1])  # J P_m·, (N,)
        var = u0 * float(row[0] - row[j]) + u1 * float(row[1] - row[j + 1]) + obs.facing_var_rad2
        N = self._n
        P = self._grow(1)
        P[N, :N] = row
        P[:N, N] = row
        P[N, N] = var
        self._x[N] = wrap_angle(math.atan2(dy, dx) + math.pi + obs.facing_rad)
        self._facing[j] = N

    def _grow(self, k: int) -> np.ndarray:
        """Room for k new states after the N present: P re-laid as (N + k, N + k) into the spare
        buffer, the new rows and columns zero (x and the buffers grow, doubling, when full); the
        new P, now the state's."""
        N = self._n
        M = N + k
        if self._x.size < M:
            cap = max(2 * self._x.size - 3, M)
            x = np.zeros(cap)
            x[:N] = self._x[:N]
            self._x, self._spare = x, np.zeros(cap * cap)
        elif self._spare.size < M * M:
            self._spare = np.zeros(self._x.size ** 2)
        P = self._spare[: M * M].reshape(M, M)
        P[:N, :N] = self._Pv
        P[N:] = 0.0
        P[:N, N:] = 0.0
        self._buf, self._spare = self._spare, self._buf
        self._Pv = P
        self._pose_flat = _pose_block_flat(M)
        self._n = M
        return P

    # -- outputs ---------------------------------------------------------------------------------
    def landmark_map(self, name: str = "", metadata: Mapping[str, Any] | None = None) -> LandmarkMap:
        """The current map: landmark means (n, 2) and marginal covariances (n, 2, 2), and the facing
        (wrapped) with its marginal variance where one was observed (NaN elsewhere)."""
        return self.landmark_export().landmark_map(name, metadata)

    def landmark_export(self) -> LandmarkExport:
        """The landmarks' means, marginal covariances and facings, copied out of the state: what
        `landmark_map` is made of, without the eigen-decompositions and checks that make it one
        (a snapshot for a worker thread, which does those itself)."""
        ids = tuple(self._slots)
        rows = np.fromiter(self._slots.values(), dtype=int, count=len(ids))
        means = np.column_stack([self._x[rows], self._x[rows + 1]]) if len(ids) else np.zeros((0, 2))
        covs = np.empty((len(ids), 2, 2))
        P = self._Pv
        covs[:, 0, 0] = P[rows, rows]
        covs[:, 1, 1] = P[rows + 1, rows + 1]
        covs[:, 0, 1] = covs[:, 1, 0] = 0.5 * (P[rows, rows + 1] + P[rows + 1, rows])
        classes = tuple(map(self.class_of, ids)) if self._class_of else ()
        if not self._facing:
            return LandmarkExport(ids, means, covs, classes)
        facing, facing_var = np.full(len(ids), math.nan), np.full(len(ids), math.nan)
        for i, j in enumerate(rows.tolist()):
            if j in self._facing:
                k = self._facing[j]
                facing[i] = float(self._x[k])
                facing_var[i] = float(P[k, k])
        return LandmarkExport(ids, means, covs, classes, facing, facing_var)

    def consistency(self) -> Consistency:
        """The consistency monitor's figures (cheaper than the whole health)."""
        return self._monitor.report()

    def health(self) -> MapHealth:
        rejected = sum(self._rejected.values())
        tried = self._updates + rejected
        return MapHealth(
            landmarks=len(self._slots), updates=self._updates, rejected=rejected, invalid=self._invalid,
            rejection_rate=rejected / tried if tried else 0.0, inflated=self._inflated,
            consistency=self._monitor.report(),
            rejected_by_landmark=MappingProxyType(dict(self._rejected)),
            association=MappingProxyType(vars(self._association).copy()),
            back_facing=self._back_facing, facing_updates=self._facing_updates,
        )


Sym3 = tuple[float, float, float, float, float, float]  # symmetric 3 × 3: (p00, p01, p02, p11, p12, p22)
_NO_PART = (0.0, 0.0, 0.0)  # a part of S the monitor does not read (a scale it does not adapt)
Rows23 = tuple[float, float, float, float, float]  # a 2 × 3 matrix M with M₀₂ = 0: (m00, m01, m10, m11, m12)
Jacobian = tuple[float, float, float, float, float]  # (a, b, e, f, r): H_y, see `_linearise`


# The range-bearing measurement linearised at one point y = (θ, lx − px, ly − py[, c_rel, c_b]):
# (jac, HG, cinv, w) with jac H_y's entries (a, b, e, f, r) (see `_linearise`), HG = H_y G (2 × (k − 2)
# floats), cinv (C⁻¹₀₀, C⁻¹₁₀, C⁻¹₁₁) of the lower triangular C⁻¹ with S = C Cᵀ, and w the whitened
# innovation C⁻¹ ν. A plain tuple: a named one costs a Python-level constructor call per linearisation.
_Linearisation = tuple[Jacobian, tuple[Sequence[float], Sequence[float]], tuple[float, float, float],
                       tuple[float, float]]


def _monitor_settings(p: MappingParams
                      ) -> tuple[int, tuple[float, float], float, bool, tuple[float, float], int | None]:
    """What of the parameters the consistency monitor and the noise adaptation are made from, as
    NoiseAdaptation takes them (a memory of 0 is the monitor's window: None)."""
    return (p.nis_window, p.noise_scale_limits, p.gate_chi2, p.adapt_noise, p.sighting_scale_limits,
            p.adaptation_window or None)


def _new_monitor(p: MappingParams) -> NoiseAdaptation:
    """A fresh consistency monitor and noise adaptation for parameters p."""
    return NoiseAdaptation(*_monitor_settings(p))


def _relative(v: Sequence[float]) -> list[float]:
    """T v for the measured states' values v (x, y, θ, lx, ly[, c_rel, c_b]): (θ, lx − x, ly − y[, c_rel, c_b])."""
    return [v[2], v[3] - v[0], v[4] - v[1], *v[5:]]


def _relative_rows(P: np.ndarray, idx: np.ndarray) -> tuple[np.ndarray, list[list[float]]]:
    """D = T P[idx] ((k − 2, N), contiguous) and G = T P_mm Tᵀ ((k − 2) rows of k − 2 floats) for
    the measured states idx = (x, y, θ, lx, ly[, c_rel, c_b]) of P (N, N)."""
    rows = P.take(idx, axis=0)
    landmark_rows = rows[3:5]
    landmark_rows -= rows[:2]  # in place on a view (rows[3:5] -= … would also copy the result onto itself)
    D = rows[2:]
    return D, list(map(_relative, D.take(idx, axis=1).tolist()))


def _linearise(G: list[list[float]], yi: list[float], y0: list[float], z: tuple[float, float],
               R: tuple[float, float, float]) -> _Linearisation | None:
    """The measurement linearised at yi (y0 the prior's), ν including the iterated filter's
    correction −H_y (y0 − yi) when yi is not y0. G: T P_mm Tᵀ by rows (see `_relative_rows`);
    R: (σ_r², cov_rb, σ_b²). None when the robot is on the landmark (bearing undefined) or S is
    not positive definite.

    H_y = [[0, a, b], [−1, −e, f]] over (θ, dx, dy), (a, b) = (dx, dy) / r, (e, f) = (dy, dx) / r².
    With a coloured error (c_rel, c_b) after them (5 values in y), the measurement is
    (r (1 + c_rel), bearing + c_b): a and b carry the factor 1 + c_rel and H_y gains the columns
    (r, 0) and (0, 1). The algebra is written out on floats for H_y's zeros and ones: on arrays
    this small numpy's per-call cost, and in Python each loop, is most of the update's at small n.
    """
    th, dx, dy = yi[:3]
    q = dx * dx + dy * dy
    if not q > _MIN_RANGE_M2:
        return None
    r = math.sqrt(q)
    a, b, e, f = dx / r, dy / r, dy / q, dx / q
    bearing = math.atan2(dy, dx) - th
    coloured = len(yi) == 5
    if coloured:
        scale = 1.0 + yi[3]
        nu0, nu1 = z[0] - r * scale, wrap_angle(z[1] - (bearing + yi[4]))
        a, b = a * scale, b * scale
        G0, G1, G2, G3, G4 = G
        hg0: Sequence[float] = [a * u + b * v + r * c for u, v, c in zip(G1, G2, G3, strict=True)]
        hg1: Sequence[float] = [f * v - e * u - t + c for t, u, v, c in zip(G0, G1, G2, G4, strict=True)]
    else:
        nu0, nu1 = z[0] - r, wrap_angle(z[1] - bearing)
        (g00, g01, g02), (g10, g11, g12), (g20, g21, g22) = G
        hg0 = (a * g10 + b * g20, a * g11 + b * g21, a * g12 + b * g22)
        hg1 = (f * g20 - e * g10 - g00, f * g21 - e * g11 - g01, f * g22 - e * g12 - g02)
    s00 = a * hg0[1] + b * hg0[2] + R[0]
    s01 = f * hg0[2] - e * hg0[1] - hg0[0] + R[1]
    s11 = f * hg1[2] - e * hg1[1] - hg1[0] + R[2]
    if coloured:
        s00 += r * hg0[3]
        s01 += hg0[4]
        s11 += hg1[4]
    if yi is not y0:
        d0, d1, d2 = wrap_angle(y0[0] - yi[0]), y0[1] - yi[1], y0[2] - yi[2]
        nu0 -= a * d1 + b * d2
        nu1 -= f * d2 - e * d1 - d0
        if coloured:
            nu0 -= r * (y0[3] - yi[3])
            nu1 -= y0[4] - yi[4]
    cinv = inverse_cholesky2(s00, s01, s11)
    if cinv is None:
        return None
    return (a, b, e, f, r), (hg0, hg1), cinv, (cinv[0] * nu0, cinv[1] * nu0 + cinv[2] * nu1)


def _iterated(y0: list[float], g0: float, g1: float, HG: tuple[Sequence[float], Sequence[float]]) -> list[float]:
    """The iterated filter's next point y0 + K ν on y: y0 + (H_y G)ᵀ gᵀ, g = (g0, g1), heading wrapped."""
    hg0, hg1 = HG
    y = [wrap_angle(y0[0] + g0 * hg0[0] + g1 * hg1[0]), y0[1] + g0 * hg0[1] + g1 * hg1[1],
         y0[2] + g0 * hg0[2] + g1 * hg1[2]]
    if len(y0) == 5:
        y += [y0[3] + g0 * hg0[3] + g1 * hg1[3], y0[4] + g0 * hg0[4] + g1 * hg1[4]]
    return y


def _linear_enough(yi: list[float], y_next: list[float], jac: Jacobian, cinv: tuple[float, float, float],
                   tolerance: float) -> bool:
    """Whether h is linear enough between yi and y_next that relinearising at y_next is not needed:
    its second-order change over the step, whitened, is at most `tolerance` (MappingParams).

    The range's Hessian in (dx, dy) is (I − d̂ d̂ᵀ) / r and the bearing's has eigenvalues ±1/r²
    (the heading and a coloured bearing error enter linearly), so over a step Δ of the landmark's
    offset the linearisation errs by at most (1 + c_rel) |Δ|² / 2r in range (c_rel: the coloured
    relative range error, 0 without it; 1 + c_rel = |(a, b)| of jac), plus |Δ| |Δc_rel| from the
    product r (1 + c_rel), and by |Δ|² / 2r² in bearing; whitened by C⁻¹ (cinv: i00, i10, i11)."""
    r = jac[4]
    d_dx, d_dy = y_next[1] - yi[1], y_next[2] - yi[2]
    step2 = d_dx * d_dx + d_dy * d_dy
    e_range = 0.5 * step2 / r * math.hypot(jac[0], jac[1])  # |(a, b)| = 1 + c_rel (1 without it)
    if len(yi) == 5:
        e_range += math.sqrt(step2) * abs(y_next[3] - yi[3])
    e_bearing = 0.5 * step2 / (r * r)
    i00, i10, i11 = cinv
    w0, w1 = i00 * e_range, abs(i10) * e_range + abs(i11) * e_bearing
    return w0 * w0 + w1 * w1 <= tolerance * tolerance


def _gain_rows(cinv: tuple[float, float, float], g: tuple[float, float], jac: Jacobian,
               coloured: bool) -> list[float]:
    """The rows (C⁻¹ H_y; g H_y), 3 × 3 (× 5 with a coloured error) one after another, for C⁻¹'s
    entries cinv, g (2,) and H_y's entries jac (see `_linearise`), written out for H_y's zeros and ones."""
    i00, i10, i11 = cinv
    g0, g1 = g
    a, b, e, f, r = jac
    if coloured:
        return [0.0, i00 * a, i00 * b, i00 * r, 0.0, -i11, i10 * a - i11 * e, i10 * b + i11 * f, i10 * r, i11,
                -g1, g0 * a - g1 * e, g0 * b + g1 * f, g0 * r, g1]
    return [0.0, i00 * a, i00 * b, -i11, i10 * a - i11 * e, i10 * b + i11 * f, -g1, g0 * a - g1 * e, g0 * b + g1 * f]


def _facing_rows(P: np.ndarray, x: np.ndarray, j: int, k: int, LT: np.ndarray | None = None
                 ) -> tuple[np.ndarray, list[list[float]], list[float]]:
    """For the facing of landmark j (position at j, j + 1; φ at k): D = T P[idx] ((3, N)), G = T P_mm Tᵀ
    (3 rows of 3 floats) and y = T x_m = (lx − px, ly − py, φ), the measured states idx = (px, py, lx,
    ly, φ); of P − L Lᵀ where a covariance step LT (m, N) is pending."""
    idx = [0, 1, j, j + 1, k]
    rows = P.take(idx, axis=0)
    if LT is not None:
        rows -= LT[:, idx].T @ LT
    D = rows[2:]
    D[:2] -= rows[:2]
    G = [[u[2] - u[0], u[3] - u[1], u[4]] for u in D.take(idx, axis=1).tolist()]
    return D, G, [float(x[j] - x[0]), float(x[j + 1] - x[1]), float(x[k])]


def _linearise_facing(G: list[list[float]], yi: list[float], y0: list[float], z: float, var: float
                      ) -> tuple[tuple[float, float, float], list[float], float, float] | None:
    """The facing measurement h = φ − atan2(dy, dx) − π linearised at yi = (dx, dy, φ) (y0 the prior's):
    (H_y, H_y G, S, ν), ν including the iterated filter's correction −H_y (y0 − yi) when yi is not y0
    (angles wrapped). None when the robot is on the landmark."""
    dx, dy, phi = yi
    q = dx * dx + dy * dy
    if not q > _MIN_RANGE_M2:
        return None
    h = (dy / q, -dx / q, 1.0)
    hg = [h[0] * a + h[1] * b + c for a, b, c in zip(*G, strict=True)]
    s = h[0] * hg[0] + h[1] * hg[1] + hg[2] + var
    nu = wrap_angle(z - (phi - math.atan2(dy, dx) - math.pi))
    if yi is not y0:
        nu -= h[0] * (y0[0] - dx) + h[1] * (y0[1] - dy) + wrap_angle(y0[2] - phi)
    return h, hg, s, nu


def _sym3_array(p: Sequence[float]) -> np.ndarray:
    """(3, 3) symmetric matrix of (p00, p01, p02, p11, p12, p22)."""
    p00, p01, p02, p11, p12, p22 = p
    return np.array([[p00, p01, p02], [p01, p11, p12], [p02, p12, p22]])


def _sym3(m: list[list[float]]) -> Sym3:
    return m[0][0], m[0][1], m[0][2], m[1][1], m[1][2], m[2][2]


def _pose_block_flat(N: int) -> np.ndarray:
    """Indices (9,) of the pose block P[:3, :3], row by row, in the flat buffer of an (N, N) P: one
    indexed load reads it and one indexed store writes it (nine floats through a nested sequence
    cost half as much again to read and twice as much to write)."""
    return (np.arange(3)[:, None] * N + np.arange(3)).ravel()


def _moved(p: Sym3, dxw: float, dyw: float, q: Sym3) -> Sym3:
    """F p Fᵀ + q for a pose covariance p and the motion (dxw, dyw) in the map frame, with
    F = I + e0 (−dyw) e2ᵀ + e1 (dxw) e2ᵀ (the heading row is unchanged)."""
    p00, p01, p02, p11, p12, p22 = p
    return (p00 - 2.0 * dyw * p02 + dyw * dyw * p22 + q[0],
            p01 + dxw * p02 - dyw * p12 - dxw * dyw * p22 + q[1], p02 - dyw * p22 + q[2],
            p11 + 2.0 * dxw * p12 + dxw * dxw * p22 + q[3], p12 + dxw * p22 + q[4], p22 + q[5])


def _pose_jacobian(jac: Jacobian) -> Rows23:
    """H_r, H's robot columns (2 × 3), from H_y's entries: y's (θ, lx − px, ly − py) move by (θ, −px, −py),
    so H_r = [[−a, −b, 0], [e, −f, −1]] (h00, h01, h10, h11, h12; range has no heading term)."""
    a, b, e, f, _ = jac
    return -a, -b, e, -f, -1.0


def _whitened_pose_rows(cinv: tuple[float, float, float], h_r: Rows23) -> Rows23:
    """W = C⁻¹ H_r on floats (both with no θ term in the first row)."""
    i00, i10, i11 = cinv
    h00, h01, h10, h11, h12 = h_r
    return i00 * h00, i00 * h01, i10 * h00 + i11 * h10, i10 * h01 + i11 * h11, i11 * h12


def _congruence(W: Rows23, p: Sym3) -> tuple[float, float, float]:
    """(m00, m01, m11) of W p Wᵀ for a pose covariance p: a pose part of S, whitened."""
    w00, w01, w10, w11, w12 = W
    p00, p01, p02, p11, p12, p22 = p
    q0, q1, q2 = p00 * w00 + p01 * w01, p01 * w00 + p11 * w01, p02 * w00 + p12 * w01  # p W₀ᵀ
    m11 = (w10 * (p00 * w10 + p01 * w11 + p02 * w12) + w11 * (p01 * w10 + p11 * w11 + p12 * w12)
           + w12 * (p02 * w10 + p12 * w11 + p22 * w12))
    return w00 * q0 + w01 * q1, w10 * q0 + w11 * q1 + w12 * q2, m11


def _seen(p: Sym3, gain_r: tuple[tuple[float, float], ...], h_r: Rows23) -> Sym3:
    """A p Aᵀ with A = I − K_r H_r: what a sighting of gain rows K_r (3 × 2) and robot Jacobian H_r
    (`_pose_jacobian`; the range row has no heading term) leaves of a pose part p, as the
    filter's update leaves P_rr. Expanded, p − K T − Tᵀ Kᵀ + K U Kᵀ with T = H_r p, U = T H_rᵀ,
    which is p + X Kᵀ + K Xᵀ with X = K U / 2 − Tᵀ (3 × 2)."""
    p00, p01, p02, p11, p12, p22 = p
    a0, a1, b0, b1, b2 = h_r
    t00, t01, t02 = a0 * p00 + a1 * p01, a0 * p01 + a1 * p11, a0 * p02 + a1 * p12
    t10, t11, t12 = (b0 * p00 + b1 * p01 + b2 * p02, b0 * p01 + b1 * p11 + b2 * p12,
                     b0 * p02 + b1 * p12 + b2 * p22)
    u00, u01, u11 = 0.5 * (t00 * a0 + t01 * a1), 0.5 * (t10 * a0 + t11 * a1), 0.5 * (t10 * b0 + t11 * b1 + t12 * b2)
    (k00, k01), (k10, k11), (k20, k21) = gain_r
    x00, x01 = k00 * u00 + k01 * u01 - t00, k00 * u01 + k01 * u11 - t10
    x10, x11 = k10 * u00 + k11 * u01 - t01, k10 * u01 + k11 * u11 - t11
    x20, x21 = k20 * u00 + k21 * u01 - t02, k20 * u01 + k21 * u11 - t12
    return (p00 + 2.0 * (x00 * k00 + x01 * k01), p01 + x00 * k10 + x01 * k11 + k00 * x10 + k01 * x11,
            p02 + x00 * k20 + x01 * k21 + k00 * x20 + k01 * x21, p11 + 2.0 * (x10 * k10 + x11 * k11),
            p12 + x10 * k20 + x11 * k21 + k10 * x20 + k11 * x21, p22 + 2.0 * (x20 * k20 + x21 * k21))


def _whitened(cinv: tuple[float, float, float], m: tuple[float, float, float]) -> tuple[float, float, float]:
    """(a00, a01, a11) of C⁻¹ M C⁻ᵀ for a symmetric M = (m00, m01, m11), C⁻¹ lower triangular."""
    i00, i10, i11 = cinv
    m00, m01, m11 = m
    return (i00 * i00 * m00, i00 * (i10 * m00 + i11 * m01),
            i10 * i10 * m00 + 2.0 * i10 * i11 * m01 + i11 * i11 * m11)


def _in_robot_frame(pose: np.ndarray, point_m: np.ndarray) -> np.ndarray:
    """A map point (2,) in the frame of the robot at pose (x_m, y_m, θ_rad): (forward_m, left_m)."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    dx, dy = point_m[0] - pose[0], point_m[1] - pose[1]
    return np.array([c * dx + s * dy, -s * dx + c * dy])


def _valid_observation(obs: Observation, R: np.ndarray) -> bool:
    """A plausible positive range, a finite bearing, a symmetric positive-definite 2×2 covariance,
    and a facing as LandmarkMap's rule has it: none (both NaN), or finite with a finite variance > 0."""
    if not (0.0 < obs.range_m <= _MAX_RANGE_M and math.isfinite(obs.bearing_rad)):
        return False
    f, v = obs.facing_rad, obs.facing_var_rad2
    if (f == f or v == v) and not (math.isfinite(f) and 0.0 < v < math.inf):  # x == x: not NaN (and cheap)
        return False
    return R.shape == (2, 2) and is_covariance_entries(*R.ravel().tolist())
