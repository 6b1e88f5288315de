"""`envid dataset`: replay recorded datasets (UTIAS MRCLAM) into maps, store them, identify them.

  envid dataset mrclam DIR --robot K [--minutes M] --export MAP.yaml
  envid dataset mrclam DIR --robot K --learn NAME --db DB
  envid dataset mrclam DIR --robot K --identify --db DB [--json]
  envid dataset mrclam-truth DIR --name NAME --db DB
  envid dataset mrclam-noise DIR [--robot K ...] [--json]

`mrclam-noise` measures the sighting error model (white noise plus a coloured part that follows
the viewpoint, agent/offline/sighting_fit.py) from runs with RobotK_Groundtruth.dat, and prints
the options that give it to `mrclam`.

The map frame is the robot's start pose: no ground truth is used to build a map. Skipped input
lines are reported once per file and kind, on stderr, with the first line number.
"""

from __future__ import annotations

import argparse
import math
import sys
from typing import Any

from agent.commands.progress import Progress
from agent.method.identify import MapIndex, estimate_as_dict, identify
from agent.method.stochastic_map import StochasticMap
from agent.models.landmark_map import LandmarkMap
from agent.models.robot_profile import load_robot_profile
from agent.offline import mrclam, sighting_fit
from agent.runtime.envdb import EnvDatabase
from agent.runtime.json_text import json_text, versioned
from agent.runtime.map_yaml import save_map_yaml
from agent.runtime.operating_point import with_operating_point
from agent.runtime.settings import config_identify_keys, load_identify_params, load_mapping_params
from agent.types import EnvEstimate

_FAR_M = 1.0  # a landmark this far from its stored position (after alignment) is reported


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("dataset", help="replay recorded datasets into maps", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    kinds = p.add_subparsers(dest="kind", metavar="KIND", required=True)

    m = kinds.add_parser("mrclam", help="build a map from one robot's MRCLAM run")
    m.add_argument("dir", metavar="DIR", help="dataset folder (with Barcodes.dat, RobotK_*.dat)")
    m.add_argument("--robot", type=int, required=True, choices=list(mrclam.ROBOT_SUBJECTS), metavar="K")
    m.add_argument("--minutes", type=float, metavar="M", help="replay only the first M minutes of data")
    m.add_argument("--export", metavar="MAP.yaml", help="write the built map as YAML")
    m.add_argument("--learn", metavar="NAME", help="store the built map in the database as NAME")
    m.add_argument("--identify", action="store_true",
                   help="identify the environment as the map grows (every 15 s of data and at the end)")
    m.add_argument("--db", metavar="DB", help="environment database (SQLite file)")
    m.add_argument("--json", action="store_true", help="with --identify: print one JSON object")
    m.add_argument("--profile", default="mrclam", help="robot profile (odometry noise)")
    m.add_argument("--config", metavar="AGENT.yaml", help="agent config (mapping and identify sections)")
    m.add_argument("--range-noise", type=float, metavar="FRACTION",
                   default=mrclam.SightingNoise().range_per_m,
                   help="range σ as a fraction of the range (default %(default)g)")
    m.add_argument("--bearing-noise-deg", type=float, metavar="DEG",
                   default=math.degrees(mrclam.SightingNoise().bearing_rad),
                   help="bearing σ in degrees (default %(default).3g)")
    m.add_argument("--coloured-range", type=float, metavar="FRACTION",
                   default=mrclam.SightingNoise().coloured_range_rel,
                   help="σ of the coloured relative range error (default %(default)g; 0 with "
                        "--coloured-bearing-deg 0: white sightings)")
    m.add_argument("--coloured-bearing-deg", type=float, metavar="DEG",
                   default=math.degrees(mrclam.SightingNoise().coloured_bearing_rad),
                   help="σ of the coloured bearing error in degrees (default %(default).3g)")
    m.add_argument("--range-length", type=float, metavar="M", default=mrclam.SightingNoise().range_length_m,
                   help="correlation length of the coloured range error (default %(default)g m)")
    m.add_argument("--bearing-length", type=float, metavar="M", default=mrclam.SightingNoise().bearing_length_m,
                   help="correlation length of the coloured bearing error (default %(default)g m)")
    m.set_defaults(run=run_mrclam)

    n = kinds.add_parser("mrclam-noise", help="measure the sighting error model against ground truth")
    n.add_argument("dir", metavar="DIR", help="dataset folder with RobotK_Groundtruth.dat")
    n.add_argument("--robot", type=int, action="append", choices=list(mrclam.ROBOT_SUBJECTS), metavar="K",
                   help="robots to pool (repeatable; default: every robot with ground truth)")
    n.add_argument("--json", action="store_true", help="print one JSON object")
    n.set_defaults(run=run_noise)

    t = kinds.add_parser("mrclam-truth", help="store a dataset's surveyed landmark layout as a map")
    t.add_argument("dir", metavar="DIR")
    t.add_argument("--name", required=True, help="environment name in the database")
    t.add_argument("--db", required=True, metavar="DB")
    t.set_defaults(run=run_truth)


def _report_input(notes: tuple[str, ...], bad: tuple[mrclam.BadLine, ...]) -> None:
    for line in (*notes, *mrclam.summarise_bad_lines(bad)):
        print(f"envid: warning: {line}", file=sys.stderr)


def _progress_text(t_s: float, smap: StochasticMap) -> str:
    h = smap.health()
    return f"{t_s:7.1f} s of data, {h.landmarks:2d} landmarks, {h.updates} updates, {h.consistency.summary()}"


def run_mrclam(args: argparse.Namespace) -> int:
    _check_mrclam_args(args)
    dataset, plan, smap = _plan_replay(args)
    label = f"{dataset.name} robot {args.robot}"
    _report_ignored_sightings(label, plan.counts)
    identifier = _Identifier(args.db, args.config) if args.identify else None
    timeline, estimate = _replay(plan, smap, label, identifier)
    built = smap.landmark_map(
        args.learn or f"{dataset.name.lower()}-robot{args.robot}",
        {"source": "mrclam", "dataset": dataset.name, "robot": f"Robot{args.robot}",
         "minutes": round(float(plan.t_s[-1]) / 60.0, 3) if plan.t_s.size else 0.0},
    )
    if args.export:
        save_map_yaml(built, args.export)
    if args.learn:
        _learn(built, args.db, args.learn, quiet=args.json)
    if identifier is not None and estimate is not None:
        if args.json:
            print(json_text(_identify_json(dataset.name, args.robot, estimate, timeline, smap)))
        else:
            _print_identification(timeline, estimate, identifier.disagreeing(built, estimate))
    if not args.json:
        _print_map_summary(built, smap, dataset)
    return 0


def _check_mrclam_args(args: argparse.Namespace) -> None:
    """DatasetError unless the options ask for something and their values make sense."""
    if not (args.export or args.learn or args.identify):
        raise mrclam.DatasetError("nothing to do: give --export, --learn or --identify")
    if (args.learn or args.identify) and not args.db:
        raise mrclam.DatasetError("--learn and --identify need --db DB")
    if args.minutes is not None and not args.minutes > 0:
        raise mrclam.DatasetError(f"--minutes must be > 0, got {args.minutes:g}")
    if not (args.range_noise > 0 and args.bearing_noise_deg > 0):
        raise mrclam.DatasetError("--range-noise and --bearing-noise-deg must be > 0")
    if not (args.coloured_range >= 0 and args.coloured_bearing_deg >= 0):
        raise mrclam.DatasetError("--coloured-range and --coloured-bearing-deg must be >= 0")
    if not (0 < args.range_length < math.inf and 0 < args.bearing_length < math.inf):
        raise mrclam.DatasetError("--range-length and --bearing-length must be > 0")


def _plan_replay(args: argparse.Namespace) -> tuple[mrclam.Dataset, mrclam.ReplayPlan, StochasticMap]:
    """The dataset, the plan of the robot's run (skipped input reported on stderr), and an empty map."""
    dataset = mrclam.read_dataset(args.dir)
    run = mrclam.read_robot_run(args.dir, args.robot)
    _report_input(dataset.notes + run.notes, dataset.bad_lines + run.bad_lines)
    profile = load_robot_profile(args.profile)
    noise = mrclam.SightingNoise(0.0, args.range_noise, math.radians(args.bearing_noise_deg), args.coloured_range,
                                 math.radians(args.coloured_bearing_deg), args.range_length, args.bearing_length)
    smap = mrclam.new_map(profile.motion_noise, noise, load_mapping_params(args.config))
    plan = mrclam.plan_replay(run, dataset, noise, args.minutes, 1.0 / profile.locomotion.odometry_rate_hz)
    return dataset, plan, smap


def _report_ignored_sightings(label: str, counts: mrclam.SightingCounts) -> None:
    if counts.robots or counts.unknown or counts.repeated:
        print(f"envid: note: {label}: ignored {counts.robots} sightings of robots, {counts.unknown} "
              f"of unknown barcodes and {counts.repeated} repeated readings", file=sys.stderr)


def _replay(plan: mrclam.ReplayPlan, smap: StochasticMap, label: str, identifier: _Identifier | None
            ) -> tuple[list[dict[str, Any]], EnvEstimate | None]:
    """Build the map, reporting progress on stderr; with an identifier, identify it as it grows.

    Returns the identification timeline (one row per progress report) and the last estimate.
    """
    timeline: list[dict[str, Any]] = []
    estimate: EnvEstimate | None = None
    progress = Progress(label)
    for t_s, final in mrclam.replay(plan, smap):
        if final:
            progress.close(_progress_text(t_s, smap))
        else:
            progress.show(_progress_text(t_s, smap))
        if identifier is not None:
            estimate = identifier(smap.landmark_map())
            timeline.append({"t_s": round(t_s, 3), "state": estimate.state, "env": estimate.env_name,
                             "confidence": estimate.confidence, "n_landmarks": estimate.n_landmarks,
                             "consistency": smap.health().consistency.as_dict()})
    return timeline, estimate


def _learn(built: LandmarkMap, db_path: str, name: str, quiet: bool) -> None:
    """Store the built map in the database as `name`; say so unless quiet."""
    with EnvDatabase(db_path, create=True) as db:
        env_id = db.store(built, name=name)
    if not quiet:
        print(f"stored {name!r} as environment {env_id}")


class _Identifier:
    """The stored maps of a database, indexed once, and the identify thresholds."""

    def __init__(self, db_path: str, config: str | None):
        with EnvDatabase(db_path, create=False) as db:
            self.maps = dict(db.maps())
            self.params, self.calibration = with_operating_point(
                load_identify_params(config), config_identify_keys(config), db.operating_point(), db.revision)
        self.index = MapIndex.from_maps(list(self.maps.items()))

    def __call__(self, current: LandmarkMap) -> EnvEstimate:
        return identify(current, self.index, self.params)

    def disagreeing(self, built: LandmarkMap, estimate: EnvEstimate) -> dict[str, float]:
        """Landmarks of the best stored map that sit more than _FAR_M from where this map puts them."""
        best = estimate.env_id if estimate.env_id is not None else (
            estimate.ranking[0].env_id if estimate.ranking else None)
        if best is None:
            return {}
        cmp = mrclam.compare_with_truth(built, self.maps[best], _FAR_M)
        return {lid: cmp.errors_m[lid] for lid in cmp.far} if cmp else {}


def _identify_json(dataset: str, robot: int, e: EnvEstimate, timeline: list[dict[str, Any]],
                   smap: StochasticMap) -> dict[str, Any]:
    """The report of `--identify --json` (docs/schema/dataset-mrclam-identify.json); `final` is the
    last estimate in the shared names (estimate_as_dict)."""
    return versioned({"dataset": dataset, "robot": robot, "map": smap.health().as_dict(),
                      "final": estimate_as_dict(e), "timeline": timeline})


def _print_identification(timeline: list[dict[str, Any]], e: EnvEstimate, far: dict[str, float]) -> None:
    print("    t_s  state       env                   confidence  landmarks")
    for row in timeline:
        print(f"{row['t_s']:7.1f}  {row['state']:<10}  {row['env'] or '-':<20}  {row['confidence']:10.3f}  "
              f"{row['n_landmarks']:9d}")
    print(f"final: {e.state} {e.env_name or '-'} (confidence {e.confidence:.3f}, score {e.score:.3g}, "
          f"second {e.second_env_name or '-'} {e.second_score:.3g}, {e.n_matched} matched, {e.reason})")
    if far:
        listed = ", ".join(f"{lid} ({err:.2f} m)" for lid, err in sorted(far.items()))
        print(f"landmarks that disagree with the best stored map by more than {_FAR_M:g} m: {listed}")


def _print_map_summary(built: LandmarkMap, smap: StochasticMap, dataset: mrclam.Dataset) -> None:
    h = smap.health()
    print(f"map: {h.landmarks} landmarks, {h.updates} updates, {h.rejected} gated "
          f"({100 * h.rejection_rate:.2f} %), {h.inflated} after inflating the pose, {h.invalid} invalid; "
          f"last window: {h.consistency.summary()}")
    if dataset.landmark_truth:
        cmp = mrclam.compare_with_truth(built, dataset.truth_map(), _FAR_M)
        if cmp is not None:
            far = ", ".join(f"{lid} ({cmp.errors_m[lid]:.2f} m)" for lid in cmp.far) or "none"
            print(f"against Landmark_Groundtruth.dat: mean error {cmp.mean_error_m:.3f} m over "
                  f"{len(cmp.errors_m) - len(cmp.far)} landmarks; more than {_FAR_M:g} m off: {far}")


def run_truth(args: argparse.Namespace) -> int:
    dataset = mrclam.read_dataset(args.dir)
    _report_input(dataset.notes, dataset.bad_lines)
    if not dataset.landmark_truth:
        raise mrclam.DatasetError(f"{args.dir}: no landmark ground truth to store")
    with EnvDatabase(args.db, create=True) as db:
        env_id = db.store(dataset.truth_map(args.name), name=args.name)
    print(f"stored {args.name!r} ({len(dataset.truth_map())} landmarks) as environment {env_id}")
    return 0


def run_noise(args: argparse.Namespace) -> int:
    """Fit the sighting error model to the chosen runs' errors against ground truth; print it."""
    dataset = mrclam.read_dataset(args.dir)
    _report_input(dataset.notes, dataset.bad_lines)
    errors = []
    for robot in args.robot or list(mrclam.ROBOT_SUBJECTS):
        try:
            run = mrclam.read_robot_run(args.dir, robot)
        except mrclam.DatasetError:
            if args.robot:
                raise
            continue  # pooling every robot: one without logs is left out
        if run.groundtruth is None:
            if args.robot:
                raise mrclam.DatasetError(f"{args.dir}: Robot{robot}_Groundtruth.dat is missing")
            continue
        _report_input(run.notes, run.bad_lines)
        errors.append(sighting_fit.sighting_errors(run, dataset))
    try:
        fit = sighting_fit.fit_sighting_noise(errors)
    except ValueError as exc:
        raise mrclam.DatasetError(f"{args.dir}: {exc}") from exc
    if args.json:
        print(json_text(versioned(fit.as_dict())))
        return 0
    print(f"{fit.sightings} sightings: range error σ {100 * fit.range_sigma_rel:.2f} % of the range, "
          f"bearing error σ {math.degrees(fit.bearing_sigma_rad):.3f}°")
    print("  distance_m  range_corr  bearing_corr  pairs")
    for d, r, b, k in zip(fit.distances_m, fit.range_correlation, fit.bearing_correlation, fit.pairs, strict=True):
        print(f"  {d:10.3f}  {r:10.3f}  {b:12.3f}  {k:5d}")
    n = fit.noise()
    print(f"coloured share: range {fit.range_coloured_share:.3f} (L {fit.range_length_m:.2f} m), "
          f"bearing {fit.bearing_coloured_share:.3f} (L {fit.bearing_length_m:.2f} m)")
    print(f"options: --range-noise {n.range_per_m:.4g} --bearing-noise-deg {math.degrees(n.bearing_rad):.4g} "
          f"--coloured-range {n.coloured_range_rel:.4g} --coloured-bearing-deg "
          f"{math.degrees(n.coloured_bearing_rad):.4g} --range-length {n.range_length_m:.3g} "
          f"--bearing-length {n.bearing_length_m:.3g}")
    return 0
