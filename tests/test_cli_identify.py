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
from tests.envdb_files import poison
from tests.map_generators import transformed
from tests.schemas import check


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
        result = check("identify", json.loads(out.stdout))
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


def _strict_json(text: str):
    """Parse JSON refusing NaN and Infinity (which Python's json writes and reads by default)."""
    def refuse(constant: str):
        raise AssertionError(f"{constant} in the output")
    return json.loads(text, parse_constant=refuse)


def test_a_poisoned_stored_map_never_makes_an_answer_nan(tmp_path):
    """The issue: a stored map with a 1e300 mean made `identify` print `confidence nan` with rc 0."""
    db_path = tmp_path / "envs.db"
    a = load_world(CONFIG_DIR / "worlds" / "aibo_place_a.yaml").as_map(0.05)
    with EnvDatabase(db_path) as db:
        db.store_many([a, a.with_name("poisoned")])
    poison(db_path, 2, mean_x_m=1e300, cov_xx_m2=1e308, cov_yy_m2=1e308)  # as an older envid, without limits
    save_map_yaml(a.with_name("seen"), tmp_path / "seen.yaml")
    out = envid("identify", str(tmp_path / "seen.yaml"), "--db", str(db_path), "--json")
    assert out.returncode == 0, out.stderr
    result = _strict_json(out.stdout)
    assert (result["state"], result["env"]) == ("identified", "aibo-place-a") and 0 < result["confidence"] <= 1
    assert [r["env"] for r in result["ranking"]] == ["aibo-place-a"]
    assert "environment 2 'poisoned' left out" in out.stderr and "limits.max_extent_m" in out.stderr
    text = envid("identify", str(tmp_path / "seen.yaml"), "--db", str(db_path))
    assert text.returncode == 0 and "nan" not in text.stdout.lower()


def test_identify_reads_the_database_without_writing_it(tmp_path):
    db_path = tmp_path / "envs.db"
    with EnvDatabase(db_path) as db:
        db.store(load_world(CONFIG_DIR / "worlds" / "aibo_place_a.yaml").as_map(0.05))
        save_map_yaml(db.get(1), tmp_path / "seen.yaml")
    before = db_path.read_bytes()
    assert envid("identify", str(tmp_path / "seen.yaml"), "--db", str(db_path)).returncode == 0
    assert db_path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["envs.db", "seen.yaml"]
