"""`envid eval SUITE`: the agent against the emulator over a suite of worlds and seeds.

Every visit runs in one process on simulated time (agent.commands.simulated_run); visits are spread over
`--jobs` processes. The stored maps are the worlds' true layouts with a stated covariance
(`--db-from truth`), or maps the agent learned on a first emulated visit of each world
(`--db-from learned`, as in the paper's AIBO experiment). With `--holdout`, each world is also
visited with its own map removed from the database, where the right answer is `unknown`.

Suite `mrclam` runs on real data instead: every robot's run of every UTIAS MRCLAM dataset in
`--data`, identified from its first `--minutes` against the datasets' surveyed layouts plus the
maps every robot learned (whole runs) of the OTHER datasets.

Landmarks that look alike: `--classes K` (suite random) gives every landmark one of K class
codes (K = 1: all alike), `--duplicates` (suite random) rooms in which some codes repeat, and
`--colour-classes` (suites paper-aibo, paper-sdr4x) every landmark its colour class (the set of
its colours); the emulator reports such landmarks as ones of their class it cannot tell apart
(agent/offline/evaluation.py, `Looks`). Suite `alike` visits the random suite's rooms in each
look in turn (unique ids, 6, 3 and 2 classes, all alike), each with a database and a calibration
of its own, and reports each look as a group (`conditions`), with the trade-off figure
alike_tradeoff.png: the landmarks mapped at the first right answer and the CPU time of one
identification, per look.

Suite `robust` visits the worlds of the suites named in `--conditions` (default
configs/eval_robust.yaml: the AIBO and SDR-4X worlds) under each of its odometry conditions,
where the TRUE odometry error differs from the robot profile's model (a scale on the noise,
drifting scale and heading-rate biases, slip bursts; drivers/emulator/odometry_faults.py).
Every seed is visited under every condition (the same draws, so conditions compare in pairs).

Suite `collinear` (agent/offline/evaluation.py, `collinear_worlds`) is rows of posts along one
wall, each room with a reversed-spacing twin that only the landmarks' facings tell apart; it
runs with facings by default: the stored maps carry each landmark's facing (sd FACING_SD_DEG, as
`envid db import-world`) and the emulator's smart camera reports facings (EMULATED_FACING_SIGMA_DEG).
`--facings` runs any other emulated suite so, `--no-facings` runs this one without (the failure
the facings fix: a held-out room taken for its twin by a half turn).

Every report has the calibration of the final confidence (ECE, Brier score, wrong answers at
confidence >= 0.99; agent.offline.evaluation.calibration says what is scored in each state),
the share of observations the map's gate refused, and a reliability diagram in `--out`. The
figures (Fig. 7 per world by name, Fig. 4 with the landmarks' entries, the reliability diagram)
need the `plots` extra (matplotlib); without it they are skipped with one line on stderr.
"""

from __future__ import annotations

import argparse
import hashlib
import math
import os
import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import TypeVar

import numpy as np

from agent.commands.calibrate import config_digest, fit_database
from agent.commands.db import FACING_SD_DEG
from agent.commands.executors import Executor, add_executor_arguments, code_digest, executor_from_args
from agent.commands.figures import plots_available
from agent.commands.journal import Journal
from agent.commands.parallel import JobCodec, JobRunner
from agent.config_files import CONFIG_DIR, Section, load_yaml
from agent.errors import ConfigError
from agent.method.identify import METHODS
from agent.method.stochastic_map import MappingParams
from agent.models.landmark_map import LandmarkMap
from agent.models.robot_profile import load_robot_profile
from agent.models.world import World
from agent.offline.calibration_metrics import ReliabilityBin
from agent.offline.evaluation import ALIKE_LOOKS, Looks, RunScore, by_condition, map_errors, suite_worlds, summary
from agent.runtime.envdb import EnvDatabase
from agent.runtime.json_text import json_text, versioned
from agent.runtime.map_yaml import map_from_data, map_to_data
from agent.runtime.operating_point import OperatingPoint
from agent.runtime.settings import AgentConfig, load_agent_config
from agent.types import EnvEstimate
from drivers.emulator.odometry_faults import OdometryFaults
from drivers.emulator.scenario import EmulatorConfig, Mode, load_odometry_faults

#: Noise of the facings the emulated smart camera reports with facings on (σ_f of a face seen
#: squarely, degrees; drivers/emulator/sensors.py): the median facing error the detector is held to
#: on rendered frames, so that the smart camera measures no better than the camera it stands for.
EMULATED_FACING_SIGMA_DEG = 5.0
#: Suites run with facings unless --no-facings: those whose rooms only the facings tell apart.
FACING_SUITES = ("collinear",)

_Job = TypeVar("_Job")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("eval", help="evaluate identification against the emulator", description=__doc__)
    p.add_argument("suite", metavar="SUITE",
                   help="paper-aibo, paper-sdr4x, random, overlap, collinear (rows of posts with reversed-spacing "
                        "twins), a folder of world files, mrclam (real data), robust (odometry faults, see "
                        "--conditions) or alike (the random rooms with unique ids, 6, 3, 2 classes and all alike)")
    p.add_argument("--worlds", type=int, default=100, metavar="N",
                   help="number of worlds of the random, overlap and collinear suites")
    p.add_argument("--seeds", type=int, metavar="K",
                   help="visits per world (and condition); default 3, suite robust: the conditions file's")
    p.add_argument("--classes", type=int, metavar="K",
                   help="suite random: every landmark shows one of K class codes (1, 2, 3 or 6; 1: all alike)")
    p.add_argument("--duplicates", action="store_true",
                   help="suite random: each room of n landmarks shows codes drawn from n - 1 of its own")
    p.add_argument("--colour-classes", action="store_true",
                   help="suites paper-aibo, paper-sdr4x: every landmark shows its colour class (its colours, "
                        "in no order)")
    p.add_argument("--facings", action=argparse.BooleanOptionalAction,
                   help="stored maps carry the landmarks' facings and the emulator reports them (default: on for "
                        "suite collinear, off for the others; not for mrclam)")
    p.add_argument("--holdout", action="store_true",
                   help="also visit each world with its own map removed (the right answer is unknown)")
    p.add_argument("--method", choices=METHODS, help="matching method (default from the config)")
    p.add_argument("--db-from", choices=("truth", "learned"), default="truth",
                   help=f"stored maps: the true layouts (sigma {TRUTH_SIGMA_M} m) or maps learned on a first visit")
    p.add_argument("--mode", choices=("observations", "frames"), default="observations",
                   help="the emulator's smart camera (default, fast) or rendered camera frames")
    p.add_argument("--duration-s", type=float, default=150.0,
                   help="longest visit in simulated seconds (default 150); a visit ends 2 s after the "
                        "agent took exploration as finished, as the paper's robot walked until all were seen")
    add_executor_arguments(p, default_jobs=os.cpu_count() or 1)
    p.add_argument("--results", metavar="FILE.jsonl",
                   help="stream every finished visit (and learned map, calibration visit) to FILE (default "
                        "DIR/visits.jsonl of --out)")
    p.add_argument("--resume", action="store_true",
                   help="take what the results file holds from an earlier, stopped run with the same arguments; "
                        "run only the rest")
    p.add_argument("--config", help="agent config (default configs/agent.yaml)")
    p.add_argument("--out", default="envid-eval", metavar="DIR", help="folder for the plots (default envid-eval)")
    p.add_argument("--json", action="store_true", help="print the report as one JSON object")
    p.add_argument("--data", default="../shared/data/mrclam", metavar="DIR",
                   help="suite mrclam: the folder of the UTIAS MRCLAM datasets (Dataset1, Dataset6, ...)")
    p.add_argument("--minutes", type=float, default=2.0, help="suite mrclam: minutes of each run to identify from")
    p.add_argument("--target-fa", type=float, default=0.01, metavar="F",
                   help="calibrate each database for this false-accept rate before the visits (default 0.01)")
    p.add_argument("--no-calibrate", action="store_true",
                   help="visit with the config's decision parameters, as an uncalibrated database would")
    p.add_argument("--conditions", default=str(CONFIG_DIR / "eval_robust.yaml"), metavar="FILE",
                   help="suite robust: the suites, seeds and odometry conditions (default configs/eval_robust.yaml)")
    p.set_defaults(run=run)


DEFAULT_SEEDS = 3
#: σ (m) of the stored maps made from the worlds' true layouts (--db-from truth), and of the truth
#: a visit's map errors are counted against.
TRUTH_SIGMA_M = 0.05
#: Suites whose visits come in named groups (report key `conditions`): odometry conditions, looks.
GROUPED_SUITES = ("robust", "alike")


@dataclass(frozen=True)
class Group:
    """Worlds visited with one emulator setting against one database of their stored maps.

    condition: the robustness suite's name of the odometry condition (None outside it).
    """

    condition: str | None
    worlds: list[World]
    emulator: EmulatorConfig
    stored: list[LandmarkMap] | None = None
    point: OperatingPoint | None = None


@dataclass(frozen=True)
class Job:
    """One visit: world index in its group, seed, whether its own map is held out, the group."""

    world: int
    seed: int
    holdout: bool
    keep_timeline: bool
    group: int = 0


#: Arguments that do not change a run's results: where it runs, where it writes, how it prints.
_NOT_SETTING = frozenset({"jobs", "ray", "results", "resume", "out", "json"})


def run(args: argparse.Namespace) -> int:
    config = load_agent_config(args.config)
    if args.method:
        config = replace(config, identify=replace(config.identify, method=args.method))
    if args.seeds is not None and args.seeds < 1:
        raise ConfigError("--seeds", str(args.seeds), "expected a whole number >= 1")
    looks = Looks(args.classes, args.duplicates, args.colour_classes)
    if args.suite in ("mrclam", "robust", "alike") and not looks.unique:
        raise ConfigError(args.suite, "", "--classes, --duplicates and --colour-classes are for the "
                                          "random and paper suites")
    if args.suite == "mrclam" and args.facings:
        raise ConfigError("--facings", "", "the MRCLAM runs carry no facings")
    setting = {k: v for k, v in sorted(vars(args).items())
               if k not in _NOT_SETTING and isinstance(v, (str, int, float, bool, type(None)))}
    setting["config"] = config_digest(config)
    setting["envid_code"] = code_digest()  # results of other code are not this run's
    if args.suite == "robust" and Path(args.conditions).is_file():  # (a missing one is robust_groups' error)
        setting["conditions_sha256"] = hashlib.sha256(Path(args.conditions).read_bytes()).hexdigest()
    executor = executor_from_args(args)
    try:
        with Journal(args.results or Path(args.out) / "visits.jsonl", "eval", setting, args.resume) as journal:
            runner = JobRunner(executor, journal)
            return run_mrclam(args, config, runner) if args.suite == "mrclam" else run_emulated(args, config, runner)
    finally:
        executor.close()


def run_emulated(args: argparse.Namespace, config: AgentConfig, runner: JobRunner) -> int:
    """The report of `run` over emulated visits (see the module docstring)."""
    looks = Looks(args.classes, args.duplicates, args.colour_classes)
    facings = args.facings if args.facings is not None else args.suite in FACING_SUITES
    started = time.monotonic()
    if args.suite == "robust":
        groups, file_seeds, faults = robust_groups(args.conditions, args.worlds, args.mode)
    elif args.suite == "alike":
        groups, file_seeds, faults = [Group(name, suite_worlds("random", args.worlds, looks=suite_looks),
                                            EmulatorConfig(mode=args.mode))
                                      for name, suite_looks in ALIKE_LOOKS], DEFAULT_SEEDS, {}
    else:
        groups, file_seeds, faults = [Group(None, suite_worlds(args.suite, args.worlds, looks=looks),
                                            EmulatorConfig(mode=args.mode))], DEFAULT_SEEDS, {}
    seeds = args.seeds or file_seeds
    if facings:
        groups = [replace(g, emulator=with_facings(g.emulator)) for g in groups]
    facing_sd_rad = math.radians(FACING_SD_DEG) if facings else None
    groups = [replace(g, stored=learned_maps(g, k, args, config, runner) if args.db_from == "learned" else
                      [w.as_map(TRUTH_SIGMA_M, facing_sd_rad=facing_sd_rad) for w in g.worlds])
              for k, g in enumerate(groups)]
    groups = _calibrated(groups, args, config, runner)
    timelines = args.suite not in GROUPED_SUITES
    jobs = [Job(i, s, False, timelines and s == 0, k)
            for k, g in enumerate(groups) for i in range(len(g.worlds)) for s in range(seeds)]
    if args.holdout:
        jobs += [Job(i, s, True, False, k) for k, g in enumerate(groups) for i in range(len(g.worlds))
                 for s in range(seeds)]
    results = runner.map(_visit_job, jobs, (groups, config, args.duration_s), "eval", codec=VISIT_CODEC)
    executed = executor_report(runner.executor)
    runs = [r for r, _ in results]
    worlds = sorted({w.name for g in groups for w in g.worlds})
    report = {"suite": args.suite, "method": config.identify.method, "db_from": args.db_from, "mode": args.mode,
              "seeds": seeds, "worlds": len(worlds), "classes": looks.classes, "duplicates": looks.duplicates,
              "colour_classes": looks.colour_classes, "facings": facings, **runs_json(runs), **summary(runs),
              "calibrated_operating_points": _points_report(groups), "wall_s": round(time.monotonic() - started, 1),
              "executor": executed}
    out = Path(args.out)
    if args.suite == "robust":
        report["conditions"] = [{**c, "odometry_faults": faults[c["condition"]]} for c in by_condition(runs)]
    elif args.suite == "alike":
        report["conditions"] = by_condition(runs)
    if plots_available(FIGURES):
        if args.suite not in GROUPED_SUITES:
            draw(results, groups[0].worlds, out, args.suite)
        if args.suite == "alike":
            draw_tradeoff(report, out)
        draw_reliability(report, out)
    if args.json:
        print(json_text(versioned(report)))
    else:
        print_report(report)
    return 0


def with_facings(emulator: EmulatorConfig) -> EmulatorConfig:
    """`emulator` with its smart camera reporting facings (EMULATED_FACING_SIGMA_DEG)."""
    return replace(emulator, sensor=replace(emulator.sensor, facing_sigma_rad=math.radians(EMULATED_FACING_SIGMA_DEG)))


def robust_groups(path: str, n_worlds: int, mode: Mode) -> tuple[list[Group], int, dict[str, dict]]:
    """The robustness suite of a conditions file: one group per condition and suite, the
    file's seeds, and each condition's odometry faults (SI units, for the report).

    File keys: `suites` (suite names, as for `envid eval`), `seeds` (visits per world and
    condition) and `conditions` (name → the `odometry_faults` keys of an emulator config).
    """
    top = Section(load_yaml(path) or {}, path)
    suites = top.raw("suites")
    if not (isinstance(suites, list) and suites and all(isinstance(x, str) for x in suites)):
        raise top.error("suites", "expected a non-empty list of suite names")
    seeds = top.int("seeds", DEFAULT_SEEDS, min=1)
    table = top.section("conditions")
    conditions: dict[str, OdometryFaults] = {}
    for name in map(str, list(table.data)):
        sub = Section(table.raw(name) or {}, path, table.key(name))  # `name:` alone is the truth
        conditions[name] = load_odometry_faults(sub)
        sub.done()
    table.done()
    top.done()
    if not conditions:
        raise top.error("conditions", "expected at least one condition")
    worlds = [suite_worlds(s, n_worlds) for s in suites]
    groups = [Group(name, ws, EmulatorConfig(mode=mode, odometry_faults=faults))
              for name, faults in conditions.items() for ws in worlds]
    return groups, seeds, {name: asdict(f) for name, f in conditions.items()}


def _calibrated(groups: list[Group], args: argparse.Namespace, config: AgentConfig, runner: JobRunner) -> list[Group]:
    """Each group with the operating point `envid calibrate` gives its database (groups with the
    same maps and robot share one fit), unless --no-calibrate."""
    if args.no_calibrate:
        return groups
    fitted: dict[tuple, OperatingPoint] = {}
    out = []
    for g in groups:
        stored = g.stored or []
        robot = g.worlds[0].robot if g.worlds else config.loop.robot
        key = (robot, tuple((m.ids, m.means_m.tobytes()) for m in stored))
        if key not in fitted and len(stored) >= 2:
            fitted[key] = fit_database(list(enumerate(stored, start=1)), load_robot_profile(robot), config,
                                       args.target_fa, seed=7, runner=runner, journal_as=f"calibrate{len(fitted)}")
        out.append(replace(g, point=fitted.get(key)))
    return out


def _points_report(groups: list[Group]) -> list[dict]:
    return [{"condition": g.condition, **g.point.as_dict()} for g in groups if g.point is not None]


def learned_maps(group: Group, k: int, args: argparse.Namespace, config: AgentConfig,
                 runner: JobRunner) -> list[LandmarkMap]:
    """One first visit per world of group k (seeds of their own, the group's emulator setting)
    whose final map becomes the stored map."""
    jobs = [Job(i, 1000 + i, False, False, k) for i in range(len(group.worlds))]
    codec: JobCodec[Job, LandmarkMap] = learned_map_codec(lambda job: f"learn/{job.group}/{job.world}")
    maps = runner.map(_learn_job, jobs, (group, config, args.duration_s), "learning", codec=codec)
    return [m.with_name(w.name) for m, w in zip(maps, group.worlds, strict=True)]


def learned_map_codec(key: Callable[[_Job], str]) -> JobCodec[_Job, LandmarkMap]:
    """The results file's codec of jobs that learn a map (keyed by `key`): the map as a map file holds it."""
    return JobCodec(key, map_to_data, lambda data: map_from_data(data, "a journalled learned map"))


#: The measurements of the machine in a RunScore: reported beside the runs (`runs_cpu`), not in
#: them, so that the runs are the same bytes whichever executor ran them and however busy it was.
CPU_FIELDS = ("identify_cpu_ms", "identify_cpu_ms_max")


def run_json(run: RunScore) -> dict:
    """One run of the report in the shared names (docs/schema/eval.json): `env` is the environment
    named, null unless `state` is identified (the score's `answer` is that name or the state)."""
    data = asdict(run)
    answer = data.pop("answer")
    for name in CPU_FIELDS:
        del data[name]
    return {**data, "env": answer if run.state == "identified" else None}


def runs_json(runs: list[RunScore]) -> dict:
    """The report's `runs`, and `runs_cpu`: each run's identification CPU times, in the same order."""
    return {"runs": [run_json(r) for r in runs],
            "runs_cpu": [{name: getattr(r, name) for name in CPU_FIELDS} for r in runs]}


def executor_report(executor: Executor) -> dict:
    """What ran the visits (docs/schema/eval.json `executor`): its kind and workers, and the
    books of its last run (the visits; those a resumed run took from the results file excluded)."""
    books = executor.accounts
    overhead = books.overhead_ms_per_job()
    return {"kind": executor.kind, "workers": executor.workers, "visits_run": books.jobs,
            "wall_s": round(books.wall_s, 3), "busy_s": round(sum(books.busy_s.values()), 3),
            "busy_cpu_s": round(books.cpu_s, 3),
            "visits_per_s": round(books.jobs / books.wall_s, 3) if books.wall_s > 0 else None,
            "overhead_ms_per_visit": round(overhead, 2) if overhead is not None else None,
            "start_s": round(executor.start_s, 3)}


def _encode_visit(result: tuple[RunScore, dict | None]) -> dict:
    score, timeline = result
    return {"run": asdict(score), "timeline": timeline}


def _decode_visit(data: dict) -> tuple[RunScore, dict | None]:
    return RunScore(**data["run"]), data["timeline"]


def _visit_key(job: Job) -> str:
    return f"visit/{job.group}/{job.world}/{job.seed}/{'holdout' if job.holdout else 'own'}"


VISIT_CODEC: JobCodec[Job, tuple[RunScore, dict | None]] = JobCodec(_visit_key, _encode_visit, _decode_visit)


def _answer(estimate: EnvEstimate) -> str:
    """What a run answered: the environment's name when identified, else the state."""
    if estimate.state == "identified" and estimate.env_name is not None:
        return estimate.env_name
    return estimate.state


def _learn_job(job: Job, context: tuple) -> LandmarkMap:
    from agent.commands.simulated_run import visit

    group, config, duration_s = context
    world = group.worlds[job.world]
    with tempfile.TemporaryDirectory() as tmp, EnvDatabase(Path(tmp) / "empty.db") as db:
        result = visit(world, load_robot_profile(world.robot), config, db, job.seed, duration_s,
                       group.emulator, stop_after_finish_s=2.0)
    return result.final_map


def _visit_job(job: Job, context: tuple) -> tuple[RunScore, dict | None]:
    from agent.commands.simulated_run import visit

    groups, config, duration_s = context
    group: Group = groups[job.group]
    world = group.worlds[job.world]
    stored = group.stored or []
    # A database of the worker's own, on its own machine's disk (a cluster's workers share none).
    with tempfile.TemporaryDirectory(prefix="envid-visit-") as tmp, EnvDatabase(Path(tmp) / "visit.db") as db:
        ids = db.store_many(stored)  # every map, then the held-out one removed: ids stay the site's
        if group.point is not None:
            db.store_operating_point(replace(group.point, revision=db.revision))
        if job.holdout:
            db.delete(ids[job.world])
        result = visit(world, load_robot_profile(world.robot), config, db, job.seed, duration_s,
                       group.emulator, stop_after_finish_s=2.0)
    final = result.final
    lasting = None if job.holdout else result.first_lasting(world.name)
    first = None if job.holdout else result.first_right(world.name)
    answer = _answer(final)
    correct = final.state != "identified" if job.holdout else answer == world.name
    health = result.map_health
    score = RunScore(world.name, job.seed, job.holdout, final.state, answer, round(final.confidence, 4), correct,
                     lasting.n_landmarks if lasting else None, round(lasting.t_s, 2) if lasting else None,
                     _finite(final.score), _finite(final.second_score),
                     health.rejected if health else None, health.updates if health else None, group.condition,
                     health.inflated if health else None, first.n_landmarks if first else None,
                     **_cpu_ms(result.identify_cpu_ms), map_landmarks=len(result.final_map),
                     map_errors=map_errors(result.final_map, world.as_map(TRUTH_SIGMA_M)))
    timeline = None
    if job.keep_timeline:
        names = sorted({r.env_name for e in result.timeline for r in e.estimate.ranking})
        timeline = {"t_s": [e.t_s for e in result.timeline], "n_landmarks": [e.n_landmarks for e in result.timeline],
                    "residual_m": {n: [next((r.residual_m for r in e.estimate.ranking if r.env_name == n), None)
                                       for e in result.timeline] for n in names}}
    return score, timeline


def _cpu_ms(times_ms: list[float]) -> dict:
    """The RunScore fields of a visit's identification CPU times (ms)."""
    return {"identifications": len(times_ms),
            "identify_cpu_ms": round(float(np.mean(times_ms)), 3) if times_ms else None,
            "identify_cpu_ms_max": round(max(times_ms), 3) if times_ms else None}


def _finite(x: float) -> float | None:
    return round(float(x), 4) if np.isfinite(x) else None


FIGURES = "fig7_scores.png, fig4_*.png, reliability*.png, alike_tradeoff.png"


def draw(results: list[tuple[RunScore, dict | None]], worlds: list[World], out: Path, suite: str) -> None:
    """Fig. 7 (best and second-best error per world, named on the x axis) and Fig. 4 (residual of
    every stored map over time, the landmarks' entries circled on the right map's curve) for the
    first seed of up to six worlds."""
    from agent.offline.plots import entry_marks, series_figure

    out.mkdir(parents=True, exist_ok=True)
    known = [r for r, _ in results if not r.holdout]
    names = [w.name for w in worlds]
    best = np.array([np.median([r.score for r in known if r.world == n and r.score is not None] or [np.nan])
                     for n in names])
    second = np.array([np.median([r.second_score for r in known if r.world == n and r.second_score is not None]
                                 or [np.nan]) for n in names])
    figure = series_figure(np.arange(len(names), dtype=float), {"best": best, "second best": second},
                           f"{suite}: best and second-best error W per world (median over seeds)", "W",
                           x_label="world", x_tick_labels=names)
    figure.savefig(out / "fig7_scores.png")
    shown = [(r, t) for r, t in results if t is not None][:6]
    for r, t in shown:
        series = {n: np.array([np.nan if v is None else v for v in vals], float)
                  for n, vals in t["residual_m"].items()}
        if len(series) > 8:  # the stored maps that came closest
            series = dict(sorted(series.items(), key=lambda kv: np.nanmin(kv[1]))[:8])
        figure = series_figure(np.array(t["t_s"]), series, f"{r.world}: mean residual of every stored map",
                               "residual [m]", marks=entry_marks(t["t_s"], t["n_landmarks"]), marks_on=r.world)
        figure.savefig(out / f"fig4_{r.world}.png")


def draw_tradeoff(report: dict, out: Path) -> None:
    """alike_tradeoff.png: per look, the landmarks mapped at the first right answer and the CPU
    time of one identification."""
    from agent.offline.plots import tradeoff_figure

    out.mkdir(parents=True, exist_ok=True)
    tradeoff_figure(report["conditions"], f"landmarks that look alike: {report['worlds']} random rooms").savefig(
        out / "alike_tradeoff.png")


def draw_reliability(report: dict, out: Path) -> None:
    """reliability.png over every run of the report; with conditions, one per condition too."""
    from agent.offline.plots import reliability_figure

    out.mkdir(parents=True, exist_ok=True)
    parts = [("", report)] + [(f"_{c['condition']}", c) for c in report.get("conditions", [])]
    for suffix, part in parts:
        bins = [ReliabilityBin(**b) for b in part["reliability"]]
        what = report["suite"] + (f" {suffix[1:]}" if suffix else "")
        ece = "-" if part["ece"] is None else f"{part['ece']:.3f}"
        reliability_figure(bins, f"{what}: reliability of the confidence (ECE {ece})").savefig(
            out / f"reliability{suffix}.png")


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.1f}%"


def _calibration_line(part: dict) -> str:
    def num(x):
        return "-" if x is None else f"{x:.3f}"

    return (f"calibration: ECE {num(part['ece'])}, Brier {num(part['brier'])}, "
            f"{part['confident_wrong']} wrong at confidence >= 0.99 ({part['calibrated_runs']} answers, "
            f"{part['calibration_excluded']} undefined left out); gated share {_pct(part['gated_share'])} "
            f"(worst run {_pct(part['gated_share_max'])}), inflated {_pct(part['inflated_share'])}")


def print_report(report: dict) -> None:
    pct = _pct

    k = report.get("classes")
    looks = ", ".join(part for part, on in ((f"{k} class{'' if k == 1 else 'es'}", k),
                                            ("duplicate codes", report.get("duplicates")),
                                            ("colour classes", report.get("colour_classes")),
                                            ("facings", report.get("facings"))) if on)
    print(f"suite {report['suite']}{f' ({looks})' if looks else ''}, method {report['method']}, maps from "
          f"{report['db_from']}, {report['worlds']} worlds x {report['seeds']} seeds, {report['wall_s']} s")
    print(f"accuracy {pct(report['accuracy'])} (known worlds {pct(report['accuracy_known'])}), "
          f"false accept {pct(report['false_accept'])}, false reject {pct(report['false_reject'])}")
    if report["median_time_to_correct_s"] is None:
        print(f"no visit reached a lasting right answer; smallest second/best gap {report['min_gap']}")
    else:
        print(f"median time to a lasting right answer {report['median_time_to_correct_s']} s, at "
              f"{report['median_landmarks_at_correct']} landmarks; smallest second/best gap {report['min_gap']}")
    first = report["median_landmarks_at_first_correct"]
    cpu = report["identify_cpu_ms"]
    timing = "not timed" if cpu is None else f"{cpu:.3f} ms CPU (mean), {report['identify_cpu_ms_max']:.3f} ms longest"
    print(f"first right answer at {'-' if first is None else first} landmarks (median); identification {timing}")
    if report.get("map_error_share") is not None:
        print(f"map errors (landmarks the true layout does not explain): {pct(report['map_error_share'])}")
    if report["false_accept"] is not None:
        print("operating points: " + ", ".join(
            f"max_score {p['max_score']:g}: FA {pct(p['false_accept'])} FR {pct(p['false_reject'])}"
            for p in report["operating_points"]))
    print(_calibration_line(report))
    if "conditions" in report:
        print(f"{'condition':<14} {'runs':>5} {'right':>7} {'FA':>6} {'FR':>6} {'gated':>6} {'worst':>6} "
              f"{'infl.':>6} {'ECE':>6} {'Brier':>6} {'wrong>=.99':>10} {'first lm':>8} {'ms/id':>7}")
        for c in report["conditions"]:
            ece = "-" if c["ece"] is None else f"{c['ece']:.3f}"
            brier = "-" if c["brier"] is None else f"{c['brier']:.3f}"
            first_lm = c["median_landmarks_at_first_correct"]
            ms = "-" if c["identify_cpu_ms"] is None else f"{c['identify_cpu_ms']:.2f}"
            print(f"{c['condition']:<14} {c['runs']:>5} {pct(c['accuracy']):>7} {pct(c['false_accept']):>6} "
                  f"{pct(c['false_reject']):>6} {pct(c['gated_share']):>6} {pct(c['gated_share_max']):>6} "
                  f"{pct(c['inflated_share']):>6} {ece:>6} {brier:>6} {c['confident_wrong']:>10} "
                  f"{'-' if first_lm is None else first_lm:>8} {ms:>7}")
    wrong = [r for r in report["runs"] if not r["correct"]]
    for r in wrong[:20]:
        under = f" [{r['condition']}]" if r.get("condition") else ""
        print(f"  wrong: {r['world']} seed {r['seed']}{' (held out)' if r['holdout'] else ''}{under}: "
              f"{r['env'] or r['state']} (confidence {r['confidence']})")


def run_mrclam(args: argparse.Namespace, config: AgentConfig, runner: JobRunner) -> int:
    """The report of `run` over real MRCLAM runs (see the module docstring)."""
    from agent.offline import mrclam

    started = time.monotonic()
    folders = sorted(p for p in Path(args.data).glob("Dataset*") if p.is_dir())
    if not folders:
        raise ConfigError(args.data, "", "no MRCLAM Dataset* folders here")
    datasets = {f.name: mrclam.read_dataset(f) for f in folders}
    jobs = [(str(f), k) for f in folders for k in range(1, 6)]
    learn_codec: JobCodec[tuple[str, int], LandmarkMap] = learned_map_codec(
        lambda job: f"learn/{Path(job[0]).name}/{job[1]}")
    learned = dict(zip(jobs, runner.map(_mrclam_learn_job, jobs, config.mapping, "learning", codec=learn_codec),
                       strict=True))
    params = {}
    for name in datasets:
        stored = _mrclam_stored(datasets, learned, name)
        params[name] = config.identify if args.no_calibrate else fit_database(
            stored, load_robot_profile("mrclam"), config, args.target_fa, seed=7, runner=runner,
            journal_as=f"calibrate/{name}").apply(config.identify)[0]
    context = (datasets, learned, params, args.minutes, config.mapping)
    codec: JobCodec[tuple[str, int], RunScore] = JobCodec(lambda job: f"visit/{Path(job[0]).name}/{job[1]}", asdict,
                                                          lambda data: RunScore(**data))
    runs = runner.map(_mrclam_identify_job, jobs, context, "eval", codec=codec)
    report = {"suite": "mrclam", "method": config.identify.method, "db_from": "truth+learned-other",
              "minutes": args.minutes, **runs_json(runs), **summary(runs),
              "wall_s": round(time.monotonic() - started, 1), "executor": executor_report(runner.executor)}
    if plots_available("reliability.png"):
        draw_reliability(report, Path(args.out))
    if args.json:
        print(json_text(versioned(report)))
    else:
        print_report({**report, "worlds": len(folders), "seeds": 5})
    return 0


def _mrclam_stored(datasets: dict, learned: dict, name: str) -> list[tuple[int, LandmarkMap]]:
    """The database a run of dataset `name` is identified against: every surveyed layout, and
    the maps the robots learned of the other datasets."""
    stored = [d.truth_map(f"truth-{n}") for n, d in datasets.items()]
    stored += [m for (f, _), m in learned.items() if Path(f).name != name]
    return list(enumerate(stored, start=1))


def _mrclam_learn_job(job: tuple[str, int], mapping: MappingParams) -> LandmarkMap:
    from agent.offline import mrclam

    folder, robot = job
    plan = mrclam.plan_replay(mrclam.read_robot_run(folder, robot), mrclam.read_dataset(folder),
                              mrclam.SightingNoise())
    smap = mrclam.new_map(load_robot_profile("mrclam").motion_noise, mrclam.SightingNoise(), mapping)
    for _ in mrclam.replay(plan, smap):
        pass
    return smap.landmark_map(f"learned-{Path(folder).name}-r{robot}")


def _mrclam_identify_job(job: tuple[str, int], context: tuple) -> RunScore:
    from agent.method.identify import MapIndex, identify
    from agent.offline import mrclam

    datasets, learned, params, minutes, mapping = context
    folder, robot = job
    name = Path(folder).name
    index = MapIndex.from_maps(_mrclam_stored(datasets, learned, name))
    plan = mrclam.plan_replay(mrclam.read_robot_run(folder, robot), datasets[name], mrclam.SightingNoise(), minutes)
    smap = mrclam.new_map(load_robot_profile("mrclam").motion_noise, mrclam.SightingNoise(), mapping)
    timeline, cpu_ms = [], []
    for t_s, _ in mrclam.replay(plan, smap):
        started = time.thread_time()
        estimate = identify(smap.landmark_map(), index, params[name])
        cpu_ms.append((time.thread_time() - started) * 1e3)
        timeline.append((t_s, smap.landmark_ids, estimate))
    right = f"truth-{name}"
    lasting = first = None
    for t_s, ids, e in timeline:
        ok = e.state == "identified" and e.env_name == right
        lasting = (lasting or (t_s, len(ids))) if ok else None
        first = first or (len(ids) if ok else None)
    final = timeline[-1][2]
    answer = _answer(final)
    health = smap.health()
    return RunScore(name, robot, False, final.state, answer, round(final.confidence, 4), answer == right,
                    lasting[1] if lasting else None, round(lasting[0], 2) if lasting else None,
                    _finite(final.score), _finite(final.second_score), health.rejected, health.updates,
                    inflated=health.inflated, landmarks_at_first_correct=first, **_cpu_ms(cpu_ms))
