"""Choosing the decision's operating point from a database's own maps (`envid calibrate`).

A site's thresholds depend on how alike its rooms are, which no default can know. Calibration
learns it from the database: it simulates visits of every stored environment with the robot's
noise model — the real stochastic map on a simulated drive — and identifies each twice: against
the whole database (the answer should be that environment) and against the database without it
(leave-one-out: a place the database lacks, whose answer should be "unknown"). Then, in order:

1. The twin structure (agent/method/evidence.py): a leave-one-out visit better explained as a
   twin of some stored map than as a place unlike any (log_lr_twin > 0) is a twin visit. ρ, the
   twin prior, is the ratio of twin to unlike visits (with one pseudo-visit each, Laplace's rule);
   δ, the twin difference, the mean share of landmarks in which a twin visit differed from it.
2. The temperature τ that minimises the log loss of the posterior of the truth over all visits
   (the truth is the environment visited, or "new" for leave-one-out), on a grid: the model treats
   landmarks as independent, τ < 1 says how much they are not.
3. The acceptance posterior: the smallest value at which the leave-one-out visits accepted (false
   accepts) are at most the target rate; the false rejects at that value are reported beside it.

Simulated visit: the robot drives one lap of a circle around the middle of the stored layout at
`speed_m_s`, odometry every `step_s` with the profile's noise model scaled by a factor drawn
log-uniformly from `noise_scale_range` (the field is not the lab), and sees each landmark within
`max_range_m` at a step with probability `detect_probability`, with range σ = range_floor_m +
range_frac · r and bearing σ = bearing_rad. The same visits serve both identifications and both
scorings (before and after the twin structure is known).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np

from agent.method.evidence import posteriors
from agent.method.identify import IdentifyParams, MapIndex, identify
from agent.method.stochastic_map import MappingParams, StochasticMap
from agent.models.landmark_map import LandmarkMap
from agent.models.motion_model import increment_covariance
from agent.models.robot_profile import RobotProfile
from agent.runtime.operating_point import OperatingPoint
from agent.types import EnvEstimate, Observation, OdometryDelta

TEMPERATURES = (1.0, 0.7, 0.5, 0.35, 0.25, 0.18, 0.12, 0.08, 0.05)
_MAX_LOG_LOSS = 30.0  # −log of a posterior below e⁻³⁰ counts as 30: one absurd visit cannot rule


@dataclass(frozen=True)
class VisitModel:
    """How calibration simulates a visit (module docstring)."""

    max_range_m: float = 3.0
    range_floor_m: float = 0.01
    range_frac: float = 0.05
    bearing_rad: float = math.radians(1.0)
    detect_probability: float = 0.3
    speed_m_s: float = 0.2
    step_s: float = 0.1
    noise_scale_range: tuple[float, float] = (0.5, 2.0)


@dataclass(frozen=True)
class VisitRecord:
    """One identification of a simulated visit: which environment was visited (None: one the
    database lacked), and the estimate's ranking as (env_id, log_lr, log_lr_twin) of the judged
    candidates, with the number of stored maps."""

    truth: int | None
    candidates: tuple[tuple[int, float, float], ...]
    n_stored: int


def simulate_visit(stored: LandmarkMap, profile: RobotProfile, mapping: MappingParams, model: VisitModel,
                   rng: np.random.Generator) -> tuple[LandmarkMap, np.ndarray]:
    """The map built on one simulated visit of `stored`, and the robot's path (P, 2) in its frame."""
    centre = stored.means_m.mean(axis=0) if len(stored) else np.zeros(2)
    extent = np.ptp(stored.means_m, axis=0) if len(stored) else np.ones(2)
    radius = max(0.3, 0.3 * float(extent.min()))
    start = rng.uniform(0.0, 2.0 * math.pi)
    steps = max(8, int(2.0 * math.pi * radius / (model.speed_m_s * model.step_s)))
    dphi = 2.0 * math.pi / steps
    scale = math.exp(rng.uniform(*np.log(model.noise_scale_range)))
    smap = StochasticMap(profile.motion_noise, mapping)
    # True pose on the circle, heading along it (counter-clockwise).
    pose = np.array([centre[0] + radius * math.cos(start), centre[1] + radius * math.sin(start),
                     start + math.pi / 2.0])
    chord = 2.0 * radius * math.sin(dphi / 2.0)
    true_step = OdometryDelta(0, chord * math.cos(dphi / 2.0), chord * math.sin(dphi / 2.0), dphi, model.step_s)
    chol_q = np.linalg.cholesky(increment_covariance(true_step, profile.motion_noise) * scale
                                + 1e-18 * np.eye(3))
    path = []
    for k in range(steps):
        u = np.array([true_step.dx_m, true_step.dy_m, true_step.dtheta_rad]) + chol_q @ rng.standard_normal(3)
        smap.predict(OdometryDelta(k, float(u[0]), float(u[1]), float(u[2]), model.step_s))
        phi = start + (k + 1) * dphi
        pose = np.array([centre[0] + radius * math.cos(phi), centre[1] + radius * math.sin(phi), phi + math.pi / 2])
        smap.update(_sightings(stored, pose, model, rng, k))
        path.append(smap.robot_pose()[:2])
    return smap.landmark_map("visit"), np.array(path).reshape(-1, 2)


def _sightings(stored: LandmarkMap, pose: np.ndarray, model: VisitModel, rng: np.random.Generator,
               stamp: int) -> list[Observation]:
    d = stored.means_m - pose[:2]
    r = np.hypot(d[:, 0], d[:, 1])
    seen = np.flatnonzero((r <= model.max_range_m) & (r > 0.05)
                          & (rng.random(len(stored)) < model.detect_probability))
    out = []
    for i in seen:
        sr = model.range_floor_m + model.range_frac * float(r[i])
        bearing = math.atan2(d[i, 1], d[i, 0]) - pose[2]
        z = (float(r[i]) + sr * rng.standard_normal(), bearing + model.bearing_rad * rng.standard_normal())
        out.append(Observation(stored.ids[i], z[0], math.remainder(z[1], 2.0 * math.pi),
                               np.diag([sr * sr, model.bearing_rad**2]), stamp))
    return out


def _record(truth: int | None, estimate: EnvEstimate, n_stored: int) -> VisitRecord:
    judged = tuple((r.env_id, r.log_lr, r.log_lr_twin) for r in estimate.ranking if math.isfinite(r.log_lr))
    return VisitRecord(truth, judged, n_stored)


Visit = tuple[LandmarkMap, np.ndarray]  # the map built on a visit, and the path (P, 2)


def simulate_environment(stored: LandmarkMap, env_id: int, visits: range, seed: int, profile: RobotProfile,
                         mapping: MappingParams, model: VisitModel) -> list[Visit]:
    """Simulated visits number `visits` of one environment, each seeded by (seed, env_id, number):
    the same visits however they are cut into jobs and whichever process runs them."""
    return [simulate_visit(stored, profile, mapping, model, np.random.default_rng([seed, env_id, k]))
            for k in visits]


def score_visits(entries: Sequence[tuple[int, LandmarkMap]], visits: dict[int, list[Visit]],
                 params: IdentifyParams) -> list[tuple[VisitRecord, VisitRecord, float]]:
    """For each visit: its record against the whole database, against the database without the
    environment visited, and the share of its landmarks in which the best other map differed."""
    full = MapIndex.from_maps(list(entries))
    out = []
    for env_id, env_visits in visits.items():
        others = MapIndex.from_maps([(k, m) for k, m in entries if k != env_id])
        for current, path in env_visits:
            own = identify(current, full, params, path)
            new = identify(current, others, params, path)
            best = new.ranking[0] if new.ranking else None
            differ = ((len(best.outliers) + len(current) - best.n_matched) / max(len(current), 1)
                      if best is not None else 1.0)
            out.append((_record(env_id, own, len(full)), _record(None, new, len(others)), differ))
    return out


def twin_structure(new_visits: Sequence[tuple[VisitRecord, float]]) -> tuple[float, float]:
    """(ρ, δ) from leave-one-out visits and their differing shares (module docstring, step 1)."""
    twin = [differ for record, differ in new_visits
            if record.candidates and max(c[2] for c in record.candidates) > 0.0]
    rho = (len(twin) + 1.0) / (len(new_visits) - len(twin) + 1.0)
    delta = float(np.clip(np.mean(twin), 0.05, 0.9)) if twin else 0.3
    return rho, delta


def posterior_of_truth(record: VisitRecord, params: IdentifyParams) -> tuple[float, int | None, float]:
    """(posterior of the truth, best map's env id, its posterior) of a record under `params`."""
    if not record.candidates:
        return 1.0 if record.truth is None else 0.0, None, 0.0
    ids = [c[0] for c in record.candidates]
    post, p_new = posteriors(np.array([c[1] for c in record.candidates]),
                             np.array([c[2] for c in record.candidates]), record.n_stored, params.evidence)
    b = int(np.argmax(post))
    truth_p = p_new if record.truth is None else float(post[ids.index(record.truth)]) if record.truth in ids else 0.0
    return truth_p, ids[b], float(post[b])


def fit_operating_point(records: Sequence[VisitRecord], params: IdentifyParams, target_fa: float
                        ) -> tuple[float, float, float, float]:
    """(τ, acceptance posterior, false-accept rate, false-reject rate) (module docstring, 2–3)."""
    def log_loss(tau: float) -> float:
        p = replace(params, temperature=tau)
        return float(np.mean([min(-math.log(max(posterior_of_truth(r, p)[0], 1e-300)), _MAX_LOG_LOSS)
                              for r in records]))
    tau = min(TEMPERATURES, key=log_loss)
    fitted = replace(params, temperature=tau)
    answers = [(r.truth, *posterior_of_truth(r, fitted)[1:]) for r in records]
    new = [(best, p) for truth, best, p in answers if truth is None]
    own = [(truth, best, p) for truth, best, p in answers if truth is not None]
    # Every wrong environment named is a false accept; visits of places the database lacks are
    # the ones the target speaks of.
    for accept in np.unique(np.clip([p for *_, p in answers] + [0.5, 1.0], 0.5, 1.0)):
        fa = sum(p >= accept for _, p in new) / max(len(new), 1)
        wrong = sum(best != truth and p >= accept for truth, best, p in own) / max(len(own), 1)
        if fa <= target_fa and wrong <= target_fa:
            fr = sum(not (best == truth and p >= accept) for truth, best, p in own) / max(len(own), 1)
            return tau, float(accept), float(fa), float(fr)
    return tau, 1.0, 0.0, 1.0


Simulator = Callable[[list[int]], list[list[Visit]]]  # env ids → their visits


def calibrate(entries: Sequence[tuple[int, LandmarkMap]], profile: RobotProfile, mapping: MappingParams,
              params: IdentifyParams, visits: int, target_fa: float, seed: int, revision: int,
              model: VisitModel = VisitModel(), simulate_all: Simulator | None = None) -> OperatingPoint:
    """The operating point of a database (module docstring). simulate_all maps env ids to their
    visits (e.g. over processes, with simulate_environment); by default they run here."""
    maps = dict(entries)
    if len(maps) < 2:
        raise ValueError("calibration needs at least two stored environments (leave-one-out)")
    if simulate_all is None:
        def simulate_all(ids: list[int]) -> list[list[Visit]]:
            return [simulate_environment(maps[k], k, range(visits), seed, profile, mapping, model) for k in ids]
    ids = list(maps)
    simulated = dict(zip(ids, simulate_all(ids), strict=True))
    first = score_visits(entries, simulated, params)
    rho, delta = twin_structure([(new, differ) for _, new, differ in first])
    structured = replace(params, twin_prior=rho, twin_difference=delta)
    # The twin ratios depend on δ: score the same visits again with the structure found.
    records = [r for own, new, _ in score_visits(entries, simulated, structured) for r in (own, new)]
    tau, accept, fa, fr = fit_operating_point(records, structured, target_fa)
    n_new = sum(r.truth is None for r in records)
    return OperatingPoint(rho, delta, tau, accept, target_fa, fa, fr, len(records) - n_new, n_new, revision,
                          profile.name)
