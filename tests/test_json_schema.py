"""The JSON contract (docs/schema/): every schema is valid draft 2020-12, the shared names have
one definition, the commands not validated where their own tests run them are run here on tiny
inputs, and trace files from before schema_version still read.

Where a command's own tests already run it (db, identify, run, replay, console status, detect,
calibrate, eval, dataset mrclam --identify) they validate its output there (tests/schemas.py).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from jsonschema import Draft202012Validator

from agent.commands import demo
from agent.errors import EnvidError
from agent.method.identify import MapIndex, estimate_as_dict, identify
from agent.models.landmark_map import LandmarkMap
from agent.runtime.trace import read_trace, trace_line
from tests.conftest import REPO
from tests.schemas import SCHEMA_DIR, check, schemas

# One schema per output (docs/schema/README.md); common.json holds the shared definitions.
OUTPUTS = ("db-list", "db-show", "identify", "run", "replay", "status", "trace", "eval", "demo", "calibrate",
           "dataset-mrclam-identify", "dataset-mrclam-noise", "detect", "bench", "emulator")
# Names that mean the same thing wherever they appear: each is common.json's definition.
SHARED = ("schema_version", "state", "env_id", "env", "second_env_id", "second_env", "confidence", "p_new",
          "score", "second_score", "n_matched", "n_landmarks", "reason", "changed_landmarks", "t_s", "map_time_us")
# The one key of that name that means something else: the map filter's own state (warming-up,
# consistent, ...), an existing key of the consistency report, documented in docs/schema/README.md.
OTHER_MEANING = {("common.json", "/$defs/consistency/state")}


def envid(*args: str | Path, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "agent", *map(str, args)], cwd=REPO, capture_output=True,
                          text=True, timeout=timeout)


def test_every_output_has_a_valid_schema_listed_in_the_readme():
    readme = (SCHEMA_DIR / "README.md").read_text(encoding="utf-8")
    assert set(schemas()) == {f"{name}.json" for name in OUTPUTS} | {"common.json"}
    for name, schema in schemas().items():
        Draft202012Validator.check_schema(schema)
        assert schema["$schema"] == "https://json-schema.org/draft/2020-12/schema", name
        assert f"`{name}`" in readme, f"{name} is not listed in docs/schema/README.md"


def _properties(node, path=""):
    """(path, name, subschema) of every property declared anywhere in a schema."""
    if isinstance(node, dict):
        for name, sub in node.get("properties", {}).items():
            yield f"{path}/{name}", name, sub
        for key, value in node.items():
            yield from _properties(value, f"{path}/{key}")
    elif isinstance(node, list):
        for i, value in enumerate(node):
            yield from _properties(value, f"{path}/{i}")


def test_a_shared_name_has_one_definition_in_every_schema():
    """A key named env, state, n_landmarks, ... is common.json's definition of it wherever it is
    declared, so it has the same meaning and type in every output."""
    seen = set()
    for file, schema in schemas().items():
        prefix = "#" if file == "common.json" else "common.json#"
        for path, name, sub in _properties(schema):
            if name in SHARED and not path.startswith(f"/$defs/{name}/") and (file, path) not in OTHER_MEANING:
                assert sub == {"$ref": f"{prefix}/$defs/{name}"}, f"{file}{path}: {sub}"
                seen.add(name)
    assert seen == set(SHARED)


def test_every_output_with_an_estimate_has_the_estimate_keys_of_estimate_as_dict():
    current = LandmarkMap.isotropic(["A", "B", "C"], [[0, 0], [1, 0], [0, 1]], 0.05)
    keys = list(estimate_as_dict(identify(current, MapIndex.from_maps([(1, current)]))))
    estimate = schemas()["common.json"]["$defs"]["estimate"]
    assert list(estimate["properties"]) == keys and estimate["required"] == keys
    with_estimate = {"identify", "trace", "dataset-mrclam-identify"}
    for name in with_estimate:
        assert "common.json#/$defs/estimate" in json.dumps(schemas()[f"{name}.json"]), name
    assert schemas()["status.json"]["$defs"]["fields"]["allOf"] == [{"$ref": "common.json#/$defs/estimate"}]


def test_demo_json_and_its_traces(tmp_path):
    """Six visits of the demo, short: the summary and every trace line it wrote validate."""
    out = envid("demo", "--mode", "observations", "--duration-s", "30", "--out", tmp_path, "--json", timeout=300)
    assert out.returncode in (0, 1), out.stderr[-800:]
    visits = check("demo", json.loads(out.stdout))["visits"]
    assert [(v["place"], v["phase"]) for v in visits] == [(p, ph) for ph in ("learn", "identify") for p in "abc"]
    traces = sorted(tmp_path.glob("*.trace.jsonl"))
    assert len(traces) == 6
    lines = [json.loads(line) for t in traces for line in t.read_text().splitlines()]
    for line in lines:
        check("trace", line)
    assert {line["state"] for line in lines} >= {"undefined", "identified"}


def test_emulator_json():
    out = envid("emulator", "--world", "sdr4x_b", "--link", "loop://", "--mode", "observations",
                "--duration-s", "2", "--wait-for-agent", "0", "--json")
    assert out.returncode == 0, out.stderr
    assert check("emulator", json.loads(out.stdout))["world"] == "sdr4x-b"


def test_bench_json_of_one_group():
    out = envid("bench", "--only", "ekf_step_ms", "--json")
    assert out.returncode == 0, out.stderr
    assert set(check("bench", json.loads(out.stdout))) == {"schema_version", "ekf_step_ms"}


def test_dataset_mrclam_noise_json(shared_data):
    out = envid("dataset", "mrclam-noise", shared_data / "mrclam" / "Dataset6", "--robot", "1", "--json")
    assert out.returncode == 0, out.stderr
    assert check("dataset-mrclam-noise", json.loads(out.stdout))["sightings"] > 0


def _old_trace_line(estimate) -> str:
    """A trace line as envid wrote it before schema_version: the same keys without it."""
    entry = json.loads(trace_line(1.5, estimate))
    del entry["schema_version"], entry["map_time_us"]
    return json.dumps(entry) + "\n"


def test_traces_written_before_schema_version_still_read(tmp_path):
    """`envid demo` reads the traces back: lines from before schema_version (and map_time_us) are
    read as version 1, lines of a later version are refused with the file and line."""
    stored = LandmarkMap.isotropic(["A", "B", "C"], [[0, 0], [1, 0], [0, 1]], 0.05, "place-a")
    estimate = identify(stored, MapIndex.from_maps([(1, stored)]))
    path = tmp_path / "old.trace.jsonl"
    path.write_text(_old_trace_line(estimate) + trace_line(2.0, estimate))
    old, new = read_trace(path)
    assert old["schema_version"] == new["schema_version"] == 1
    assert (old["env"], old["n_landmarks"], old["t_s"]) == ("place-a", 3, 1.5)
    rows = demo.summarise([{"visit": demo.Visit("a", "identify", 1), "trace": str(path),
                            "final": {**check("status", _status_like(estimate)), "learned": [],
                                      "loop": {"p99_ms": 1.0}, "pipeline": {"frames_dropped": 0}}}])
    assert rows[0]["correct"] and rows[0]["time_to_correct_s"] == 1.5 and rows[0]["landmarks_at_correct"] == 3
    path.write_text(json.dumps({**json.loads(trace_line(2.0, estimate)), "schema_version": 2}) + "\n")
    with pytest.raises(EnvidError, match=r"old.trace.jsonl:1: trace schema_version 2"):
        read_trace(path)


def _status_like(estimate) -> dict:
    """A console status of `estimate` (the keys status.json requires)."""
    return {"schema_version": 1, **estimate_as_dict(estimate), "n_mapped": estimate.n_landmarks,
            "exploration_finished": True, "db_revision": 1, "calibration": {"calibrated": False},
            "peer_alive": True, "session": 1, "reboots": 0, "version": "0",
            "consistency": {"nis_mean": None, "nis_band": [1.6, 2.4], "nis_samples": 0, "in_band_share": None,
                            "gated_share": 0.0, "noise_scale": 1.0, "sighting_noise_scale": 1.0,
                            "state": "warming-up"}}
