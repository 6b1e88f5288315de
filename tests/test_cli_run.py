"""`envid run` at start-up: a bad config, database, camera or link is one line and exit code 2."""

import subprocess
import sys

import pytest

from tests.conftest import REPO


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


def test_bad_link_address_is_one_line(tmp_path):
    out = envid("run", "--link", "carrier-pigeon", "--db", str(tmp_path / "envs.db"))
    assert out.returncode == 2 and "unknown link address" in out.stderr and out.stderr.count("\n") == 1


def test_a_silent_link_runs_to_the_end(tmp_path):
    out = envid("run", "--link", "loop://", "--db", str(tmp_path / "envs.db"), "--duration-s", "1.5", "--json")
    assert out.returncode == 0, out.stderr
    assert '"state": "undefined"' in out.stdout and '"ticks": ' in out.stdout
