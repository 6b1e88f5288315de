"""`envid calibrate --db DB`: fit the decision's operating point to a database's own maps.

Simulates visits of every stored environment with the robot's noise model, and leave-one-out
visits of environments the database lacks; learns how alike the rooms are (twin prior and
difference), the temperature of the evidence and the acceptance posterior for `--target-fa`;
stores them in the database with the false-accept and false-reject rates they reached
(agent/offline/calibration.py). The agent uses them by default from then on.
"""

from __future__ import annotations

import argparse
import hashlib
import math
from dataclasses import asdict, replace

import numpy as np

from agent.commands.executors import InProcess, add_executor_arguments, code_digest, executor_from_args
from agent.commands.journal import Journal
from agent.commands.parallel import JobCodec, JobRunner
from agent.errors import EnvidError
from agent.method.identify import IdentifyParams, MapIndex
from agent.method.views import CameraViews
from agent.models.landmark_map import LandmarkMap
from agent.models.robot_profile import RobotProfile, load_robot_profile
from agent.offline.calibration import (
    ScoredVisit,
    Visit,
    VisitModel,
    calibrate,
    score_environment,
    simulate_environment,
)
from agent.runtime.envdb import EnvDatabase
from agent.runtime.json_text import json_text, versioned
from agent.runtime.map_yaml import map_from_data, map_to_data
from agent.runtime.operating_point import OperatingPoint
from agent.runtime.settings import AgentConfig, load_agent_config

_VISITS_PER_JOB = 10


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("calibrate", help="fit the decision thresholds to a database (stored in it)",
                       description=__doc__)
    p.add_argument("--db", required=True, help="the environment database (the result is stored in it)")
    p.add_argument("--target-fa", type=float, default=0.01, metavar="F",
                   help="false-accept rate to reach on visits of places the database lacks (default 0.01)")
    p.add_argument("--robot", metavar="P", help="robot profile whose noise the visits have (default: the config's)")
    p.add_argument("--config", help="agent config (default configs/agent.yaml)")
    p.add_argument("--visits", type=int, metavar="K",
                   help="simulated visits per environment (default: enough for 3/F leave-one-out visits, >= 10)")
    p.add_argument("--seed", type=int, default=0, help="seed of the simulated visits (default 0)")
    p.add_argument("--max-range-m", type=float, default=VisitModel.max_range_m,
                   help="how far the robot sees landmarks on a simulated visit (default %(default)g m)")
    add_executor_arguments(p, default_jobs=1)
    p.add_argument("--results", metavar="FILE.jsonl",
                   help="stream the simulated visits to FILE as they finish (default DB.visits.jsonl)")
    p.add_argument("--resume", action="store_true",
                   help="take the visits the results file holds from an earlier, stopped run of the same calibration")
    p.add_argument("--dry-run", action="store_true", help="report the operating point without storing it")
    p.add_argument("--json", action="store_true", help="print the operating point as one JSON object")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    if not 0.0 < args.target_fa < 1.0:
        raise EnvidError(f"--target-fa must be between 0 and 1, got {args.target_fa:g}")
    if args.visits is not None and args.visits < 1:
        raise EnvidError(f"--visits must be at least 1, got {args.visits}")
    if not (args.max_range_m > 0 and math.isfinite(args.max_range_m)):
        raise EnvidError(f"--max-range-m must be a positive number, got {args.max_range_m:g}")
    config = load_agent_config(args.config)
    profile = load_robot_profile(args.robot or config.loop.robot)
    with EnvDatabase(args.db, create=False) as db:
        entries, revision = db.maps(), db.revision
    if len(entries) < 2:
        raise EnvidError(f"{args.db}: calibration needs at least two stored environments, found {len(entries)}")
    model = replace(VisitModel(), max_range_m=args.max_range_m)
    setting = {"db_maps": maps_digest(entries), "robot": profile.name, "config": config_digest(config),
               "envid_code": code_digest(),
               "target_fa": args.target_fa, "visits": args.visits, "seed": args.seed, "visit_model": asdict(model)}
    executor = executor_from_args(args)
    try:
        with Journal(args.results or f"{args.db}.visits.jsonl", "calibrate", setting, args.resume) as journal:
            point = fit_database(entries, profile, config, args.target_fa, visits=args.visits, seed=args.seed,
                                 model=model, runner=JobRunner(executor, journal), revision=revision)
    finally:
        executor.close()
    if not args.dry_run:
        with EnvDatabase(args.db, create=False) as db:
            if db.revision != revision:
                raise EnvidError(f"{args.db}: the maps changed during calibration; nothing was stored, run it again")
            db.store_operating_point(point)
    if args.json:
        print(json_text(versioned({"db": args.db, "stored": not args.dry_run, **point.as_dict()})))
        return 0
    print(f"{'dry run, not stored' if args.dry_run else 'stored in ' + args.db}: "
          f"twin prior {point.twin_prior:.3g}, twin difference {point.twin_difference:.2f}, "
          f"temperature {point.temperature:g}, accept posterior {point.accept_posterior:.4g}")
    print(f"on {point.visits_own} visits of stored and {point.visits_new} of held-out environments "
          f"(robot {point.robot}): false accept {100 * point.false_accept:.2f} % (target "
          f"{100 * point.target_fa:g} %), false reject {100 * point.false_reject:.2f} %")
    if point.visits_new < 3.0 / point.target_fa:
        print(f"note: {point.visits_new} held-out visits resolve a false-accept rate of about "
              f"{100 / max(point.visits_new, 1):.2g} % only; give --visits for a finer one")
    return 0


def fit_database(entries: list[tuple[int, LandmarkMap]], profile: RobotProfile, config: AgentConfig,
                 target_fa: float, *, visits: int | None = None, seed: int = 0, model: VisitModel | None = None,
                 runner: JobRunner | None = None, revision: int = 0, journal_as: str = "calibrate") -> OperatingPoint:
    """The operating point of a database of `entries` (agent/offline/calibration.py), its visits
    simulated by `runner` (default: here, journalled nowhere), journalled as `journal_as`/... ;
    `visits` per environment by default enough for 3 / target_fa leave-one-out visits in all, at
    least 10."""
    per_env = visits or max(10, math.ceil(3.0 / target_fa / len(entries)))
    model = model or VisitModel()
    runner = runner or JobRunner(InProcess())
    maps = dict(entries)
    codec: JobCodec[tuple[int, range], list[Visit]] = JobCodec(
        lambda job: f"{journal_as}/env{job[0]}/visits{job[1].start}-{job[1].stop}",
        lambda visits: [visit_to_data(v) for v in visits], lambda data: [visit_from_data(v) for v in data])

    def simulate_all(ids: list[int]) -> list[list[Visit]]:
        # Jobs of a few visits each, so that progress moves and processes share the work evenly;
        # the same visits whatever runs them (each is seeded by its own number).
        jobs = [(k, range(i, min(i + _VISITS_PER_JOB, per_env))) for k in ids
                for i in range(0, per_env, _VISITS_PER_JOB)]
        done = runner.map(_simulate_job, jobs, (maps, seed, profile, config.mapping, model),
                          "calibrate: simulated visits", units=lambda job: len(job[1]), codec=codec)
        return [[v for (k2, _), part in zip(jobs, done, strict=True) if k2 == k for v in part] for k in ids]

    full = MapIndex.from_maps(list(entries))  # built once, sent to each worker once per pass

    def score_all(visits: dict[int, list[Visit]], params: IdentifyParams, places: dict[int, frozenset[int]]
                  ) -> list[ScoredVisit]:
        # Spread as the simulation is: each worker scores a few visits of one environment.
        jobs = [(k, env_visits[i:i + _VISITS_PER_JOB]) for k, env_visits in visits.items()
                for i in range(0, len(env_visits), _VISITS_PER_JOB)]
        done = runner.map(_score_job, jobs, (entries, full, params, places), "calibrate: scored visits",
                          units=lambda job: len(job[1]))
        return [scored for part in done for scored in part]

    return calibrate(entries, profile, config.mapping, config.identify, per_env, target_fa, seed, revision,
                     model, simulate_all, score_all)


def _simulate_job(job: tuple[int, range], context: tuple) -> list:
    env_id, numbers = job
    maps, seed, profile, mapping, model = context
    return simulate_environment(maps[env_id], env_id, numbers, seed, profile, mapping, model)


def _score_job(job: tuple[int, list[Visit]], context: tuple) -> list[ScoredVisit]:
    env_id, visits = job
    entries, full, params, places = context
    return score_environment(entries, full, visits, params, places[env_id])


def visit_to_data(visit: Visit) -> dict:
    """A simulated visit as plain data (its map as a map file holds it, its camera's views)."""
    built, views = visit
    return {"map": map_to_data(built), "views": views.as_data()}


def visit_from_data(data: dict) -> Visit:
    """The visit `visit_to_data` wrote."""
    return map_from_data(data["map"], "a journalled visit"), CameraViews.from_data(data["views"])


def maps_digest(entries: list[tuple[int, LandmarkMap]]) -> str:
    """SHA-256 of a database's maps (ids, classes, numbers): whether two runs calibrate the same maps."""
    digest = hashlib.sha256()
    for env_id, m in entries:
        digest.update(json_text([env_id, m.ids, m.classes]).encode())
        for numbers in (m.means_m, m.covs_m2, m.facing_rad, m.facing_var_rad2):
            digest.update(np.ascontiguousarray(numbers, dtype="<f8").tobytes())
    return digest.hexdigest()


def config_digest(config: AgentConfig) -> str:
    """SHA-256 of the agent's configuration as its dataclasses hold it."""
    return hashlib.sha256(json_text(asdict(config), default=str).encode()).hexdigest()
