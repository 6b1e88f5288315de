"""`envid identify` end to end through the command line."""

import json
import subprocess
import sys

import numpy as np

from agent.config_files import CONFIG_DIR
from agent.models.landmark_map import LandmarkMap
from agent.models.world import load_world
from agent.runtime.envdb import EnvDatabase
from agent.runtime.map_yaml import save_map_yaml
from tests.conftest import REPO
from tests.map_generators import transformed


def envid(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "agent", *args], cwd=REPO, capture_output=True, text=True,
                          timeout=60)


def test_identify_a_moved_noisy_map_against_the_sdr4x_worlds(tmp_path):
    db_path = tmp_path / "envs.db"
    worlds = [load_world(CONFIG_DIR / "worlds" / f"sdr4x_{c}.yaml") for c in "abcdefghij"]
    with EnvDatabase(db_path) as db:
        for w in worlds:
            db.store(w.as_map(0.05))
    rng = np.random.default_rng(4)
    d = worlds[3].as_map(0.05)
    noisy = LandmarkMap(d.ids, d.means_m + rng.normal(scale=0.03, size=d.means_m.shape), d.covs_m2, "seen")
    save_map_yaml(transformed(noisy, 2.0, np.array([3.0, -1.0]), "seen"), tmp_path / "seen.yaml")
    for method in ("closed-form", "mahalanobis"):
        out = envid("identify", str(tmp_path / "seen.yaml"), "--db", str(db_path),
                    "--method", method, "--json")
        assert out.returncode == 0, out.stderr
        result = json.loads(out.stdout)
        assert (result["state"], result["env"], result["method"]) == ("identified", "sdr4x-d", method)
        assert result["second_score"] >= 3 * result["score"]
        assert result["ranking"][0]["env"] == "sdr4x-d" and len(result["ranking"]) == 10
    text = envid("identify", str(tmp_path / "seen.yaml"), "--db", str(db_path))
    assert text.returncode == 0 and text.stdout.startswith("identified: sdr4x-d")


def test_identify_errors_are_one_line_and_exit_2(tmp_path):
    missing = envid("identify", str(tmp_path / "none.yaml"), "--db", str(tmp_path / "none.db"))
    assert missing.returncode == 2
    assert missing.stderr.count("\n") == 1 and "envid: error:" in missing.stderr
    bad = tmp_path / "bad.yaml"
    bad.write_text("envid_map: 1\nname: x\nlandmarks: [{id: A, mean_m: [0, 0], cov_m2: [[1, 0], [0, -1]]}]\n")
    with EnvDatabase(tmp_path / "envs.db"):
        pass
    out = envid("identify", str(bad), "--db", str(tmp_path / "envs.db"))
    assert out.returncode == 2 and "bad.yaml" in out.stderr and "cov_m2" in out.stderr


def test_every_subcommand_has_help():
    top = envid("--help")
    assert top.returncode == 0
    from agent.cli import COMMANDS

    for command in (name.rsplit(".", 1)[1] for name in COMMANDS):
        out = envid(command, "--help")
        assert out.returncode == 0 and "usage: envid " + command in out.stdout
