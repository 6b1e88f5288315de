"""`envid identify MAP.yaml --db DB`: which stored environment is this map, and how sure is it."""

from __future__ import annotations

import argparse
import sys

from agent.method.identify import METHODS, MapIndex, estimate_as_dict, identify
from agent.runtime.envdb import EnvDatabase
from agent.runtime.json_text import json_text, versioned
from agent.runtime.map_yaml import load_map_yaml
from agent.runtime.operating_point import with_operating_point
from agent.runtime.settings import config_identify_keys, load_agent_config, load_identify_params


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("identify", help="identify a map against the environment database",
                       description=__doc__)
    p.add_argument("map", metavar="MAP.yaml", help="the current map (envid map YAML)")
    p.add_argument("--db", required=True, help="the environment database file")
    p.add_argument("--config", help="agent config with an `identify` section (default configs/agent.yaml)")
    p.add_argument("--method", choices=METHODS, help="matching method (default from the config)")
    p.add_argument("--min-landmarks", type=int, help="associated landmarks needed for a decision")
    p.add_argument("--max-score", type=float, help="largest acceptable matching error W")
    p.add_argument("--min-ratio", type=float, help="second-best W must be this many times the best")
    p.add_argument("--json", action="store_true", help="print the estimate as one JSON object")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    overrides = {"method": args.method, "min_landmarks": args.min_landmarks, "max_score": args.max_score,
                 "min_ratio": args.min_ratio}
    params = load_identify_params(args.config, **overrides)
    given = {*config_identify_keys(args.config), *(k for k, v in overrides.items() if v is not None)}
    limits = load_agent_config(args.config).limits
    current = load_map_yaml(args.map, limits)
    with EnvDatabase(args.db, create=False, read_only=True, limits=limits) as db:
        index = MapIndex(db.packed())
        params, calibration = with_operating_point(params, given, db.operating_point(), db.revision)
    for env_id, name, problem in db.refused:
        print(f"envid: warning: environment {env_id} {name!r} left out: {problem}", file=sys.stderr)
    estimate = identify(current, index, params)
    if args.json:
        print(json_text(versioned({"map": args.map, "method": params.method, **estimate_as_dict(estimate),
                                   "calibration": calibration.as_dict()})))
        return 0
    answer = estimate.env_name if estimate.state == "identified" else "-"
    print(f"{estimate.state}: {answer}  confidence {estimate.confidence:.3f}  ({estimate.reason}, "
          f"{estimate.n_matched} of {estimate.n_landmarks} landmarks matched, method {params.method})")
    print(f"P(new place) {estimate.p_new:.3f}; {calibration.summary()}")
    if estimate.ranking:
        print(f"{'RANK':>4}  {'ENV':<24} {'W':>12} {'RESIDUAL_M':>11} {'PAIRS':>5}")
        for rank, r in enumerate(estimate.ranking, 1):
            bound = "" if r.exact else " (lower bound)"
            print(f"{rank:>4}  {r.env_name:<24} {r.score:>12.4g} {r.residual_m:>11.3f} "
                  f"{r.n_matched:>5}{bound}")
    return 0
