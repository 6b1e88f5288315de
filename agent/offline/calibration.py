"""Choosing the decision's operating point from a database's own maps (`envid calibrate`).

A site's thresholds depend on how alike its rooms are, which no default can know. Calibration
learns it from the database: it simulates visits of every stored environment with the robot's
noise model — the real stochastic map on a simulated drive — and identifies each twice: against
the whole database (the answer should be that environment) and against the database without it
(leave-one-out: a place the database lacks, whose answer should be "unknown"; maps of one place,
such as a learned map beside a survey, are left out together: `same_places`). Then, in order:

1. The twin structure (agent/method/evidence.py): a leave-one-out visit better explained as a
   twin of some stored map than as a place unlike any (log_lr_twin > 0) is a twin visit of the
   map that explains it best (however much it differs: ρ_j is the prior of exactly the
   hypothesis such a visit supports, and counting it as "unlike" would leave the posterior
   without the alternative that explains it). ρ_j, the twin prior of map j, is the number of twin visits of j
   over the number of unlike visits (Laplace's rule: one pseudo-visit shared by the maps, one
   unlike), so a room that no other room resembles keeps a small one. How its twins differ from
   it is the distribution of the shares of landmarks in which its twin visits differed: its twin
   forms, each share δ seen with the fraction of its twin visits that showed it (at most
   `MAX_TWIN_FORMS`, else the medians of as many equal-count groups). One number would not do:
   the twin visits of a map mix rooms that share part of its layout by chance (two thirds of the
   landmarks differ) with a near-copy (one landmark moved), and a median of 0.6 scores a visit of
   that near-copy as if only a room two thirds different could look like it: agreeing in seven
   landmarks of eight then makes "the stored room, one landmark changed" far likelier than its
   twin, and the near-copy, held out, is taken for the stored room at confidence 1 (random suite,
   110 rooms). δ, the median share over all twin visits, serves the maps without twin visits.
2. The temperature τ that minimises the log loss of the posterior of the truth over all visits
   (the truth is the environment visited, or "new" for leave-one-out), on a grid: τ < 1 where the
   landmarks are less independent than the model treats them, τ > 1 where the visits are decided
   more sharply than the priors of change and of twins allow (evidence.py).
3. The acceptance posterior: of the values at which the visits accepted wrongly (false accepts)
   are at most the target rate, those with the fewest false rejects, and of these the middle one
   (the widest margin either way); both rates at that value are reported.

Simulated visit, shaped like the robot's own exploration: from near the middle of the stored
layout the robot walks to a viewpoint `standoff_m` in front of each stored landmark in turn
(nearest first; "in front": towards the layout's middle, where a landmark on a wall faces),
turning on the spot towards it and then driving at `speed_m_s`, odometry every `step_s` with the
profile's noise model, its variances (not σ) scaled by a factor drawn log-uniformly from
`noise_scale_range` (the field is not the lab). Its camera has the profile's horizontal field of
view, swept over the head's pan range: a landmark inside that arc and within `max_range_m` is
sighted at a step with probability `detect_probability` times the share of the sweep the
camera's own view covers, with range σ = range_floor_m + range_frac · r and bearing
σ = bearing_rad, and where the stored map knows the landmark's facing, that facing relative to
the line of sight (as the emulator's smart camera reports it) with σ = facing_rad / cos v, at most
facing_max_rad, v the view angle off the face's normal (where no facing is known, none is reported
and no random number is drawn: such databases calibrate as before); where the camera looked is
recorded as the agent records it (agent/method/views.py), and at the end of the tour the place
counts as explored, as the robot's status says at the end of its exploration. The same visits
serve both identifications and both scorings (before and after the twin structure is known).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np

from agent.method.evidence import posteriors
from agent.method.identify import IdentifyParams, MapIndex, TwinForms, identify, twin_prior_of
from agent.method.stochastic_map import MappingParams, StochasticMap
from agent.method.views import CameraViews
from agent.models.landmark_map import LandmarkMap
from agent.models.motion_model import increment_covariance
from agent.models.robot_profile import RobotProfile
from agent.runtime.operating_point import OperatingPoint
from agent.types import EnvEstimate, Observation, OdometryDelta

#: Most twin forms one map keeps: identification scores each candidate once per form.
MAX_TWIN_FORMS = 4
TEMPERATURES = (4.0, 2.8, 2.0, 1.4, 1.0, 0.7, 0.5, 0.35, 0.25, 0.18, 0.12, 0.08, 0.05)
_MAX_LOG_LOSS = 30.0  # −log of a posterior below e⁻³⁰ counts as 30: one absurd visit cannot rule


@dataclass(frozen=True)
class VisitModel:
    """How calibration simulates a visit (module docstring)."""

    max_range_m: float = 3.0
    range_floor_m: float = 0.01
    range_frac: float = 0.05
    bearing_rad: float = math.radians(1.0)
    facing_rad: float = math.radians(5.0)
    facing_max_rad: float = math.radians(30.0)
    detect_probability: float = 0.3
    speed_m_s: float = 0.2
    step_s: float = 0.1
    noise_scale_range: tuple[float, float] = (0.5, 2.0)
    standoff_m: float = 0.7
    max_leg_s: float = 60.0


@dataclass(frozen=True)
class VisitRecord:
    """One identification of a simulated visit: the maps of the place visited (empty: a place the
    database lacked), the estimate's ranking as (env_id, log_lr, log_lr_twin) of the judged
    candidates, and the env ids of the maps it was identified against."""

    truth: frozenset[int]
    candidates: tuple[tuple[int, float, float], ...]
    stored: tuple[int, ...]


def simulate_visit(stored: LandmarkMap, profile: RobotProfile, mapping: MappingParams, model: VisitModel,
                   rng: np.random.Generator) -> tuple[LandmarkMap, CameraViews]:
    """The map built on one simulated visit of `stored` (module docstring), and where its camera
    looked, both in the map's frame."""
    smap = StochasticMap(profile.motion_noise, mapping)
    views = CameraViews()
    camera = _SweptCamera.of(profile)
    scale = math.exp(rng.uniform(*np.log(model.noise_scale_range)))
    middle = stored.means_m.mean(axis=0) if len(stored) else np.zeros(2)
    pose = np.array([*(middle + rng.normal(0.0, 0.2, 2)), rng.uniform(-math.pi, math.pi)])
    speed = min(model.speed_m_s, profile.locomotion.max_speed_m_s)
    turn = profile.locomotion.max_turn_rad_s
    k = 0
    for goal in _tour(stored.means_m, pose[:2], middle, model.standoff_m):
        for _ in range(int(model.max_leg_s / model.step_s)):
            step = _step_towards(pose, goal, speed, turn, model.step_s, k)
            if step is None:
                break
            chol = np.linalg.cholesky(increment_covariance(step, profile.motion_noise) * scale + 1e-18 * np.eye(3))
            u = np.array([step.dx_m, step.dy_m, step.dtheta_rad]) + chol @ rng.standard_normal(3)
            smap.predict(OdometryDelta(k, float(u[0]), float(u[1]), float(u[2]), model.step_s))
            pose = _moved(pose, step)
            sightings = _sightings(stored, pose, camera, model, rng, k)
            smap.update(sightings)
            x_m, y_m, theta_rad = smap.robot_pose()
            views.look(x_m, y_m, theta_rad + camera.middle_rad, camera.half_arc_rad)
            for obs in sightings:
                views.saw(obs.landmark_id, obs.range_m)
            k += 1
    views.explored = True  # the tour has visited every landmark of the place
    return smap.landmark_map("visit"), views


@dataclass(frozen=True)
class _SweptCamera:
    """The camera's horizontal view swept over the head's pan range, in the robot's frame: the
    arc's middle and half-width (rad), and the share of the sweep the camera sees at once."""

    middle_rad: float
    half_arc_rad: float
    share: float

    @classmethod
    def of(cls, profile: RobotProfile) -> _SweptCamera:
        half_fov = profile.camera.half_fov_rad
        pan_lo, pan_hi = profile.head.pan_limits_rad
        half_arc = min(half_fov + 0.5 * (pan_hi - pan_lo), math.pi)
        return cls(0.5 * (pan_lo + pan_hi), half_arc, min(1.0, half_fov / half_arc))


def _tour(landmarks_m: np.ndarray, start_m: np.ndarray, middle_m: np.ndarray, standoff_m: float
          ) -> list[np.ndarray]:
    """Viewpoints standoff_m in front of each landmark (towards the layout's middle, or the middle
    itself when nearer), nearest first from start_m."""
    towards = middle_m - landmarks_m
    dist = np.hypot(towards[:, 0], towards[:, 1])
    reach = np.minimum(standoff_m, dist)[:, None] / np.maximum(dist, 1e-9)[:, None]
    left = list(landmarks_m + towards * reach)
    order, here = [], start_m
    while left:
        i = int(np.argmin([np.hypot(*(p - here)) for p in left]))
        here = left.pop(i)
        order.append(here)
    return order


def _step_towards(pose: np.ndarray, goal_m: np.ndarray, speed_m_s: float, turn_rad_s: float, step_s: float,
                  stamp: int) -> OdometryDelta | None:
    """The true increment of one step towards goal_m: turn on the spot while it is more than 30°
    off the heading, else drive and steer; None once there."""
    d = goal_m - pose[:2]
    distance = math.hypot(d[0], d[1])
    if distance < 0.05:
        return None
    off = math.remainder(math.atan2(d[1], d[0]) - pose[2], 2.0 * math.pi)
    dtheta = max(-turn_rad_s * step_s, min(turn_rad_s * step_s, off))
    forward = 0.0 if abs(off) > math.radians(30.0) else min(speed_m_s * step_s, distance)
    return OdometryDelta(stamp, forward, 0.0, dtheta, step_s)


def _moved(pose: np.ndarray, step: OdometryDelta) -> np.ndarray:
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return np.array([pose[0] + c * step.dx_m - s * step.dy_m, pose[1] + s * step.dx_m + c * step.dy_m,
                     pose[2] + step.dtheta_rad])


def _sightings(stored: LandmarkMap, pose: np.ndarray, camera: _SweptCamera, model: VisitModel,
               rng: np.random.Generator, stamp: int) -> list[Observation]:
    d = stored.means_m - pose[:2]
    r = np.hypot(d[:, 0], d[:, 1])
    bearing = np.remainder(np.arctan2(d[:, 1], d[:, 0]) - pose[2] - camera.middle_rad + math.pi,
                           2.0 * math.pi) - math.pi
    seen = np.flatnonzero((r <= model.max_range_m) & (r > 0.05) & (np.abs(bearing) <= camera.half_arc_rad)
                          & (rng.random(len(stored)) < model.detect_probability * camera.share))
    out = []
    for i in seen:
        sr = model.range_floor_m + model.range_frac * float(r[i])
        z = (float(r[i]) + sr * rng.standard_normal(),
             float(bearing[i]) + camera.middle_rad + model.bearing_rad * rng.standard_normal())
        # A landmark whose class is not its id looks like the others of its class: the robot
        # sees the class only (an ambiguous observation) and its map must associate it.
        lid, cls = stored.ids[i], stored.classes[i]
        label, class_id = (cls, cls) if cls != lid else (lid, "")
        facing_rad, facing_var_rad2 = _facing_sighting(stored, int(i), d[i], model, rng)
        out.append(Observation(label, z[0], math.remainder(z[1], 2.0 * math.pi),
                               np.diag([sr * sr, model.bearing_rad**2]), stamp, class_id=class_id,
                               facing_rad=facing_rad, facing_var_rad2=facing_var_rad2))
    return out


def _facing_sighting(stored: LandmarkMap, i: int, d_m: np.ndarray, model: VisitModel,
                     rng: np.random.Generator) -> tuple[float, float]:
    """Landmark i's facing seen along d_m (robot → landmark, map frame, m), relative to the line
    of sight, and its variance (rad, rad²); NaN, NaN where the stored map knows no facing (module
    docstring)."""
    if not math.isfinite(stored.facing_rad[i]):
        return math.nan, math.nan
    view = math.remainder(math.atan2(-d_m[1], -d_m[0]) - stored.facing_rad[i], 2.0 * math.pi)
    sigma = model.facing_rad / max(math.cos(view), model.facing_rad / model.facing_max_rad)
    return math.remainder(-view + sigma * rng.standard_normal(), 2.0 * math.pi), sigma * sigma


def _record(truth: frozenset[int], estimate: EnvEstimate, index: MapIndex) -> VisitRecord:
    judged = tuple((r.env_id, r.log_lr, r.log_lr_twin) for r in estimate.ranking if math.isfinite(r.log_lr))
    return VisitRecord(truth, judged, tuple(int(k) for k in index.env_ids))


Visit = tuple[LandmarkMap, CameraViews]  # the map built on a visit, and where its camera looked


def simulate_environment(stored: LandmarkMap, env_id: int, visits: range, seed: int, profile: RobotProfile,
                         mapping: MappingParams, model: VisitModel) -> list[Visit]:
    """Simulated visits number `visits` of one environment, each seeded by (seed, env_id, number):
    the same visits however they are cut into jobs and whichever process runs them."""
    return [simulate_visit(stored, profile, mapping, model, np.random.default_rng([seed, env_id, k]))
            for k in visits]


def same_places(entries: Sequence[tuple[int, LandmarkMap]], params: IdentifyParams) -> dict[int, frozenset[int]]:
    """The maps of each environment's place: maps that fit another map of the database in every
    landmark they share, with none of their own missing from it (a second map of one place, such
    as a learned map beside a survey) are one place, and leave-one-out leaves the place out."""
    parent = {k: k for k, _ in entries}

    def root(k: int) -> int:
        while parent[k] != k:
            k = parent[k]
        return k

    strict = replace(params, twin_prior=0.0, twin_priors=())
    for k, m in entries:
        others = MapIndex.from_maps([(j, o) for j, o in entries if j != k])
        best = next((r for r in identify(m, others, strict).ranking if math.isfinite(r.log_lr)), None)
        if best is not None and not best.outliers and best.n_matched == len(m) and best.posterior > 0.5:
            parent[root(k)] = root(best.env_id)
    groups: dict[int, set[int]] = {}
    for k in parent:
        groups.setdefault(root(k), set()).add(k)
    return {k: frozenset(groups[root(k)]) for k in parent}


ScoredVisit = tuple[VisitRecord, VisitRecord, float]


def score_visits(entries: Sequence[tuple[int, LandmarkMap]], visits: dict[int, list[Visit]],
                 params: IdentifyParams, places: dict[int, frozenset[int]]) -> list[ScoredVisit]:
    """For each visit, in the order of `visits`: its record against the whole database, against
    the database without the place visited (all its maps), and the share of its landmarks in
    which the best other map differed."""
    full = MapIndex.from_maps(list(entries))
    return [scored for env_id, env_visits in visits.items()
            for scored in score_environment(entries, full, env_visits, params, places[env_id])]


def score_environment(entries: Sequence[tuple[int, LandmarkMap]], full: MapIndex, env_visits: Sequence[Visit],
                      params: IdentifyParams, place: frozenset[int]) -> list[ScoredVisit]:
    """`score_visits` of some visits of one environment, whose place is `place` (any share of
    its visits: the parts of a calibration spread over workers); full: the index of `entries`."""
    others = MapIndex.from_maps([(k, m) for k, m in entries if k not in place])
    out = []
    for current, views in env_visits:
        own = identify(current, full, params, views)
        new = identify(current, others, params, views)
        best = new.ranking[0] if new.ranking else None
        differ = ((len(best.outliers) + len(current) - best.n_matched) / max(len(current), 1)
                  if best is not None else 1.0)
        out.append((_record(place, own, full), _record(frozenset(), new, others), differ))
    return out


def twin_structure(new_visits: Sequence[tuple[VisitRecord, float]], env_ids: Sequence[int], epsilon: float
                   ) -> tuple[dict[int, float], dict[int, TwinForms], float]:
    """(ρ_j, the twin forms of each environment that has twin visits, δ of all) from leave-one-out
    visits and their differing shares (module docstring, step 1). Each share is kept within
    [2ε, 0.9], so that a twin stays a hypothesis apart from the room changed. (A map's median
    share, as the operating point also reports it, is `median_form`.)"""
    shares: dict[int, list[float]] = {k: [] for k in env_ids}
    for record, differ in new_visits:
        best = max(record.candidates, key=lambda c: c[2], default=None)
        # Better told as a twin of that map than as a place unlike any.
        if best is not None and best[2] > 0.0:
            shares[best[0]].append(float(np.clip(differ, 2.0 * epsilon, 0.9)))
    n_twin = sum(len(v) for v in shares.values())
    unlike = len(new_visits) - n_twin
    rho = {k: (len(v) + 1.0 / len(shares)) / (unlike + 1.0) for k, v in shares.items()}
    forms = {k: twin_forms_of(v) for k, v in shares.items() if v}
    everyone = [x for v in shares.values() for x in v]
    return rho, forms, float(np.median(everyone)) if everyone else 0.3


def median_form(forms: TwinForms) -> float:
    """The median δ of a map's twin forms (the smallest δ with at least half the weight up to it)."""
    deltas, weights = zip(*forms, strict=True)
    return float(deltas[int(np.searchsorted(np.cumsum(weights), 0.5 - 1e-12))])


def twin_forms_of(shares: Sequence[float]) -> TwinForms:
    """The twin forms (δ, weight) of one map from its twin visits' differing shares: each distinct
    share with the fraction of the visits that showed it, in increasing δ; beyond MAX_TWIN_FORMS
    distinct shares, the medians of MAX_TWIN_FORMS groups of about equal count (each weighing its
    group's fraction), which bounds the evidence's work per candidate."""
    values = np.sort(np.asarray(shares, dtype=float))
    distinct, counts = np.unique(values, return_counts=True)
    if distinct.size <= MAX_TWIN_FORMS:
        return tuple(zip(distinct.tolist(), (counts / values.size).tolist(), strict=True))
    groups = np.array_split(values, MAX_TWIN_FORMS)
    return tuple((float(np.median(g)), g.size / values.size) for g in groups)


def twin_priors_of(record: VisitRecord, params: IdentifyParams) -> dict[int, float]:
    """ρ_j of the maps a record was identified against (they do not change with τ)."""
    return dict(zip(record.stored, twin_prior_of(record.stored, params).tolist(), strict=True))


def posterior_of_truth(record: VisitRecord, params: IdentifyParams, rho: dict[int, float]
                       ) -> tuple[float, int | None, float]:
    """(posterior of the truth, best map's env id, its posterior) of a record under `params`, with
    the twin priors `rho` of its maps (twin_priors_of)."""
    if not record.candidates:
        return (0.0 if record.truth else 1.0), None, 0.0
    ids = [c[0] for c in record.candidates]
    post, p_new = posteriors(np.array([c[1] for c in record.candidates]),
                             np.array([c[2] for c in record.candidates]), np.array([rho[k] for k in ids]),
                             sum(rho.values()), len(record.stored), params.evidence)
    b = int(np.argmax(post))
    truth_p = float(sum(p for k, p in zip(ids, post, strict=True) if k in record.truth)) if record.truth else p_new
    return truth_p, ids[b], float(post[b])


def fit_operating_point(records: Sequence[VisitRecord], params: IdentifyParams, target_fa: float
                        ) -> tuple[float, float, float, float]:
    """(τ, acceptance posterior, false-accept rate, false-reject rate) (module docstring, 2–3)."""
    rhos = [twin_priors_of(r, params) for r in records]

    def log_loss(tau: float) -> float:
        p = replace(params, temperature=tau)
        return float(np.mean([min(-math.log(max(posterior_of_truth(r, p, rho)[0], 1e-300)), _MAX_LOG_LOSS)
                              for r, rho in zip(records, rhos, strict=True)]))
    tau = min(TEMPERATURES, key=log_loss)
    fitted = replace(params, temperature=tau)
    answers = [(r.truth, *posterior_of_truth(r, fitted, rho)[1:]) for r, rho in zip(records, rhos, strict=True)]
    is_new = np.array([not truth for truth, _, _ in answers], dtype=bool)
    posterior = np.array([p for *_, p in answers], dtype=float)
    named_right = np.array([best in truth for truth, best, _ in answers], dtype=bool)
    # Every wrong environment named is a false accept; visits of places the database lacks are
    # the ones the target speaks of. Among the thresholds that meet the target with the fewest
    # false rejects, the middle one: the widest margin on both sides (simulated visits are not
    # the field; a threshold at the edge of what they allow would be the first to fail there).
    grid = np.unique(np.clip(np.concatenate([posterior, [0.5, 1.0]]), 0.5, 1.0))

    def rates(accept: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(worst false-accept rate, false-accept rate of new places, false-reject rate) per threshold."""
        def share(flags: np.ndarray, among: np.ndarray) -> np.ndarray:
            # How many of `among` with the flag have a posterior at or above each threshold.
            values = np.sort(posterior[among & flags])
            above = values.size - np.searchsorted(values, accept, side="left")
            result: np.ndarray = above / max(int(among.sum()), 1)
            return result
        fa = share(np.ones_like(is_new), is_new)
        wrong = share(~named_right, ~is_new)
        fr = 1.0 - share(named_right, ~is_new)
        return np.maximum(fa, wrong), fa, fr

    worst, _, fr_all = rates(grid)
    feasible = worst <= target_fa
    if not feasible.any():
        return tau, 1.0, 0.0, 1.0
    tied = grid[feasible & (fr_all == fr_all[feasible].min())]
    accept = 0.5 * (tied[0] + tied[-1])
    _, fa_at, fr_at = rates(np.array([accept]))
    fa, fr = float(fa_at[0]), float(fr_at[0])
    return tau, float(accept), float(fa), float(fr)


Simulator = Callable[[list[int]], list[list[Visit]]]  # env ids → their visits
# (visits by env id, params, places) → score_visits of them
Scorer = Callable[[dict[int, list[Visit]], IdentifyParams, dict[int, frozenset[int]]], list[ScoredVisit]]


def calibrate(entries: Sequence[tuple[int, LandmarkMap]], profile: RobotProfile, mapping: MappingParams,
              params: IdentifyParams, visits: int, target_fa: float, seed: int, revision: int,
              model: VisitModel = VisitModel(), simulate_all: Simulator | None = None,
              score_all: Scorer | None = None) -> OperatingPoint:
    """The operating point of a database (module docstring). simulate_all maps env ids to their
    visits (e.g. over processes, with simulate_environment), score_all scores them (e.g. with
    score_environment); by default both run here."""
    maps = dict(entries)
    if len(maps) < 2:
        raise ValueError("calibration needs at least two stored environments (leave-one-out)")
    if simulate_all is None:
        def simulate_all(ids: list[int]) -> list[list[Visit]]:
            return [simulate_environment(maps[k], k, range(visits), seed, profile, mapping, model) for k in ids]
    if score_all is None:
        def score_all(visits: dict[int, list[Visit]], params: IdentifyParams, places: dict[int, frozenset[int]]
                      ) -> list[ScoredVisit]:
            return score_visits(entries, visits, params, places)
    ids = list(maps)
    simulated = dict(zip(ids, simulate_all(ids), strict=True))
    places = same_places(entries, params)
    first = score_all(simulated, params, places)
    rho, forms, delta = twin_structure([(new, differ) for _, new, differ in first], ids, params.change_probability)
    structured = replace(params, twin_prior=sum(rho.values()), twin_priors=tuple(rho.items()),
                         twin_difference=delta, twin_forms=tuple(forms.items()))
    # The twin ratios depend on δ: score the same visits again with the structure found.
    records = [r for own, new, _ in score_all(simulated, structured, places) for r in (own, new)]
    tau, accept, fa, fr = fit_operating_point(records, structured, target_fa)
    n_new = sum(not r.truth for r in records)
    return OperatingPoint(structured.twin_prior, delta, tau, accept, target_fa, fa, fr, len(records) - n_new,
                          n_new, revision, profile.name, {str(k): v for k, v in rho.items()},
                          {str(k): median_form(v) for k, v in forms.items()},
                          {str(k): [list(form) for form in v] for k, v in forms.items()})
