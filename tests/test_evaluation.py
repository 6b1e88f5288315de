"""The evaluation: suites, scoring, and a small run of every suite through `envid eval`."""

import json
import subprocess
import sys

import numpy as np
import pytest

from agent.errors import ConfigError
from agent.offline.evaluation import RunScore, random_worlds, suite_worlds, summary
from tests.conftest import REPO


def test_random_worlds_are_deterministic_valid_and_include_near_duplicates():
    worlds = random_worlds(40, seed=3)
    again = random_worlds(40, seed=3)
    assert [w.landmarks for w in worlds] == [w.landmarks for w in again]
    pool = {lm.landmark_id for w in worlds for lm in w.landmarks}
    assert len(pool) <= 30
    for w in worlds:
        assert 6 <= len(w.landmarks) <= 12 and len(set(w.ids())) == len(w.ids())
        x0, y0, x1, y1 = w.bounds_m
        assert all(x0 - 1e-9 <= lm.x_m <= x1 + 1e-9 and y0 - 1e-9 <= lm.y_m <= y1 + 1e-9 for lm in w.landmarks)
        on_wall = [min(abs(lm.x_m - x0), abs(lm.x_m - x1), abs(lm.y_m - y0), abs(lm.y_m - y1)) < 1e-9
                   for lm in w.landmarks]
        assert all(on_wall)
    kinds = [w.description for w in worlds]
    assert any("exchanged" in k for k in kinds) and any("moved" in k for k in kinds)
    swapped = next(w for w in worlds if "exchanged" in w.description)
    base = next(w for w in worlds if w.name == swapped.description.split()[0])
    assert sorted(swapped.ids()) == sorted(base.ids()) and swapped.ids() != base.ids()
    assert np.allclose(sorted(map(tuple, swapped.positions_m())), sorted(map(tuple, base.positions_m())))


def test_suites_and_bad_suites(tmp_path):
    assert [w.name for w in suite_worlds("paper-aibo")] == ["aibo-place-a", "aibo-place-b", "aibo-place-c"]
    assert len(suite_worlds("paper-sdr4x")) == 10
    with pytest.raises(ConfigError, match="expected paper-aibo"):
        suite_worlds("nonsense")
    with pytest.raises(ConfigError, match="no world files"):
        suite_worlds(str(tmp_path))


def test_summary_rates_and_confusion():
    def run(world, holdout, state, answer, correct):
        return RunScore(world, 0, holdout, state, answer, 0.9, correct, 3, 2.0, 1.0, 10.0)

    runs = [run("a", False, "identified", "a", True), run("a", False, "unknown", "unknown", False),
            run("b", False, "identified", "a", False), run("a", True, "identified", "b", False),
            run("b", True, "unknown", "unknown", True)]
    s = summary(runs)
    assert s["accuracy"] == 0.4 and s["accuracy_known"] == pytest.approx(1 / 3, abs=1e-4)
    assert s["false_accept"] == 0.5 and s["false_reject"] == pytest.approx(1 / 3, abs=1e-4)
    assert s["confusion"] == {"a": {"a": 1, "unknown": 1}, "b": {"a": 1}}
    assert s["min_gap"] == 10.0
    points = {p["max_score"]: p for p in s["operating_points"]}
    assert points[0.5]["false_accept"] == 0.0 and points[0.5]["false_reject"] == 1.0
    assert points[2.0]["false_accept"] == 1.0 and points[2.0]["false_reject"] == pytest.approx(2 / 3, abs=1e-4)


@pytest.mark.parametrize("args", [
    ["paper-sdr4x", "--seeds", "1"],
    ["paper-aibo", "--seeds", "1", "--db-from", "learned", "--holdout"],
    ["random", "--worlds", "4", "--seeds", "1", "--method", "closed-form"],
])
def test_eval_end_to_end(tmp_path, args):
    out = subprocess.run([sys.executable, "-m", "agent", "eval", *args, "--json", "--out", str(tmp_path),
                          "--duration-s", "20"], cwd=REPO, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-800:]
    report = json.loads(out.stdout)
    assert {"suite", "method", "runs", "accuracy", "false_accept", "false_reject"} <= set(report)
    for r in report["runs"]:
        assert {"world", "seed", "state", "answer", "confidence", "correct", "landmarks_at_correct",
                "time_to_correct_s"} <= set(r)
    assert report["accuracy"] >= 0.75
    assert (tmp_path / "fig7_scores.png").exists() and list(tmp_path.glob("fig4_*.png"))
    assert "eval: [" in out.stderr


@pytest.mark.slow
def test_eval_on_the_real_mrclam_runs(shared_data, tmp_path):
    out = subprocess.run([sys.executable, "-m", "agent", "eval", "mrclam", "--data", str(shared_data / "mrclam"),
                          "--json"], cwd=REPO, capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stderr[-800:]
    report = json.loads(out.stdout)
    assert len(report["runs"]) == 10 and report["accuracy"] == 1.0
