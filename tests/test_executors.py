"""The executors of eval and calibrate (in-process, local processes, Ray) and their results journal."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.commands.journal import Journal
from agent.errors import EnvidError
from agent.method.views import CameraViews
from tests.conftest import REPO
from tests.schemas import check
from tests.test_calibration import site
from tests.test_cli_db import ok

# Under pytest-xdist these tests share one worker: each starts a local Ray instance of its own.
pytestmark = pytest.mark.xdist_group("ray")

# The smallest suite: the AIBO worlds, short visits, the config's own decision parameters.
SMALL_EVAL = ["eval", "paper-aibo", "--seeds", "2", "--duration-s", "15", "--no-calibrate", "--json"]


def envid(*args: str | Path, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "agent", *map(str, args)], cwd=REPO, capture_output=True,
                          text=True, timeout=timeout)


def eval_report(tmp_path: Path, name: str, *executor: str) -> dict:
    out = envid(*SMALL_EVAL, "--out", tmp_path / name, *executor)
    assert out.returncode == 0, out.stderr[-1500:]
    return check("eval", json.loads(out.stdout))


def test_every_executor_gives_the_same_runs_byte_for_byte(tmp_path):
    """In this process, over two local processes and on a local Ray instance started for the run:
    the same visits, in the order of world and seed, the same bytes."""
    reports = {name: eval_report(tmp_path, name, *executor) for name, executor in
               [("in-process", ["--jobs", "1"]), ("processes", ["--jobs", "2"]), ("ray", ["--ray"])]}
    texts = {name: json.dumps(r["runs"]) for name, r in reports.items()}
    assert texts["in-process"] == texts["processes"] == texts["ray"]
    runs = reports["in-process"]["runs"]
    assert [(r["world"], r["seed"]) for r in runs] == sorted((r["world"], r["seed"]) for r in runs)
    assert len(runs) == 6 and reports["in-process"]["accuracy"] == 1.0
    for name, report in reports.items():
        books = report["executor"]
        assert books["kind"] == name and books["visits_run"] == 6
        assert books["workers"] == (1 if name == "in-process" else 2)
        assert 0 < books["busy_s"] <= books["workers"] * books["wall_s"] + 1e-3
        assert len(report["runs_cpu"]) == 6 and all(c["identify_cpu_ms"] > 0 for c in report["runs_cpu"])
    assert reports["ray"]["executor"]["start_s"] > 0
    # Each finished visit went to the results file of its run, whichever executor ran it.
    for name in reports:
        lines = (tmp_path / name / "visits.jsonl").read_text().splitlines()
        assert json.loads(lines[0])["command"] == "eval" and len(lines) == 1 + 6


def test_calibration_is_the_same_on_every_executor(tmp_path):
    db = tmp_path / "envs.db"
    for _, m in site(np.random.default_rng(9))[:3]:
        ok("db", "import", _saved(m, tmp_path), "--db", db)
    base = ["calibrate", "--db", db, "--visits", "4", "--target-fa", "0.1", "--robot", "aibo", "--json", "--dry-run"]
    points = []
    for executor in (["--jobs", "1"], ["--jobs", "2"], ["--ray"]):
        out = envid(*base, *executor)
        assert out.returncode == 0, out.stderr[-1500:]
        points.append(check("calibrate", json.loads(out.stdout)))
    assert points[0] == points[1] == points[2]
    lines = Path(f"{db}.visits.jsonl").read_text().splitlines()
    assert len(lines) == 1 + 3  # the header, then each environment's job of four visits


def _saved(m, folder: Path) -> Path:
    from agent.runtime.map_yaml import save_map_yaml

    path = folder / f"{m.name}.yaml"
    save_map_yaml(m, path)
    return path


def test_a_run_stopped_half_way_resumes_and_ends_as_one_run_would(tmp_path):
    """Killed after some visits, the run resumed with --resume runs only the others, and reports
    what an uninterrupted run reports; a last line cut short by the kill is run again."""
    whole = eval_report(tmp_path, "whole", "--jobs", "1")
    results = tmp_path / "stopped.jsonl"
    args = [sys.executable, "-m", "agent", *SMALL_EVAL, "--out", str(tmp_path / "stopped"), "--jobs", "1",
            "--results", str(results)]
    # A killed run leaves its visit's temporary database behind: in this test's folder, not the machine's.
    proc = subprocess.Popen(args, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            env={**os.environ, "TMPDIR": str(tmp_path)})
    try:
        deadline = time.monotonic() + 300
        while _lines(results) < 1 + 3 and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert proc.poll() is None, "the run ended before it could be stopped half way"
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    done = _lines(results) - 1
    assert 3 <= done < 6
    with open(results, "a", encoding="utf-8") as f:
        f.write('{"job": "visit/0/2/1/own", "result": {"run"')  # a line the kill cut short
    out = envid(*SMALL_EVAL, "--out", tmp_path / "stopped", "--jobs", "2", "--results", results, "--resume")
    assert out.returncode == 0, out.stderr[-1500:]
    resumed = check("eval", json.loads(out.stdout))
    assert json.dumps(resumed["runs"]) == json.dumps(whole["runs"])
    assert resumed["executor"]["visits_run"] == 6 - done
    assert f"eval: {done}/6 done by an earlier run" in out.stderr and "cut short" in out.stderr
    assert _lines(results) == 1 + 6 and all(json.loads(line) for line in results.read_text().splitlines())
    # With other arguments the file is another run's: refused, and left as it is.
    before = results.read_bytes()
    other = envid(*SMALL_EVAL[:-1], "--seeds", "3", "--json", "--out", tmp_path / "stopped", "--results", results,
                  "--resume")
    assert other.returncode == 2 and "setting differs in seeds" in other.stderr
    assert results.read_bytes() == before


def _lines(path: Path) -> int:
    return path.read_bytes().count(b"\n") if path.exists() else 0


def test_without_ray_the_option_says_how_to_install_it_in_one_line(tmp_path):
    (tmp_path / "ray.py").write_text("raise ImportError('no Ray here')\n")  # an environment without Ray
    out = subprocess.run([sys.executable, "-m", "agent", *SMALL_EVAL, "--out", str(tmp_path), "--ray"], cwd=REPO,
                         capture_output=True, text=True, timeout=120,
                         env={**os.environ, "PYTHONPATH": f"{tmp_path}{os.pathsep}{REPO}"})
    assert out.returncode == 2 and out.stdout == ""
    assert out.stderr.count("\n") == 1 and "pip install 'envid[cluster]'" in out.stderr


def test_a_journal_refuses_what_it_did_not_write(tmp_path):
    path = tmp_path / "r.jsonl"
    with Journal(path, "eval", {"seeds": 2, "suite": ("a", "b")}, resume=False) as journal:
        journal.record("visit/0", {"x": 1.5})
    with Journal(path, "eval", {"seeds": 2, "suite": ("a", "b")}, resume=True) as journal:
        assert journal.done == 1 and journal.result("visit/0") == {"x": 1.5} and journal.result("visit/1") is None
    with pytest.raises(EnvidError, match=r"another run .* differs in seeds"):
        Journal(path, "eval", {"seeds": 3, "suite": ("a", "b")}, resume=True)
    with pytest.raises(EnvidError, match="another run"):
        Journal(path, "calibrate", {"seeds": 2, "suite": ("a", "b")}, resume=True)
    path.write_bytes(path.read_bytes() + b"[1, 2]\n")
    with pytest.raises(EnvidError, match="line 3: expected"):
        Journal(path, "eval", {"seeds": 2, "suite": ("a", "b")}, resume=True)
    (tmp_path / "bin.jsonl").write_bytes(b"\xff\xfe\x00garbage\n")
    with pytest.raises(EnvidError, match="line 1: not JSON"):
        Journal(tmp_path / "bin.jsonl", "eval", {}, resume=True)
    (tmp_path / "other.jsonl").write_text('{"job": "visit/0", "result": 1}\n')
    with pytest.raises(EnvidError, match="not an envid results file"):
        Journal(tmp_path / "other.jsonl", "eval", {}, resume=True)


def test_a_journal_line_beyond_the_bound_is_refused_not_read_into_memory(tmp_path, monkeypatch):
    import agent.commands.journal as journal_module

    path = tmp_path / "r.jsonl"
    Journal(path, "eval", {}, resume=False).close()
    path.write_bytes(path.read_bytes() + b'{"job": "' + b"x" * 5000)
    monkeypatch.setattr(journal_module, "MAX_LINE_BYTES", 1000)
    with pytest.raises(EnvidError, match="line 2: a line of over 1000 bytes"):
        Journal(path, "eval", {}, resume=True)


def test_without_resume_a_new_journal_replaces_the_old(tmp_path):
    path = tmp_path / "r.jsonl"
    with Journal(path, "eval", {}, resume=False) as journal:
        journal.record("a", 1)
    with Journal(path, "eval", {"other": True}, resume=False) as journal:
        assert journal.done == 0
    assert len(path.read_text().splitlines()) == 1


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(0, 400), st.booleans())
def test_camera_views_come_back_from_their_data_exactly(seed, steps, explored):
    rng = np.random.default_rng(seed)
    views = CameraViews(step_m=0.05, capacity=32)
    for _ in range(steps):
        x, y = rng.uniform(-3, 3, 2)
        views.look(float(x), float(y), float(rng.uniform(-4, 4)), float(rng.uniform(0.1, 1.0)))
        views.saw(f"L{rng.integers(20)}", float(rng.uniform(0, 25)))
    views.explored = explored
    back = CameraViews.from_data(json.loads(json.dumps(views.as_data())))
    assert back.as_data() == views.as_data()
    probe = rng.uniform(-5, 5, (50, 2))
    assert np.array_equal(back.in_view(probe, 2.0), views.in_view(probe, 2.0))
    assert back.view_range_m(3.0) == views.view_range_m(3.0) and back.sighted == views.sighted


@pytest.mark.parametrize("field, value", [("capacity", 10**12), ("bins", 10**9), ("capacity", 0), ("bins", -1)])
def test_camera_views_data_asking_for_an_absurd_size_is_refused_before_any_allocation(field, value):
    """A tampered results file once made `from_data` allocate capacity × bins flags first: a MemoryError."""
    data = {**CameraViews().as_data(), field: value}
    with pytest.raises(ValueError, match="is not a size these views have"):
        CameraViews.from_data(data)


def test_a_ray_address_where_no_cluster_listens_is_a_clear_error_not_a_wait(tmp_path):
    import socket

    with socket.socket() as free:
        free.bind(("127.0.0.1", 0))
        port = free.getsockname()[1]  # closed again: nothing listens there
    out = envid(*SMALL_EVAL, "--out", tmp_path, "--ray", f"127.0.0.1:{port}", timeout=120)
    assert out.returncode == 2 and f"--ray 127.0.0.1:{port}: no Ray cluster answers there" in out.stderr


def test_a_ray_worker_running_other_envid_code_is_refused_before_any_job():
    """Workers on a node with another envid would answer otherwise, silently. Here this process
    claims other code than its local Ray workers load."""
    script = ("import agent.commands.executors as e\n"
              "e._CODE_DIGEST = 'another envid'\n"
              "try:\n"
              "    e.RayCluster(None)\n"
              "except e.EnvidError as exc:\n"
              "    print(exc)\n")
    out = subprocess.run([sys.executable, "-c", script], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-1500:]
    assert "runs other envid code or configs than this machine" in out.stdout


def test_a_result_no_run_of_this_envid_wrote_is_refused_with_the_job_named(tmp_path):
    from agent.commands.eval import VISIT_CODEC, Job
    from agent.commands.executors import InProcess
    from agent.commands.parallel import JobRunner

    path = tmp_path / "r.jsonl"
    with Journal(path, "eval", {}, resume=False) as journal:
        journal.record("visit/0/0/0/own", {"run": {"world": "a", "colour": "green"}, "timeline": None})
    with Journal(path, "eval", {}, resume=True) as journal, \
            pytest.raises(EnvidError, match=r"the result of job visit/0/0/0/own is not one this run can use"):
        JobRunner(InProcess(), journal).map(lambda job, context: None, [Job(0, 0, False, False)], None, "eval",
                                            codec=VISIT_CODEC)


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="needs a device that is always full")
def test_a_full_disk_is_a_clear_error_not_a_traceback():
    with pytest.raises(EnvidError, match="cannot write the results file"):
        Journal("/dev/full", "eval", {}, resume=False)
