"""`envid demo`: the paper's AIBO experiment, end to end, on embedded defaults.

For each of three places with the SAME four landmarks in different arrangements, the emulator
(the software robot, AIBO-like: 176×144 camera, slipping legs) and the agent run as two
processes joined by a pty, in simulated time. First visits: the database does not know the
place, exploration finishes, the agent learns it. Second visits: the agent must tell which place
it is in. A live line per second, a summary table per place, and PNG plots in --out (with the
`plots` extra, matplotlib): the learned maps with their 2σ error ellipses magnified (the legend
says by how much) against the true layouts, with the robot's estimated and true paths (paper
Fig. 3), and the matching error of every stored map over time with the landmarks' entries
circled (paper Fig. 4).
The emulator writes the true path (`--true-path`), the agent's trace the estimated one.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from agent.commands.figures import plots_available
from agent.config_files import world_file
from agent.errors import EnvidError
from agent.method.matching import match_maps
from agent.models.landmark_map import LandmarkMap
from agent.models.world import load_world
from agent.runtime.json_text import json_text, versioned
from agent.runtime.map_yaml import load_map_yaml
from agent.runtime.trace import read_trace

if TYPE_CHECKING:
    from agent.offline.plots import MapPanel

PLACES = ("a", "b", "c")


@dataclass(frozen=True)
class Visit:
    place: str
    phase: str  # "learn" or "identify"
    seed: int


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="the AIBO scenario: emulator and agent over a pty, with plots",
                       description=__doc__)
    p.add_argument("--out", default="envid-demo", metavar="DIR", help="folder for plots and logs (default envid-demo)")
    p.add_argument("--seed", type=int, default=1, help="seed of the emulator runs (default 1)")
    p.add_argument("--duration-s", type=float, default=60.0,
                   help="simulated seconds per visit (default 60)")
    p.add_argument("--mode", choices=("frames", "observations"), default="frames",
                   help="the emulator sends camera frames (default) or smart-camera observations")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    db = out / "demo.db"
    for stale in (db, Path(f"{db}-wal"), Path(f"{db}-shm")):
        stale.unlink(missing_ok=True)
    visits = [Visit(p, "learn", args.seed + i) for i, p in enumerate(PLACES)]
    visits += [Visit(p, "identify", args.seed + 10 + i) for i, p in enumerate(PLACES)]
    results = [run_visit(v, db, out, args) for v in visits]
    summary = summarise(results)
    draw_figures(results, out)
    if args.json:
        print(json_text(versioned({"visits": summary})))
    else:
        print_table(summary)
        print(f"plots and logs in {out}/")
    return 0 if all(r["correct"] for r in summary) else 1


def run_visit(visit: Visit, db: Path, out: Path, args: argparse.Namespace) -> dict:
    world_path = world_file(f"aibo_place_{visit.place}")
    stem = out / f"{visit.phase}-{visit.place}"
    with tempfile.TemporaryDirectory() as tmp:
        emulator = subprocess.Popen(
            [sys.executable, "-m", "agent", "emulator", "--world", str(world_path), "--link", "pty",
             "--seed", str(visit.seed), "--mode", args.mode, "--duration-s", str(args.duration_s), "--json",
             "--true-path", f"{stem}.true_path.csv"],
            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        try:
            pty_path = _read_pty_path(emulator)
            agent_cmd = [sys.executable, "-m", "agent", "run", "--link", pty_path, "--robot-time", "--db", str(db),
                         "--duration-s", str(args.duration_s), "--trace", f"{stem}.trace.jsonl",
                         "--save-map", f"{stem}.map.yaml", "--live", "--json"]
            if visit.phase == "learn":
                agent_cmd += ["--learn-name", f"place-{visit.place}"]
            agent = subprocess.Popen(agent_cmd, stdout=subprocess.PIPE, stderr=Path(tmp, "agent.log").open("w"),
                                     text=True)
            final = None
            for line in agent.stdout or ():
                if line.startswith("{"):
                    final = json.loads(line)
                elif not args.json:
                    print(f"[{visit.phase} place {visit.place}] {line.rstrip()}", flush=True)
            agent.wait()
        finally:
            emulator.wait(timeout=60)
        if final is None:
            raise EnvidError(f"the agent of the {visit.phase} visit of place {visit.place} ended without a "
                             f"result: {Path(tmp, 'agent.log').read_text()[-400:]}")
    return {"visit": visit, "final": final, "trace": f"{stem}.trace.jsonl", "map": f"{stem}.map.yaml",
            "true_path": f"{stem}.true_path.csv", "world": load_world(world_path)}


def _read_pty_path(emulator: subprocess.Popen) -> str:
    for line in emulator.stdout or ():
        if line.startswith("pty: "):
            return line[5:].strip()
    raise EnvidError("the emulator did not open a pty")


def summarise(results: list[dict]) -> list[dict]:
    rows = []
    for r in results:
        v, final = r["visit"], r["final"]
        expected = f"place-{v.place}"
        trace = read_trace(r["trace"])
        learned = [name for _, name in final["learned"]]
        if v.phase == "learn":
            correct = learned == [expected]
        else:
            correct = final["state"] == "identified" and final["env"] == expected
        right = [t for t in trace if t["state"] == "identified" and t["env"] == expected]
        stays = _first_lasting(trace, expected)
        rows.append({"place": v.place, "phase": v.phase, "env": final["env"], "learned": learned,
                     "correct": correct, "state": final["state"], "confidence": round(final["confidence"], 3),
                     "n_landmarks": final["n_landmarks"],
                     "time_to_correct_s": round(stays["t_s"], 1) if stays else None,
                     "landmarks_at_correct": stays["n_landmarks"] if stays else None,
                     "first_correct_s": round(right[0]["t_s"], 1) if right else None,
                     "p99_ms": final["loop"]["p99_ms"], "frames_dropped": final["pipeline"]["frames_dropped"]})
    return rows


def _first_lasting(trace: list[dict], expected: str) -> dict | None:
    """The first trace entry from which the answer is `expected` and stays so."""
    lasting = None
    for entry in trace:
        ok = entry["state"] == "identified" and entry["env"] == expected
        if ok and lasting is None:
            lasting = entry
        elif not ok:
            lasting = None
    return lasting


def print_table(rows: list[dict]) -> None:
    print(f"\n{'PLACE':<6} {'VISIT':<9} {'ANSWER':<12} {'OK':<4} {'CONF':>5} {'LMKS':>5} "
          f"{'RIGHT FROM':>11} {'AT LMKS':>8} {'P99 MS':>7}")
    for r in rows:
        right = f"{r['time_to_correct_s']} s" if r["time_to_correct_s"] is not None else "-"
        answer = (", ".join(r["learned"]) if r["phase"] == "learn" else r["env"]) or r["state"]
        print(f"{r['place']:<6} {r['phase']:<9} {answer:<12} {'yes' if r['correct'] else 'NO':<4} "
              f"{r['confidence']:>5.2f} {r['n_landmarks']:>5} {right:>11} {r['landmarks_at_correct'] or '-':>8} "
              f"{r['p99_ms']:>7.2f}")


FIGURES = "fig3_maps.png, fig4_residuals_place_*.png"


def draw_figures(results: list[dict], out: Path) -> None:
    """Fig. 3 (each learned map, moved into its true layout's frame, with the robot's estimated and
    true paths) and Fig. 4 (per second visit, the residual of every stored map over time, the
    landmarks' entries circled on the right map's curve); skipped with one line without matplotlib."""
    if not plots_available(FIGURES):
        return
    from agent.offline.plots import entry_marks, map_figure, series_figure

    panels = []
    for r in results:
        place = r["visit"].place
        if r["visit"].phase == "learn" and Path(r["map"]).exists():
            truth = r["world"].as_map(0.01, f"true layout of place {place}")
            panels.append(map_panel(load_map_yaml(r["map"]), truth, read_trace(r["trace"]), r["true_path"],
                                    f"place {place}: learned map vs true layout"))
    if panels:
        map_figure(panels).savefig(out / "fig3_maps.png")
    for r in results:
        if r["visit"].phase != "identify":
            continue
        trace = read_trace(r["trace"])
        times = np.array([t["t_s"] for t in trace])
        names = sorted({row["env"] for t in trace for row in t["ranking"]})
        series = {n: np.array([next((row["residual_m"] for row in t["ranking"] if row["env"] == n), np.nan)
                               for t in trace]) for n in names}
        marks = entry_marks(times, [t["n_landmarks"] for t in trace])
        figure = series_figure(times, series, f"place {r['visit'].place}: mean residual of every stored map",
                               "residual [m]", marks=marks, marks_on=f"place-{r['visit'].place}")
        figure.savefig(out / f"fig4_residuals_place_{r['visit'].place}.png")


def map_panel(learned: LandmarkMap, truth: LandmarkMap, trace: list[dict], true_path: str, title: str) -> MapPanel:
    """The learned map and the robot's estimated path (the trace's `robot_pose`, map frame) moved
    into the true layout's frame by the matching transform, with the true path (the emulator's
    --true-path file; none if it is missing)."""
    from agent.offline.plots import MapPanel

    path_m = np.array([[t["robot_pose"]["x_m"], t["robot_pose"]["y_m"]] for t in trace if "robot_pose" in t])
    path_m = path_m.reshape(-1, 2)
    means_m, covs_m2 = learned.means_m, learned.covs_m2
    match = match_maps(learned, truth)
    if match is not None:
        c, s = np.cos(match.theta_rad), np.sin(match.theta_rad)
        R = np.array([[c, -s], [s, c]])
        means_m, covs_m2, path_m = means_m @ R.T + match.T_m, R @ covs_m2 @ R.T, path_m @ R.T + match.T_m
    true_path_m = (np.loadtxt(true_path, delimiter=",", skiprows=1, usecols=(1, 2), ndmin=2)
                   if Path(true_path).exists() else None)
    return MapPanel(LandmarkMap(learned.ids, means_m, covs_m2, "learned map"), title, truth, path_m, true_path_m)
