"""`envid bench [--json] [--only KEY]`: run the benchmark groups (--json: one object, `schema_version`
and one key per group run)."""

from __future__ import annotations

import argparse
import importlib
import json

from agent.bench import GROUPS
from agent.runtime.json_text import json_text, versioned


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="run the benchmarks", description=__doc__)
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--only", action="append", metavar="KEY", choices=sorted(GROUPS),
                   help="run only this group (repeatable); one of: " + ", ".join(sorted(GROUPS)))
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    results = {}
    for key in args.only or sorted(GROUPS):
        module, func = GROUPS[key].split(":")
        results[key] = getattr(importlib.import_module(module), func)()
        if not args.json:
            print(f"{key}: {json.dumps(results[key])}", flush=True)
    if args.json:
        print(json_text(versioned(results)))
    return 0
