"""MRCLAM parsing (bad lines counted with file and line), exact odometry integration, the CLI's errors."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.offline import mrclam
from tests.conftest import REPO
from tests.schemas import check

HEADER = "# UTIAS Multi-Robot Cooperative Localization and Mapping Dataset\r\n# Time [s] ...\r\n"


def test_odometry_bad_lines_are_counted_with_their_line_numbers() -> None:
    text = HEADER + "\r\n".join([
        "10.00 \t 0.1 \t 0.0",
        "10.02 \t 0.1",            # line 4: truncated
        "10.04 \t nan \t 0.0",     # line 5: NaN
        "10.04 \t 0.1 \t 0.0",     # line 6: kept
        "10.04 \t 0.1 \t 0.0",     # line 7: duplicate stamp
        "10.01 \t 0.1 \t 0.0",     # line 8: out of order
        "10.06 \t 0.2 \t x",       # line 9: not a number
        "10.08 \t 0.2 \t 0.1",
    ]) + "\r\n"
    log, bad = mrclam.parse_odometry(text, "R_Odometry.dat")
    np.testing.assert_array_equal(log.time_s, [10.0, 10.04, 10.08])
    assert [(b.line, b.reason.split(" (")[0]) for b in bad] == [
        (4, "truncated line"), (5, "NaN or infinite value"), (9, "not a number"),
        (7, "duplicate stamp"), (8, "stamp out of order")]
    assert all(b.file == "R_Odometry.dat" for b in bad)


def test_measurements_keep_one_frame_and_skip_bad_sightings() -> None:
    text = HEADER + "\r\n".join([
        "5.0 \t 72 \t 2.0 \t 0.1",
        "5.0 \t 27 \t 3.0 \t -0.1",   # same frame, another barcode: kept
        "5.0 \t 72 \t 2.0 \t 0.1",    # line 5: same barcode twice in one frame
        "5.5 \t 72 \t -1.0 \t 0.1",   # line 6: negative range
        "5.6 \t 72 \t nan \t 0.1",    # line 7: NaN range
        "4.0 \t 72 \t 2.0 \t 0.1",    # line 8: out of order
        "6.0 \t 72.5 \t 2.0 \t 0.1",  # line 9: barcode not whole
        "6.0 \t 27 \t 2.5",           # line 10: truncated
        "6.5 \t 27 \t 2.5 \t 0.0",
    ])
    log, bad = mrclam.parse_measurements(text, "R_Measurement.dat")
    assert log.barcode.tolist() == [72, 27, 27]
    assert [b.line for b in bad] == [5, 6, 7, 8, 9, 10]
    summary = mrclam.summarise_bad_lines(bad)
    assert any(s.startswith("R_Measurement.dat:6: range -1 m is not positive") for s in summary)


def test_summary_reports_each_kind_once_with_first_line_and_count() -> None:
    bad = [mrclam.BadLine("a.dat", n, "duplicate stamp") for n in (10, 20, 30)]
    bad.append(mrclam.BadLine("a.dat", 40, "truncated line (2 of 3 fields)"))
    assert mrclam.summarise_bad_lines(bad) == [
        "a.dat:10: duplicate stamp; 3 such line(s) skipped",
        "a.dat:40: truncated line (2 of 3 fields); 1 such line(s) skipped"]


def test_dead_reckoning_follows_the_exact_arc() -> None:
    v, w = 0.2, 0.5
    t = np.arange(0.0, 10.0, 0.05)
    log = mrclam.OdometryLog(t, np.full(t.size, v), np.full(t.size, w))
    query = np.array([0.0, 1.234, 3.0, 6.2831])
    poses = mrclam.dead_reckoning(log, query)
    rho = v / w
    expected = np.column_stack([rho * np.sin(w * query), rho * (1 - np.cos(w * query)), w * query])
    np.testing.assert_allclose(poses, expected, atol=1e-12)


@settings(max_examples=40, deadline=None, derandomize=True)
@given(cuts=st.lists(st.floats(0.0, 5.0), min_size=1, max_size=20),
       v=st.floats(-0.5, 0.5), w=st.floats(-2.0, 2.0))
def test_increments_compose_back_to_the_dead_reckoned_pose(cuts: list[float], v: float, w: float) -> None:
    t = np.arange(0.0, 5.0, 0.1)
    rng = np.random.default_rng(0)
    log = mrclam.OdometryLog(t, v * rng.uniform(0.5, 1.0, t.size), w * rng.uniform(-1.0, 1.0, t.size))
    times = np.unique(np.concatenate([[0.0], cuts, [5.0]]))
    pose = np.zeros(3)
    for d in mrclam.increments(mrclam.dead_reckoning(log, times), times):
        c, s = math.cos(pose[2]), math.sin(pose[2])
        pose = pose + np.array([c * d.dx_m - s * d.dy_m, s * d.dx_m + c * d.dy_m, d.dtheta_rad])
    np.testing.assert_allclose(pose, mrclam.dead_reckoning(log, np.array([5.0]))[0], atol=1e-9)


def test_sighting_noise_grows_with_range() -> None:
    noise = mrclam.SightingNoise(0.01, 0.05, 0.02)
    np.testing.assert_allclose(noise.cov_rb(2.0), np.diag([0.11**2, 0.02**2]))


def _envid(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "agent", *args], cwd=REPO, capture_output=True, text=True,
                          timeout=120)


def test_missing_folder_or_required_file_is_one_clear_error(tmp_path) -> None:
    export = ("--export", str(tmp_path / "m.yaml"))
    out = _envid("dataset", "mrclam", str(tmp_path / "nope"), "--robot", "1", *export)
    assert out.returncode == 2
    assert out.stderr.strip().splitlines() == [f"envid: error: {tmp_path / 'nope'}: no such dataset folder"]
    out = _envid("dataset", "mrclam", str(tmp_path), "--robot", "1", *export)
    assert out.returncode == 2 and "Barcodes.dat: missing file" in out.stderr
    (tmp_path / "Barcodes.dat").write_bytes(b"\xff\xfe\x00garbage")
    out = _envid("dataset", "mrclam-truth", str(tmp_path), "--name", "x", "--db", str(tmp_path / "e.db"))
    assert out.returncode == 2 and "cannot read" in out.stderr
    assert not (tmp_path / "e.db").exists()


def test_corrupted_copy_of_a_real_run_is_reported_once_and_still_mapped(tmp_path, shared_data) -> None:
    src = shared_data / "mrclam" / "Dataset6"
    for name in ("Barcodes.dat", "Landmark_Groundtruth.dat"):
        (tmp_path / name).write_bytes((src / name).read_bytes())
    odo = (src / "Robot2_Odometry.dat").read_bytes().split(b"\r\n")[:4000]
    meas = (src / "Robot2_Measurement.dat").read_bytes().split(b"\r\n")[:300]
    odo[100] = odo[100][:12]  # truncated
    odo[200] = odo[199]  # duplicate stamp
    for row, bad_range in ((50, b"nan"), (60, b"-2.0")):
        fields = meas[row].split()
        meas[row] = b" \t ".join([fields[0], fields[1], bad_range, fields[3]])
    (tmp_path / "Robot2_Odometry.dat").write_bytes(b"\r\n".join(odo))
    (tmp_path / "Robot2_Measurement.dat").write_bytes(b"\r\n".join(meas))
    out = _envid("dataset", "mrclam", str(tmp_path), "--robot", "2", "--export", str(tmp_path / "m.yaml"))
    assert out.returncode == 0, out.stderr
    warnings = [line for line in out.stderr.splitlines() if line.startswith("envid: warning:")]
    assert any("Robot2_Odometry.dat:101: truncated line" in w for w in warnings)
    assert any("Robot2_Odometry.dat:201: duplicate stamp" in w for w in warnings)
    assert any("Robot2_Measurement.dat:51: NaN" in w for w in warnings)
    assert any("Robot2_Measurement.dat:61: range -2 m is not positive" in w for w in warnings)
    assert len(warnings) == 4
    from agent.runtime.map_yaml import load_map_yaml

    built = load_map_yaml(tmp_path / "m.yaml")
    assert len(built) >= 3 and built.metadata["dataset"] == tmp_path.name


def test_missing_optional_files_are_reported_and_the_run_goes_on(tmp_path, shared_data) -> None:
    src = shared_data / "mrclam" / "Dataset6"
    (tmp_path / "Barcodes.dat").write_bytes((src / "Barcodes.dat").read_bytes())
    odo = (src / "Robot1_Odometry.dat").read_bytes().split(b"\r\n")[:1500]
    (tmp_path / "Robot1_Odometry.dat").write_bytes(b"\r\n".join(odo))
    out = _envid("dataset", "mrclam", str(tmp_path), "--robot", "1", "--export", str(tmp_path / "m.yaml"))
    assert out.returncode == 0, out.stderr
    assert "Robot1_Measurement.dat: missing file, replaying odometry only" in out.stderr
    assert "Landmark_Groundtruth.dat: missing file" in out.stderr
    assert "map: 0 landmarks" in out.stdout


def test_learn_then_identify_prints_the_documented_json(tmp_path, shared_data) -> None:
    data, db = shared_data / "mrclam", str(tmp_path / "envs.db")
    for name, folder in (("truth-d1", "Dataset1"), ("truth-d6", "Dataset6")):
        out = _envid("dataset", "mrclam-truth", str(data / folder), "--name", name, "--db", db)
        assert out.returncode == 0, out.stderr
    out = _envid("dataset", "mrclam", str(data / "Dataset1"), "--robot", "3", "--minutes", "2",
                 "--learn", "d1-r3", "--db", db)
    assert out.returncode == 0 and "stored 'd1-r3' as environment 3" in out.stdout
    out = _envid("dataset", "mrclam", str(data / "Dataset6"), "--robot", "3", "--minutes", "1",
                 "--identify", "--db", db, "--json")
    assert out.returncode == 0, out.stderr
    report = check("dataset-mrclam-identify", json.loads(out.stdout))
    assert set(report) == {"schema_version", "dataset", "robot", "map", "final", "timeline"}
    assert (report["dataset"], report["robot"]) == ("Dataset6", 3)
    assert {"state", "env", "confidence", "score", "second_env", "second_score", "n_matched"} <= set(report["final"])
    assert [round(row["t_s"]) for row in report["timeline"]] == [15, 30, 45, 60]
    assert all(set(row) == {"t_s", "state", "env", "confidence", "n_landmarks", "consistency"}
               for row in report["timeline"])
    assert report["final"]["state"] == "identified" and report["final"]["env"] == "truth-d6"
    assert "of data" in out.stderr  # the progress line
