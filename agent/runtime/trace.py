"""Trace files (`--trace FILE.jsonl`): one JSON line per identification of a run.

A line is `schema_version`, `t_s` (seconds since the run started, on the loop's clock),
`robot_pose` (the filter's pose in the map's frame, where the writer knows it) and the
estimate's keys (agent.method.identify.estimate_as_dict; docs/schema/trace.json). `envid demo`
reads traces back; a trace written before lines carried `schema_version` (the same keys
otherwise) reads as version 1 too.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from agent.errors import EnvidError
from agent.method.identify import estimate_as_dict
from agent.runtime.json_text import SCHEMA_VERSION, json_text, versioned
from agent.types import EnvEstimate


def trace_line(t_s: float, estimate: EnvEstimate, robot_pose: tuple[float, float, float] | None = None) -> str:
    """One line of a trace file, with its newline; robot_pose: the filter's (x_m, y_m, theta_rad)
    in the map's frame, written as `robot_pose` when given."""
    entry: dict[str, Any] = {"t_s": t_s, **estimate_as_dict(estimate)}
    if robot_pose is not None:
        x_m, y_m, theta_rad = robot_pose
        entry["robot_pose"] = {"x_m": x_m, "y_m": y_m, "theta_rad": theta_rad}
    return json_text(versioned(entry)) + "\n"


def read_trace(path: str | Path) -> list[dict[str, Any]]:
    """The entries of a trace file, in order. EnvidError names the file and line of an entry that
    is not a JSON object with `t_s` and `state`, or of a schema version this release cannot read."""
    entries = []
    with Path(path).open(encoding="utf-8") as f:
        for number, line in enumerate(f, 1):
            if not line.strip():
                continue
            try:
                entry = json.loads(line)
            except ValueError as exc:
                raise EnvidError(f"{path}:{number}: not a trace line ({exc})") from exc
            if not (isinstance(entry, dict) and "t_s" in entry and "state" in entry):
                raise EnvidError(f"{path}:{number}: not a trace line (expected an object with t_s and state)")
            version = entry.setdefault("schema_version", SCHEMA_VERSION)
            if version != SCHEMA_VERSION:
                raise EnvidError(f"{path}:{number}: trace schema_version {version!r}; this envid reads "
                                 f"{SCHEMA_VERSION}")
            entries.append(entry)
    return entries
