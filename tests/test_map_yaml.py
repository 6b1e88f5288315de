"""Map YAML files: exact round trip, atomic writes, and errors that name the file and the key."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings

from agent.errors import ConfigError, MapError
from agent.models.bounds import InputLimits
from agent.models.landmark_map import LandmarkMap
from agent.models.world import load_world
from agent.runtime.map_yaml import load_map_yaml, map_from_yaml_text, map_to_data, map_to_yaml_text, save_map_yaml
from tests.map_strategies import landmark_maps

GOOD = """\
envid_map: 1
name: room
metadata: {source: world, robot: aibo, created: "2026-01-01T00:00:00Z"}
landmarks:
  - {id: RGB, mean_m: [1.0, 2.0], cov_m2: [[0.01, 0.002], [0.002, 0.04]]}
  - {id: GBY, mean_m: [-1, 0.5], cov_m2: [[0.01, 0], [0, 0.01]]}
"""


@settings(max_examples=100, derandomize=True, deadline=None)
@given(landmark_maps())
def test_yaml_text_round_trip_is_exact(landmark_map: LandmarkMap) -> None:
    back = map_from_yaml_text(map_to_yaml_text(landmark_map), "generated")
    assert back == landmark_map  # ids, name, metadata, and means/covs bit for bit
    assert back.means_m.tobytes() == landmark_map.means_m.tobytes()
    assert back.covs_m2.tobytes() == landmark_map.covs_m2.tobytes()
    assert back.classes == landmark_map.classes
    assert back.facing_rad.tobytes() == landmark_map.facing_rad.tobytes()
    assert back.facing_var_rad2.tobytes() == landmark_map.facing_var_rad2.tobytes()


@settings(max_examples=30, derandomize=True, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(landmark_maps())
def test_file_round_trip_is_exact_and_leaves_no_temporary_files(tmp_path, landmark_map) -> None:
    path = tmp_path / "map.yaml"
    save_map_yaml(landmark_map, path)
    save_map_yaml(landmark_map, path)  # overwriting an existing file
    assert load_map_yaml(path) == landmark_map
    assert sorted(p.name for p in tmp_path.iterdir()) == ["map.yaml"]


def test_reads_the_documented_format() -> None:
    m = map_from_yaml_text(GOOD, "room.yaml")
    assert m.ids == ("RGB", "GBY") and m.name == "room"
    np.testing.assert_array_equal(m.means_m, [[1.0, 2.0], [-1.0, 0.5]])
    np.testing.assert_array_equal(m.covs_m2[0], [[0.01, 0.002], [0.002, 0.04]])
    assert dict(m.metadata) == {"source": "world", "robot": "aibo", "created": "2026-01-01T00:00:00Z"}


GOOD_V2 = """\
envid_map: 2
name: hall
landmarks:
  - {id: "Y#1", class: Y, mean_m: [1.0, 2.0], cov_m2: [[0.01, 0], [0, 0.01]], facing_rad: 1.5, facing_var_rad2: 0.02}
  - {id: "Y#2", class: Y, mean_m: [3.0, 2.0], cov_m2: [[0.01, 0], [0, 0.01]]}
  - {id: RGB, mean_m: [0.0, 0.0], cov_m2: [[0.01, 0], [0, 0.01]], facing_rad: -3.0, facing_var_rad2: 0.1}
"""


def test_version_1_files_read_as_before_and_are_written_as_version_2() -> None:
    m = map_from_yaml_text(GOOD, "room.yaml")
    # What version 1 always gave: classes are the ids, no facing known.
    assert m == LandmarkMap(("RGB", "GBY"), np.array([[1.0, 2.0], [-1.0, 0.5]]),
                            np.array([[[0.01, 0.002], [0.002, 0.04]], [[0.01, 0.0], [0.0, 0.01]]]), "room",
                            {"source": "world", "robot": "aibo", "created": "2026-01-01T00:00:00Z"})
    assert m.classes == m.ids and np.isnan(m.facing_rad).all() and np.isnan(m.facing_var_rad2).all()
    text = map_to_yaml_text(m)
    assert text.startswith("envid_map: 2\n")
    assert "class" not in text and "facing" not in text  # the defaults are not written
    assert map_from_yaml_text(text) == m


def test_reads_the_documented_version_2_format() -> None:
    m = map_from_yaml_text(GOOD_V2, "hall.yaml")
    assert m.ids == ("Y#1", "Y#2", "RGB") and m.classes == ("Y", "Y", "RGB")
    np.testing.assert_array_equal(m.facing_rad, [1.5, np.nan, -3.0])
    np.testing.assert_array_equal(m.facing_var_rad2, [0.02, np.nan, 0.1])
    data = map_to_data(m)["landmarks"]
    assert data[1] == {"id": "Y#2", "class": "Y", "mean_m": [3.0, 2.0], "cov_m2": [[0.01, 0.0], [0.0, 0.01]]}
    assert data[2]["facing_rad"] == -3.0 and "class" not in data[2]


_V2_LANDMARK = "envid_map: 2\nlandmarks:\n  - {id: A, mean_m: [0, 0], cov_m2: [[1, 0], [0, 1]]"
NEW_KEYS_BAD = [
    ("envid_map: 1\nlandmarks:\n  - {id: A, class: B, mean_m: [0, 0], cov_m2: [[1, 0], [0, 1]]}\n",
     "landmarks[0].class", "unknown key"),  # version 1 has no classes
    ("envid_map: 1\nlandmarks:\n  - {id: A, mean_m: [0, 0], cov_m2: [[1, 0], [0, 1]], facing_rad: 1, "
     "facing_var_rad2: 1}\n", "landmarks[0].facing_rad", "unknown key"),
    (_V2_LANDMARK + ", class: ''}\n", "landmarks[0].class", "non-empty"),
    (_V2_LANDMARK + ", class: 7}\n", "landmarks[0].class", "text"),
    (_V2_LANDMARK + ", facing_rad: 1}\n", "landmarks[0].facing_var_rad2", "give both or neither"),
    (_V2_LANDMARK + ", facing_var_rad2: 1}\n", "landmarks[0].facing_rad", "give both or neither"),
    (_V2_LANDMARK + ", facing_rad: .nan, facing_var_rad2: 1}\n", "landmarks[0].facing_rad", "finite"),
    (_V2_LANDMARK + ", facing_rad: 1, facing_var_rad2: 0}\n", "landmarks[0].facing_var_rad2", "> 0"),
    (_V2_LANDMARK + ", facing_rad: 1, facing_var_rad2: .inf}\n", "landmarks[0].facing_var_rad2", "finite"),
    (_V2_LANDMARK + ", facing_rad: up, facing_var_rad2: 1}\n", "landmarks[0].facing_rad", "number"),
]


@pytest.mark.parametrize(("text", "key", "expected"), NEW_KEYS_BAD)
def test_bad_class_or_facing_names_the_key(text, key, expected) -> None:
    with pytest.raises(ConfigError) as info:
        map_from_yaml_text(text, "m.yaml")
    assert (info.value.key, info.value.source) == (key, "m.yaml")
    assert expected in info.value.expected


def test_world_layout_round_trips(tmp_path) -> None:
    world_map = load_world("configs/worlds/sdr4x_a.yaml").as_map(0.05)
    save_map_yaml(world_map, tmp_path / "a.yaml")
    assert load_map_yaml(tmp_path / "a.yaml") == world_map


def test_numpy_metadata_values_are_written_as_plain_numbers() -> None:
    m = LandmarkMap.isotropic(["A"], [[0, 0]], 0.1, "n", {"sigma_m": np.float64(0.1), "n": np.int64(3),
                                                         "pose": (1.0, 2.0)})
    back = map_from_yaml_text(map_to_yaml_text(m))
    assert dict(back.metadata) == {"sigma_m": 0.1, "n": 3, "pose": [1.0, 2.0]}


@pytest.mark.parametrize("meta", [{"when": object()}, {"x": float("nan")}, {"d": {1: "a"}}])
def test_metadata_that_is_not_plain_data_cannot_be_written(meta) -> None:
    m = LandmarkMap.isotropic(["A"], [[0, 0]], 0.1, "bad", meta)
    with pytest.raises(MapError, match="metadata"):
        map_to_data(m)


BAD = [
    ("landmarks: [", "", "malformed YAML"),
    ("- 1\n- 2\n", "(top level)", "mapping"),
    ("name: x\nlandmarks: []\n", "envid_map", "required"),
    ("envid_map: 3\nlandmarks: []\n", "envid_map", "newer"),
    ("envid_map: 0\nlandmarks: []\n", "envid_map", "1 or 2"),
    ("envid_map: 1\nlandmarks: []\ncolour: red\n", "colour", "unknown key"),
    ("envid_map: 1\nname: 3\nlandmarks: []\n", "name", "text"),
    ("envid_map: 1\n", "landmarks", "required"),
    ("envid_map: 1\nlandmarks: {a: 1}\n", "landmarks", "list"),
    ("envid_map: 1\nlandmarks: [7]\n", "landmarks[0]", "mapping"),
    ("envid_map: 1\nmetadata: [1]\nlandmarks: []\n", "metadata", "mapping"),
    ("envid_map: 1\nmetadata: {created: 2026-01-01}\nlandmarks: []\n", "metadata.created", "quote dates"),
    ("envid_map: 1\nmetadata: {a: {b: .nan}}\nlandmarks: []\n", "metadata.a.b", "finite"),
]
LANDMARK_BAD = [
    ("{id: A, mean_m: [0, 0], cov_m2: [[1, 0], [0, 1]], sigma: 1}", "landmarks[1].sigma", "unknown key"),
    ("{mean_m: [0, 0], cov_m2: [[1, 0], [0, 1]]}", "landmarks[1].id", "required"),
    ("{id: '', mean_m: [0, 0], cov_m2: [[1, 0], [0, 1]]}", "landmarks[1].id", "non-empty"),
    ("{id: 12, mean_m: [0, 0], cov_m2: [[1, 0], [0, 1]]}", "landmarks[1].id", "text"),
    ("{id: RGB, mean_m: [0, 0], cov_m2: [[1, 0], [0, 1]]}", "landmarks[1].id", "landmarks[0]"),
    ("{id: A, mean_m: [0, 0, 0], cov_m2: [[1, 0], [0, 1]]}", "landmarks[1].mean_m", "[x, y]"),
    ("{id: A, mean_m: [0, .nan], cov_m2: [[1, 0], [0, 1]]}", "landmarks[1].mean_m", "finite"),
    ("{id: A, mean_m: [.inf, 0], cov_m2: [[1, 0], [0, 1]]}", "landmarks[1].mean_m", "finite"),
    ("{id: A, mean_m: 'here', cov_m2: [[1, 0], [0, 1]]}", "landmarks[1].mean_m", "[x, y]"),
    ("{id: A, mean_m: [0, true], cov_m2: [[1, 0], [0, 1]]}", "landmarks[1].mean_m", "finite"),
    ("{id: A, mean_m: [0, 0], cov_m2: [[1, 0]]}", "landmarks[1].cov_m2", "shape"),
    ("{id: A, mean_m: [0, 0], cov_m2: [1, 0, 0, 1]}", "landmarks[1].cov_m2", "shape"),
    ("{id: A, mean_m: [0, 0], cov_m2: [[1, 2], [2, 1]]}", "landmarks[1].cov_m2", "positive-definite"),
    ("{id: A, mean_m: [0, 0], cov_m2: [[1, 0.5], [0, 1]]}", "landmarks[1].cov_m2", "symmetric"),
    ("{id: A, mean_m: [0, 0], cov_m2: [[-1, 0], [0, -1]]}", "landmarks[1].cov_m2", "positive-definite"),
    ("{id: A, mean_m: [0, 0], cov_m2: [[1, 0], [0, .nan]]}", "landmarks[1].cov_m2", "finite"),
    # Finite but outside the physical bounds (agent.models.bounds), as the poisoned map:
    ("{id: A, mean_m: [1.0e+300, 0], cov_m2: [[1, 0], [0, 1]]}", "landmarks[1].mean_m", "limits.max_extent_m"),
    ("{id: A, mean_m: [0, -10001], cov_m2: [[1, 0], [0, 1]]}", "landmarks[1].mean_m", "at most 10000 m"),
    ("{id: A, mean_m: [0, 0], cov_m2: [[1.0e+308, 0], [0, 1.0e+308]]}", "landmarks[1].cov_m2",
     "limits.max_variance_m2"),
    ("{id: A, mean_m: [0, 0], cov_m2: [[1.0e-20, 0], [0, 1]]}", "landmarks[1].cov_m2", "limits.min_variance_m2"),
]
BAD += [
    ("envid_map: 1\nlandmarks:\n  - {id: RGB, mean_m: [1, 2], cov_m2: [[1, 0], [0, 1]]}\n  - " + item + "\n",
     key, expected)
    for item, key, expected in LANDMARK_BAD
]


@pytest.mark.parametrize(("text", "key", "expected"), BAD)
def test_bad_map_file_names_the_file_the_key_and_the_expectation(tmp_path, text, key, expected) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        load_map_yaml(path)
    err = info.value
    assert err.source == str(path)
    assert err.key == key
    assert expected in err.expected
    assert str(path) in str(err) and key in str(err)


def test_text_variant_names_its_source() -> None:
    with pytest.raises(ConfigError) as info:
        map_from_yaml_text(GOOD.replace("0.04", ".nan"), "from-robot")
    assert info.value.source == "from-robot" and info.value.key == "landmarks[0].cov_m2"


def test_unreadable_files_are_config_errors(tmp_path) -> None:
    with pytest.raises(ConfigError, match="cannot read"):
        load_map_yaml(tmp_path / "missing.yaml")
    (tmp_path / "binary.yaml").write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(ConfigError, match="UTF-8"):
        load_map_yaml(tmp_path / "binary.yaml")


def test_failed_write_leaves_the_old_file_and_no_temporary(tmp_path) -> None:
    m = map_from_yaml_text(GOOD)
    path = tmp_path / "m.yaml"
    save_map_yaml(m, path)
    before = path.read_bytes()
    bad = LandmarkMap.isotropic(["A"], [[0, 0]], 0.1, "bad", {"x": object()})
    with pytest.raises(MapError):
        save_map_yaml(bad, path)
    with pytest.raises(ConfigError, match="cannot write"):
        save_map_yaml(m, tmp_path / "no-such-folder" / "m.yaml")
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.yaml"]


def test_written_file_keeps_the_mode_of_the_file_it_replaces(tmp_path) -> None:
    m = map_from_yaml_text(GOOD)
    path = tmp_path / "m.yaml"
    save_map_yaml(m, path)
    assert path.stat().st_mode & 0o777 == 0o644  # not the private mode of a temporary file
    path.chmod(0o640)
    save_map_yaml(m, path)
    assert path.stat().st_mode & 0o777 == 0o640


def test_exponents_without_a_dot_are_numbers() -> None:
    """`1e-4` is how people write a covariance; YAML 1.1 read it as text and the file was refused."""
    m = map_from_yaml_text("envid_map: 1\nlandmarks:\n"
                           "  - {id: A, mean_m: [1e0, -2E-1], cov_m2: [[1e-4, 0], [0, 2.5e-3]]}\n")
    assert m.means_m.tolist() == [[1.0, -0.2]] and m.covs_m2.tolist() == [[[1e-4, 0.0], [0.0, 2.5e-3]]]
    named = LandmarkMap(("1e-4",), np.zeros((1, 2)), np.eye(2)[None], "1e5", {"note": "2E3"})
    assert map_from_yaml_text(map_to_yaml_text(named)) == named  # such text is written quoted


def test_size_limits_are_clear_errors(tmp_path) -> None:
    path = tmp_path / "big.yaml"
    path.write_text(GOOD, encoding="utf-8")
    size = path.stat().st_size
    assert len(load_map_yaml(path, InputLimits(max_map_file_bytes=size))) == 2
    with pytest.raises(ConfigError, match=rf"big.yaml: the file is larger than {size - 1} bytes"):
        load_map_yaml(path, InputLimits(max_map_file_bytes=size - 1))
    with pytest.raises(ConfigError, match=r"big.yaml: landmarks: expected at most 1 landmarks "
                                          r"\(limits.max_landmarks_per_map\), got 2"):
        load_map_yaml(path, InputLimits(max_landmarks_per_map=1))


def test_the_limits_given_are_the_bounds_applied() -> None:
    far = "envid_map: 1\nlandmarks:\n  - {id: A, mean_m: [50, 0], cov_m2: [[1, 0], [0, 1]]}\n"
    assert len(map_from_yaml_text(far)) == 1
    with pytest.raises(ConfigError, match=r"landmarks\[0\].mean_m: expected \|x\| and \|y\| at most 20 m"):
        map_from_yaml_text(far, "s", InputLimits(max_extent_m=20.0))
