"""Benchmark `executors`: visits per second of `envid eval` on each executor, one process against
two local processes and a local Ray instance, on the smallest suite (the AIBO worlds).

Each executor runs the same visits, in a run of `envid eval` of its own (a subprocess, as a user
runs it); the figures are that run's books (docs/schema/eval.json `executor`): visits per second
from the first visit sent to the last result back, the visits' own wall and CPU time, the
overhead per visit ((workers × wall − busy) / visits) and the time to start Ray, plus the whole
command's wall time. The speed-ups are visits per second against one process. The runs'
`runs` must be the same bytes on every executor (`same_runs`).

Without Ray installed (the `cluster` extra) its entry is null.
"""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

#: The suite: 3 worlds × SEEDS visits at the default visit length, the config's decision parameters.
SEEDS = 6
SUITE = ["paper-aibo", "--seeds", str(SEEDS), "--no-calibrate"]
EXECUTORS = {"in_process": ["--jobs", "1"], "jobs_2": ["--jobs", "2"], "ray_2": ["--ray"]}


def run() -> dict[str, object]:
    out: dict[str, object] = {"suite": " ".join(SUITE)}
    runs = {}
    with tempfile.TemporaryDirectory(prefix="envid-bench-") as tmp:
        for name, executor in EXECUTORS.items():
            if name.startswith("ray") and importlib.util.find_spec("ray") is None:
                out[name] = None
                continue
            started = time.perf_counter()
            done = subprocess.run([sys.executable, "-m", "agent", "eval", *SUITE, "--json", "--out",
                                   str(Path(tmp) / name), *executor], capture_output=True, text=True, check=True)
            report = json.loads(done.stdout)
            runs[name] = json.dumps(report["runs"])
            out[name] = {**report["executor"], "command_wall_s": round(time.perf_counter() - started, 2)}
    base = out["in_process"]
    for name in ("jobs_2", "ray_2"):
        entry = out.get(name)
        if isinstance(entry, dict) and isinstance(base, dict):
            out[f"speedup_{name}"] = round(entry["visits_per_s"] / base["visits_per_s"], 3)
    out["same_runs"] = len(set(runs.values())) == 1
    return out
