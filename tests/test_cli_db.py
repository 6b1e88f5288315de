"""`envid db ...` through the real command line (a subprocess per call)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from agent.cli import main
from agent.models.landmark_map import LandmarkMap
from agent.models.world import load_world
from agent.runtime.map_yaml import load_map_yaml, map_to_yaml_text, save_map_yaml
from tests.map_generators import transformed
from tests.schemas import check

REPO = Path(__file__).resolve().parent.parent
WORLD_A = REPO / "configs" / "worlds" / "sdr4x_a.yaml"
WORLD_B = REPO / "configs" / "worlds" / "sdr4x_b.yaml"
VERBS = ("list", "show", "import", "export", "update", "rm", "rename", "import-world")


def envid(*args: str | Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "agent", *map(str, args)], cwd=REPO,
                          capture_output=True, text=True, timeout=60)


def ok(*args: str | Path) -> str:
    done = envid(*args)
    assert done.returncode == 0, done.stderr
    return done.stdout


def fails(*args: str | Path, match: str) -> str:
    """Exit status 2 and ONE line on stderr that contains `match`."""
    done = envid(*args)
    assert done.returncode == 2, (done.stdout, done.stderr)
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("envid: error:") and match in lines[0], done.stderr
    return lines[0]


def test_every_verb_has_help(capsys) -> None:
    assert all(verb in ok("db", "--help") for verb in VERBS)
    for verb in VERBS:  # in-process: the same parser, without a process start per verb
        with pytest.raises(SystemExit) as info:
            main(["db", verb, "--help"])
        assert info.value.code == 0 and "--db DB" in capsys.readouterr().out


def test_world_import_list_show_export_import_rename_rm(tmp_path) -> None:
    db = tmp_path / "env.db"
    assert "stored environment 1 'sdr4x-a' (6 landmarks)" in ok("db", "import-world", WORLD_A, "--db", db)
    ok("db", "import-world", WORLD_B, "--db", db, "--name", "other", "--sigma-m", "0.1")
    records = check("db-list", json.loads(ok("db", "list", "--db", db, "--json")))["environments"]
    assert [(r["env_id"], r["env"], r["n_landmarks"], r["source"], r["robot"]) for r in records] == [
        (1, "sdr4x-a", 6, "world", "sdr4x"), (2, "other", 6, "world", "sdr4x")]
    table = ok("db", "list", "--db", db).splitlines()
    assert table[0].split()[:3] == ["ID", "NAME", "LANDMARKS"] and table[2].split()[:3] == ["2", "other", "6"]

    shown = check("db-show", json.loads(ok("db", "show", "other", "--db", db, "--json")))
    world_b = load_world(WORLD_B)
    assert [lm["id"] for lm in shown["landmarks"]] == list(world_b.ids())
    assert [lm["mean_m"] for lm in shown["landmarks"]] == world_b.positions_m().tolist()
    assert all(lm["cov_m2"] == [[0.1**2, 0.0], [0.0, 0.1**2]] for lm in shown["landmarks"])
    assert "sdr4x-a" in ok("db", "show", "1", "--db", db).splitlines()[0]

    out = tmp_path / "a.yaml"
    ok("db", "export", "sdr4x-a", out, "--db", db)
    exported = load_map_yaml(out)
    assert exported.ids == load_world(WORLD_A).ids() and exported.metadata["env_id"] == 1
    ok("db", "import", out, "--db", db, "--name", "copy")
    copy = json.loads(ok("db", "show", "copy", "--db", db, "--json"))
    original = json.loads(ok("db", "show", "1", "--db", db, "--json"))
    assert copy["landmarks"] == original["landmarks"]  # exact through YAML and back

    ok("db", "rename", "copy", "hall", "--db", db)
    ok("db", "rm", "1", "--db", db)
    names = [r["env"] for r in json.loads(ok("db", "list", "--db", db, "--json"))["environments"]]
    assert names == ["other", "hall"]


def test_errors_are_one_line_and_change_nothing(tmp_path) -> None:
    db = tmp_path / "env.db"
    ok("db", "import-world", WORLD_A, "--db", db)
    before = ok("db", "list", "--db", db, "--json")
    good = load_world(WORLD_A).as_map(0.05, "good")
    bad = tmp_path / "bad.yaml"
    bad.write_text(map_to_yaml_text(good).replace("0.0025000000000000005, 0.0]", "0.0025, 9.0]", 1))
    fails("db", "import", bad, "--db", db, match=f"{bad}: landmarks[0].cov_m2")
    fails("db", "import", bad, "--db", db, match="(map 'good': landmark")  # the map's own name, not ''
    fails("db", "import-world", WORLD_A, "--db", db, match="already exists")
    fails("db", "show", "7", "--db", db, match="no environment with id 7")
    fails("db", "rename", "sdr4x-a", "12", "--db", db, match="not a number")
    fails("db", "rm", "nowhere", "--db", db, match="no environment named 'nowhere'")
    fails("db", "import", tmp_path / "missing.yaml", "--db", db, match="cannot read")
    fails("db", "import-world", "no_such_world", "--db", db, match="no shipped world of that name (shipped: aibo")
    assert ok("db", "list", "--db", db, "--json") == before


def test_import_world_takes_a_shipped_world_by_name_as_the_emulator_does(tmp_path) -> None:
    db = tmp_path / "env.db"
    assert "stored environment 1 'sdr4x-b' (6 landmarks)" in ok("db", "import-world", "sdr4x_b", "--db", db)
    shown = json.loads(ok("db", "show", "sdr4x-b", "--db", db, "--json"))
    assert [lm["mean_m"] for lm in shown["landmarks"]] == load_world(WORLD_B).positions_m().tolist()
    fails("db", "list", "--db", tmp_path / "missing.db", match="no such environment database")
    assert not (tmp_path / "missing.db").exists()


@pytest.mark.parametrize("verb", [["list"], ["import-world", str(WORLD_A)]])
def test_a_file_that_is_not_a_database_is_refused_untouched(tmp_path, verb) -> None:
    path = tmp_path / "notes.txt"
    path.write_text("my notes\n" * 100)
    before = path.read_bytes()
    fails("db", *verb, "--db", path, match="not an envid database")
    assert path.read_bytes() == before


def test_import_world_stores_the_facings_which_show_and_export_carry(tmp_path) -> None:
    db = tmp_path / "env.db"
    ok("db", "import-world", WORLD_A, "--db", db)
    ok("db", "import-world", WORLD_B, "--db", db, "--facing-sd-deg", "2")
    facings = [lm.facing_rad for lm in load_world(WORLD_A).landmarks]
    for env, sd_deg in (("sdr4x-a", 5.0), ("sdr4x-b", 2.0)):  # the documented default, then the option
        shown = check("db-show", json.loads(ok("db", "show", env, "--db", db, "--json")))
        assert shown["envid_map"] == 2
        assert all(lm["facing_var_rad2"] == np.radians(sd_deg) ** 2 and "class" not in lm for lm in shown["landmarks"])
    shown = json.loads(ok("db", "show", "sdr4x-a", "--db", db, "--json"))
    assert [lm["facing_rad"] for lm in shown["landmarks"]] == facings
    table = ok("db", "show", "sdr4x-a", "--db", db).splitlines()
    assert table[1].split()[-3:] == ["CLASS", "FACING_DEG", "SD_DEG"] and table[2].split()[-2:][1] == "5.0"
    out = tmp_path / "a.yaml"
    ok("db", "export", "sdr4x-a", out, "--db", db)
    exported = load_map_yaml(out)
    assert exported.facing_rad.tolist() == facings and exported.classes == exported.ids
    ok("db", "import", out, "--db", db, "--name", "copy")
    assert json.loads(ok("db", "show", "copy", "--db", db, "--json"))["landmarks"] == shown["landmarks"]


def test_import_world_stores_the_classes_of_landmarks_that_look_alike(tmp_path) -> None:
    world = tmp_path / "beacons.yaml"
    world.write_text("name: beacons\nbounds_m: [-2, -1.5, 2, 1.5]\nlandmarks:\n"
                     "  - {id: 'YB#1', class: YB, x_m: 2.0, y_m: -0.3, facing_deg: 180}\n"
                     "  - {id: beacon7, class: YB, x_m: 2.0, y_m: 0.3, facing_deg: 180}\n"
                     "  - {id: RGB, x_m: -2.0, y_m: 0.0, facing_deg: 0}\n")
    db = tmp_path / "env.db"
    ok("db", "import-world", world, "--db", db)
    shown = check("db-show", json.loads(ok("db", "show", "beacons", "--db", db, "--json")))
    assert [(lm["id"], lm.get("class")) for lm in shown["landmarks"]] == [("YB#1", "YB"), ("beacon7", "YB"),
                                                                           ("RGB", None)]
    out = tmp_path / "beacons-map.yaml"
    ok("db", "export", "beacons", out, "--db", db)
    assert load_map_yaml(out).classes == ("YB", "YB", "RGB")


def test_bad_arguments_exit_2() -> None:
    assert envid("db", "import-world", WORLD_A, "--db", "x.db", "--sigma-m", "nan").returncode == 2
    for sd in ("0", "-1", "inf", "wide"):
        assert envid("db", "import-world", WORLD_A, "--db", "x.db", "--facing-sd-deg", sd).returncode == 2
    assert envid("db", "list").returncode == 2  # --db is required


def test_a_changed_room_is_named_then_updated_in_place(tmp_path) -> None:
    """The lab's L07 was moved by 1 m: identify names it; `db update` stores the room as it is now,
    under the same id and name, and the next visit fits it closely and names nothing."""
    rng = np.random.default_rng(21)
    ids = [f"L{i:02d}" for i in range(16)]
    stored = rng.uniform(-4, 4, (16, 2))
    now = stored.copy()
    now[7] += [0.0, 1.0]

    def visit(name: str) -> Path:  # the room as the robot maps it now, in its own frame
        seen = LandmarkMap.isotropic(ids, now + rng.normal(scale=0.02, size=(16, 2)), 0.05, name)
        path = tmp_path / f"{name}.yaml"
        save_map_yaml(transformed(seen, rng.uniform(-3, 3), rng.uniform(-2, 2, 2), name), path)
        return path

    db = tmp_path / "env.db"
    for name, layout in (("lab", stored), ("hall", rng.uniform(-4, 4, (16, 2)))):
        save_map_yaml(LandmarkMap.isotropic(ids, layout, 0.05, name), tmp_path / f"{name}-stored.yaml")
        ok("db", "import", tmp_path / f"{name}-stored.yaml", "--db", db)
    first = check("identify", json.loads(ok("identify", visit("first"), "--db", db, "--json")))
    assert (first["state"], first["env_id"], first["changed"], first["n_changed"], first["changed_landmarks"]) \
        == ("identified", 1, True, 1, ["L07"])

    assert ok("db", "update", "lab", tmp_path / "first.yaml", "--db", db).strip() == \
        "updated environment 1 'lab': 16 landmarks (was 16)"
    records = json.loads(ok("db", "list", "--db", db, "--json"))
    assert [(r["env_id"], r["env"]) for r in records["environments"]] == [(1, "lab"), (2, "hall")]
    second = json.loads(ok("identify", visit("second"), "--db", db, "--json"))
    assert (second["state"], second["env_id"], second["env"], second["changed"]) == ("identified", 1, "lab", False)
    # W: the moved landmark no longer costs, and the fit is within what the covariances allow (E χ²(2) = 2)
    assert second["score"] < first["score"] / 2 and second["score"] < 2.0

    before = ok("db", "show", "1", "--db", db, "--json")
    empty = tmp_path / "empty.yaml"
    empty.write_text("envid_map: 1\nname: empty\nlandmarks: []\n")
    fails("db", "update", "nowhere", tmp_path / "second.yaml", "--db", db, match="no environment named 'nowhere'")
    fails("db", "update", "7", tmp_path / "second.yaml", "--db", db, match="no environment with id 7")
    fails("db", "update", "1", tmp_path / "missing.yaml", "--db", db, match="cannot read")
    fails("db", "update", "1", empty, "--db", db, match="has no landmarks")
    fails("db", "update", "1", WORLD_A, "--db", db, match="envid_map")  # a world file, not a map
    fails("db", "update", "1", tmp_path / "second.yaml", "--db", tmp_path / "missing.db",
          match="no such environment database")
    assert ok("db", "show", "1", "--db", db, "--json") == before


def test_maps_outside_the_limits_are_refused_before_the_database_is_touched(tmp_path) -> None:
    """The issue's import of a 1e300 mean and a 1e308 covariance was stored, with rc 0."""
    db = tmp_path / "env.db"
    ok("db", "import-world", WORLD_A, "--db", db)
    before = ok("db", "list", "--db", db, "--json")
    text = map_to_yaml_text(load_world(WORLD_A).as_map(0.05, "extreme"))
    extreme = tmp_path / "extreme.yaml"
    extreme.write_text(text.replace("mean_m: [2.0, -0.8]", "mean_m: [1.0e+300, -0.8]", 1))
    fails("db", "import", extreme, "--db", db, match=f"{extreme}: landmarks[0].mean_m: expected |x| and |y|")
    extreme.write_text(text.replace("0.0025000000000000005, 0.0]", "1.0e+308, 0.0]", 1))
    fails("db", "import", extreme, "--db", db, match="landmarks[0].cov_m2: expected variances between")
    fails("db", "import-world", WORLD_B, "--db", db, "--sigma-m", "1e-9", match="limits.min_variance_m2")
    assert ok("db", "list", "--db", db, "--json") == before
    fails("db", "import-world", WORLD_B, "--db", tmp_path / "new.db", "--sigma-m", "1e5",
          match="with --sigma-m 100000: landmark 'GBY': cov_m2: expected variances")
    assert not (tmp_path / "new.db").exists()


def test_size_limits_come_from_the_config(tmp_path) -> None:
    db = tmp_path / "env.db"
    seen = tmp_path / "seen.yaml"
    seen.write_text(map_to_yaml_text(load_world(WORLD_A).as_map(0.05, "seen")).replace("0.0025000000000000005",
                                                                                         "2.5e-3"))
    small = tmp_path / "small.yaml"
    small.write_text("limits: {max_map_file_bytes: 200}\n")
    few = tmp_path / "few.yaml"
    few.write_text("limits: {max_landmarks_per_map: 5}\n")
    fails("db", "import", seen, "--db", db, "--config", small, match="the file is larger than 200 bytes")
    fails("db", "import", seen, "--db", db, "--config", few, match="landmarks: expected at most 5 landmarks")
    fails("db", "import-world", WORLD_B, "--db", db, "--config", few, match="limits.max_landmarks_per_map (5)")
    assert "stored environment 1 'seen' (6 landmarks)" in ok("db", "import", seen, "--db", db)  # `2.5e-3` read
    fails("db", "show", "seen", "--db", db, "--config", few, match="is outside the limits")
