"""`envid db list|show|import|export|update|rm|rename|import-world`: manage the environment database.

An environment is selected by its id (a number) or its name (names are never numbers).
"""

from __future__ import annotations

import argparse
import math

from agent.config_files import world_file
from agent.errors import ConfigError
from agent.models.bounds import InputLimits
from agent.models.world import load_world
from agent.runtime.envdb import EnvDatabase, EnvKey, EnvRecord
from agent.runtime.json_text import json_text, versioned
from agent.runtime.map_yaml import load_map_yaml, map_to_data, save_map_yaml
from agent.runtime.settings import load_agent_config

#: Default stated standard deviation of a world landmark's facing, degrees (as --sigma-m's 0.05 m
#: for its position): a face mounted flat on a wall points along the wall's normal, and one set up
#: by eye is turned from the layout's facing_deg by a few degrees.
FACING_SD_DEG = 5.0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("db", help="manage the environment database", description=__doc__)
    verbs = p.add_subparsers(dest="db_command", metavar="VERB", required=True)
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--db", required=True, metavar="DB", help="the environment database file (SQLite)")
    common.add_argument("--config", metavar="C",
                        help="agent config whose `limits` section bounds the maps (default configs/agent.yaml)")

    def verb(name: str, run, help: str) -> argparse.ArgumentParser:
        v = verbs.add_parser(name, parents=[common], help=help, description=help)
        v.set_defaults(run=run)
        return v

    v = verb("list", run_list, "list the stored environments")
    v.add_argument("--json", action="store_true", help="print the records as one JSON object")
    v = verb("show", run_show, "print one environment's landmarks")
    v.add_argument("env", metavar="ID|NAME")
    v.add_argument("--json", action="store_true",
                   help="print the map as one JSON object (the YAML file's structure)")
    v = verb("import", run_import, "store a map file (YAML) as a new environment")
    v.add_argument("map", metavar="MAP.yaml")
    v.add_argument("--name", help="the environment's name (default: the map's name, else env-<id>)")
    v = verb("export", run_export, "write one environment's map to a YAML file")
    v.add_argument("env", metavar="ID|NAME")
    v.add_argument("out", metavar="OUT.yaml")
    v = verb("update", run_update,
             "replace one environment's landmarks with those of a map file (YAML), keeping its id and name")
    v.add_argument("env", metavar="ID|NAME")
    v.add_argument("map", metavar="MAP.yaml")
    v = verb("rm", run_rm, "remove one environment")
    v.add_argument("env", metavar="ID|NAME")
    v = verb("rename", run_rename, "give one environment a new name")
    v.add_argument("env", metavar="ID|NAME")
    v.add_argument("new_name", metavar="NEW")
    v = verb("import-world", run_import_world,
             "store a world file's landmark layout as a predefined map with isotropic covariance")
    v.add_argument("world", metavar="WORLD.yaml")
    v.add_argument("--name", help="the environment's name (default: the world's name)")
    v.add_argument("--sigma-m", type=_positive_m, default=0.05, metavar="M",
                   help="stated standard deviation of every landmark position, metres (default 0.05)")
    v.add_argument("--facing-sd-deg", type=_positive_deg, default=FACING_SD_DEG, metavar="DEG",
                   help="stated standard deviation of every landmark's facing (the world's facing_deg), degrees "
                        f"(default {FACING_SD_DEG:g})")


def run_list(args: argparse.Namespace) -> int:
    with EnvDatabase(args.db, create=False, read_only=True) as db:
        records = db.records()
    if args.json:
        print(json_text(versioned({"environments": [_record_json(r) for r in records]})))
        return 0
    rows = [("ID", "NAME", "LANDMARKS", "SOURCE", "ROBOT", "CREATED")]
    rows += [(str(r.env_id), r.name, str(r.n_landmarks), r.source, r.robot, r.created) for r in records]
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    for row in rows:
        print("  ".join(cell.ljust(w) for cell, w in zip(row, widths, strict=True)).rstrip())
    return 0


def run_show(args: argparse.Namespace) -> int:
    with EnvDatabase(args.db, create=False, read_only=True, limits=_limits(args)) as db:
        landmark_map = db.get(_key(args.env))
    data = map_to_data(landmark_map)
    if args.json:
        print(json_text(versioned(data)))
        return 0
    meta = landmark_map.metadata
    print(f"environment {meta['env_id']} {landmark_map.name!r}: {len(landmark_map)} landmarks, "
          f"source {meta['source'] or '-'}, robot {meta['robot'] or '-'}, created {meta['created']}")
    print(f"{'ID':<8} {'X_M':>9} {'Y_M':>9} {'SXX_M2':>11} {'SXY_M2':>11} {'SYY_M2':>11} {'CLASS':<8} "
          f"{'FACING_DEG':>10} {'SD_DEG':>7}")
    for item in data["landmarks"]:
        (x, y), ((sxx, sxy), (_, syy)) = item["mean_m"], item["cov_m2"]
        facing = (f"{math.degrees(item['facing_rad']):>10.1f} {math.degrees(math.sqrt(item['facing_var_rad2'])):>7.1f}"
                  if "facing_rad" in item else f"{'-':>10} {'-':>7}")
        print(f"{item['id']:<8} {x:>9.4f} {y:>9.4f} {sxx:>11.3e} {sxy:>11.3e} {syy:>11.3e} "
              f"{item.get('class', item['id']):<8} {facing}")
    return 0


def run_import(args: argparse.Namespace) -> int:
    limits = _limits(args)
    landmark_map = load_map_yaml(args.map, limits)  # validated completely before the database is touched
    with EnvDatabase(args.db, limits=limits) as db:
        env_id = db.store(landmark_map, name=args.name)
        _report_stored(db, env_id)
    return 0


def run_import_world(args: argparse.Namespace) -> int:
    world = load_world(world_file(args.world))
    landmark_map = world.as_map(args.sigma_m, args.name, math.radians(args.facing_sd_deg))
    limits = _limits(args)
    # Checked before the database is opened, so that a refused layout creates no database.
    problem = limits.map_problem(landmark_map.ids, landmark_map.means_m, landmark_map.covs_m2)
    if problem:
        raise ConfigError(args.world, "landmarks", f"with --sigma-m {args.sigma_m:g}: {problem}")
    with EnvDatabase(args.db, limits=limits) as db:
        env_id = db.store(landmark_map, source="world", robot=world.robot)
        _report_stored(db, env_id)
    return 0


def run_export(args: argparse.Namespace) -> int:
    with EnvDatabase(args.db, create=False, read_only=True, limits=_limits(args)) as db:
        landmark_map = db.get(_key(args.env))
    save_map_yaml(landmark_map, args.out)
    print(f"wrote environment {landmark_map.metadata['env_id']} {landmark_map.name!r} to {args.out}")
    return 0


def run_update(args: argparse.Namespace) -> int:
    """The room changed (landmarks moved, exchanged, added or taken down): store what it is now."""
    landmark_map = load_map_yaml(args.map)  # validated completely before the database is touched
    with EnvDatabase(args.db, create=False) as db:
        key = _key(args.env)
        before = len(db.get(key))
        db.replace(key, landmark_map)
        updated = db.get(key)
    print(f"updated environment {updated.metadata['env_id']} {updated.name!r}: {len(updated)} landmarks "
          f"(was {before})")
    return 0


def run_rm(args: argparse.Namespace) -> int:
    with EnvDatabase(args.db, create=False) as db:
        db.delete(_key(args.env))
    print(f"removed environment {args.env}")
    return 0


def run_rename(args: argparse.Namespace) -> int:
    with EnvDatabase(args.db, create=False) as db:
        db.rename(_key(args.env), args.new_name)
    print(f"renamed environment {args.env} to {args.new_name!r}")
    return 0


def _record_json(record: EnvRecord) -> dict:
    """One stored environment in the shared names (docs/schema/db-list.json): its name is `env`."""
    return {"env_id": record.env_id, "env": record.name, "n_landmarks": record.n_landmarks,
            "created": record.created, "source": record.source, "robot": record.robot}


def _report_stored(db: EnvDatabase, env_id: int) -> None:
    landmark_map = db.get(env_id)
    print(f"stored environment {env_id} {landmark_map.name!r} ({len(landmark_map)} landmarks)")


def _limits(args: argparse.Namespace) -> InputLimits:
    return load_agent_config(args.config).limits


def _key(text: str) -> EnvKey:
    """A number selects by id, anything else by name."""
    return int(text) if text.isdecimal() else text


def _positive(text: str, unit: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"expected a positive number of {unit}, got {text!r}")
    return value


def _positive_m(text: str) -> float:
    return _positive(text, "metres")


def _positive_deg(text: str) -> float:
    return _positive(text, "degrees")
