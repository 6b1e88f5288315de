"""`envid run` at start-up: a bad config, database, camera or link is one line and exit code 2."""

import json
import socket
import subprocess
import sys

import pytest

from agent.runtime.settings import load_agent_config
from tests.conftest import REPO
from tests.schemas import check


def envid(*args: str, cwd=REPO) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "agent", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=60)


@pytest.mark.parametrize(("make", "args", "message"), [
    (lambda d: (d / "bad.yaml").write_text("identify: {min_ratio: 0}\n"), ["--config", "{d}/bad.yaml"],
     "identify.min_ratio"),
    (lambda d: (d / "bad.yaml").write_text("loop: [1,\n"), ["--config", "{d}/bad.yaml"], "malformed YAML"),
    (lambda d: (d / "not.db").write_bytes(b"not a database at all" * 100), ["--db", "{d}/not.db"],
     "not.db"),
    (lambda d: None, ["--camera", "{d}/no-such-camera.mp4"], "no-such-camera"),
    (lambda d: None, ["--robot", "hexapod"], "no such robot profile"),
])
def test_start_up_errors(tmp_path, make, args, message):
    make(tmp_path)
    args = [a.replace("{d}", str(tmp_path)) for a in args]
    out = envid("run", "--link", "loop://", "--db", str(tmp_path / "envs.db"), *args, "--duration-s", "1")
    assert out.returncode == 2, (out.stdout, out.stderr)
    assert message in out.stderr and out.stderr.count("\n") == 1, out.stderr


def test_a_camera_larger_than_the_profiles_is_refused_before_the_database_is_made(tmp_path):
    import cv2
    import numpy as np
    path = tmp_path / "big.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (352, 288))
    writer.write(np.zeros((288, 352, 3), np.uint8))
    writer.release()
    out = envid("run", "--link", "loop://", "--db", str(tmp_path / "envs.db"), "--robot", "aibo",
                "--camera", str(path), "--duration-s", "1")
    assert out.returncode == 2, (out.stdout, out.stderr)
    assert "352x288 px, more than the camera's 176x144" in out.stderr and out.stderr.count("\n") == 1, out.stderr
    assert not (tmp_path / "envs.db").exists()


def test_bad_link_address_is_one_line(tmp_path):
    out = envid("run", "--link", "carrier-pigeon", "--db", str(tmp_path / "envs.db"))
    assert out.returncode == 2 and "unknown link address" in out.stderr and out.stderr.count("\n") == 1


def test_a_silent_link_runs_to_the_end(tmp_path):
    out = envid("run", "--link", "loop://", "--db", str(tmp_path / "envs.db"), "--duration-s", "1.5", "--json")
    assert out.returncode == 0, out.stderr
    assert '"state": "undefined"' in out.stdout and '"ticks": ' in out.stdout
    check("run", json.loads(out.stdout))


def _robot_time_run(tmp_path, duration_s: float, kill_emulator: bool):
    """`run --robot-time --json` against `envid emulator` on a pty; the emulator ends its run
    (it powers off) or, kill_emulator, is killed once the agent has started (a hang-up)."""
    emulator = subprocess.Popen([sys.executable, "-m", "agent", "emulator", "--world", "sdr4x_a", "--link", "pty",
                                 "--mode", "observations", "--duration-s", str(duration_s)],
                                cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        line = emulator.stdout.readline()
        assert line.startswith("pty: "), line
        agent = subprocess.Popen([sys.executable, "-m", "agent", "run", "--robot-time", "--link", line[5:].strip(),
                                  "--db", str(tmp_path / "envs.db"), "--json"],
                                 cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        if kill_emulator:
            agent.stderr.readline()  # "created a new environment database": the loop is about to run
            emulator.kill()
        out, err = agent.communicate(timeout=120)
    finally:
        emulator.kill()
        emulator.wait(timeout=60)
    assert agent.returncode == 0, err
    return check("run", json.loads(out.strip().splitlines()[-1])), err


def test_robot_time_ends_when_the_robot_powers_off(tmp_path):
    """The emulator's run ends with its power-off heartbeat: the agent has read the whole run, its
    robot time stops at the emulator's last stamp (no running away), rc 0."""
    duration_s = 3.0
    final, err = _robot_time_run(tmp_path, duration_s, kill_emulator=False)
    assert "run ended: the robot powered off at robot time 3.0 s" in err
    assert final["robot_time"]["ended"] and final["link"]["peer_power_offs"] == 1
    rate_hz = load_agent_config().loop.rate_hz
    assert final["ticks"] <= duration_s * rate_hz + 2  # robot time ended with the robot's stream


def test_robot_time_ends_when_the_emulator_has_gone(tmp_path):
    """An emulator that dies without a word: the hang-up ends the run with a clear line, rc 0."""
    final, err = _robot_time_run(tmp_path, 600.0, kill_emulator=True)
    assert "run ended: the link to the robot hung up" in err
    assert final["robot_time"]["ended"] and final["link"]["transport_losses"] == 1
    assert final["link"]["peer_power_offs"] == 0


def test_a_taken_console_port_leaves_no_new_database(tmp_path):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen(1)
        port = taken.getsockname()[1]
        out = envid("run", "--link", "loop://", "--db", str(tmp_path / "envs.db"), "--console",
                    f"tcpin:127.0.0.1:{port}", "--duration-s", "1")
    assert out.returncode == 2 and out.stderr.count("\n") == 1, out.stderr
    assert list(tmp_path.iterdir()) == []


def test_a_new_database_is_announced_never_silent(tmp_path):
    out = envid("run", "--link", "loop://", "--db", str(tmp_path / "envs.db"), "--duration-s", "0.2")
    assert out.returncode == 0, out.stderr
    assert f"created a new environment database {tmp_path / 'envs.db'}" in out.stderr
    again = envid("run", "--link", "loop://", "--db", str(tmp_path / "envs.db"), "--duration-s", "0.2")
    assert again.returncode == 0 and "created" not in again.stderr


def test_replay_reads_the_database_and_creates_none_unless_told_to_learn(tmp_path):
    log = tmp_path / "empty.tlog"
    log.write_bytes(b"")
    out = envid("replay", str(log), "--db", str(tmp_path / "envs.db"), "--json")
    assert out.returncode == 2 and "no such environment database" in out.stderr, out.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty.tlog"]
    learned = envid("replay", str(log), "--db", str(tmp_path / "envs.db"), "--learn", "--json")
    assert learned.returncode == 0 and "created a new environment database" in learned.stderr, learned.stderr
    check("replay", json.loads(learned.stdout))
    before = (tmp_path / "envs.db").read_bytes()
    assert envid("replay", str(log), "--db", str(tmp_path / "envs.db")).returncode == 0
    assert (tmp_path / "envs.db").read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty.tlog", "envs.db"]
