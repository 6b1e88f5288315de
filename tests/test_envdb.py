"""The environment database: exact storage, revisions, names, and refusing files that are not ours."""

from __future__ import annotations

import re
import sqlite3
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings

from agent.errors import DatabaseError
from agent.method.identify import MapIndex
from agent.models.bounds import InputLimits
from agent.models.landmark_map import LandmarkMap
from agent.models.world import load_world
from agent.runtime import envdb
from agent.runtime.envdb import SCHEMA_VERSION, EnvDatabase, EnvRecord, name_problem
from agent.runtime.operating_point import OperatingPoint
from tests import envdb_files
from tests.envdb_files import poison
from tests.map_strategies import landmark_maps

OWNED = ("env_id", "created", "source", "robot")


def sample(name: str = "room", n: int = 4, seed: int = 0, **metadata) -> LandmarkMap:
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(n, 2, 2)) * 0.1
    covs = a @ a.transpose(0, 2, 1) + np.eye(2) * 1e-3
    return LandmarkMap(tuple(f"L{i}" for i in range(n)), rng.uniform(-3, 3, (n, 2)), covs, name, metadata)


def same_landmarks(a: LandmarkMap, b: LandmarkMap) -> bool:
    """Same ids and bit-identical numbers, except that -0.0 and 0.0 count as one (SQLite stores an
    integral REAL as an integer, which drops the sign of zero; adding 0.0 maps -0.0 to 0.0)."""
    return (a.ids == b.ids and (a.means_m + 0.0).tobytes() == (b.means_m + 0.0).tobytes()
            and (a.covs_m2 + 0.0).tobytes() == (b.covs_m2 + 0.0).tobytes() and a.classes == b.classes
            and a.facing_rad.tobytes() == b.facing_rad.tobytes()
            and a.facing_var_rad2.tobytes() == b.facing_var_rad2.tobytes())


def with_classes_and_facings(m: LandmarkMap) -> LandmarkMap:
    """m with its landmarks in two classes (Y, and their ids) and a facing on every second one."""
    n = len(m)
    facing = np.where(np.arange(n) % 2 == 0, np.linspace(-3.0, 3.0, n), np.nan)
    return LandmarkMap(m.ids, m.means_m, m.covs_m2, m.name, m.metadata,
                       tuple("Y" if i % 3 == 0 else lid for i, lid in enumerate(m.ids)),
                       facing, np.where(np.isnan(facing), np.nan, 0.01 * (1 + np.arange(n))))


@pytest.fixture
def db(tmp_path):
    with EnvDatabase(tmp_path / "env.db") as database:
        yield database


@settings(max_examples=40, derandomize=True, deadline=None)
@given(landmark_maps(reserved_keys=OWNED))
def test_store_then_get_is_exact(landmark_map: LandmarkMap) -> None:
    name = landmark_map.name if name_problem(landmark_map.name) is None else "x"
    with tempfile.TemporaryDirectory() as folder, EnvDatabase(Path(folder) / "env.db") as db:
        env_id = db.store(landmark_map, name=name, source="test", robot="aibo")
        back = db.get(env_id)
        assert same_landmarks(back, landmark_map) and back.name == name
        created = back.metadata["created"]
        assert dict(back.metadata) == {**landmark_map.metadata, "env_id": env_id, "created": created,
                                       "source": "test", "robot": "aibo"}
        assert db.maps() == [(env_id, back)] and db.get(name) == back


def test_maps_and_records_list_everything_in_id_order(db) -> None:
    maps = [sample(f"m{i}", n=i, seed=i) for i in range(5)]  # includes a map without landmarks
    ids = [db.store(m) for m in maps]
    listed = db.maps()
    assert [env_id for env_id, _ in listed] == ids
    assert all(same_landmarks(got, want) and got.name == want.name
               for (_, got), want in zip(listed, maps, strict=True))
    records = db.records()
    assert [(r.env_id, r.name, r.n_landmarks) for r in records] == [(i, m.name, len(m))
                                                                     for i, m in zip(ids, maps, strict=True)]
    assert all(isinstance(r, EnvRecord) for r in records) and len(db) == 5


def test_created_source_and_robot_come_from_arguments_then_metadata(db) -> None:
    meta = {"created": "2026-01-02T03:04:05Z", "source": "mapping", "robot": "sdr4x", "note": "x"}
    a = db.get(db.store(sample("a", **meta)))
    assert {k: a.metadata[k] for k in meta} == meta
    b = db.get(db.store(sample("b", **meta), source="import", robot="aibo"))
    assert (b.metadata["source"], b.metadata["robot"]) == ("import", "aibo")
    c = db.get(db.store(sample("c")))
    assert (c.metadata["source"], c.metadata["robot"]) == ("", "")
    assert c.metadata["created"].endswith("Z") and c.metadata["created"][:4].isdigit()
    with pytest.raises(DatabaseError, match="created"):
        db.store(sample("d", created=20260101))


def test_names_default_generated_unique_and_never_numbers(db) -> None:
    first = db.store(sample(""))
    assert db.get(first).name == f"env-{first}"
    db.store(sample("env-3"))  # a user took the name the next generated one would get
    third = db.store(sample(""))
    assert db.get(third).name not in ("env-3", f"env-{first}")
    assert db.get(db.store(sample("17"))).name.startswith("env-")  # a number cannot be a name
    before = (db.revision, db.records())
    for bad in ("env-3", "42", " ", ""):
        with pytest.raises(DatabaseError):
            db.store(sample("x"), name=bad) if bad else db.rename(first, bad)
    assert (db.revision, db.records()) == before


def test_ids_are_never_reused(db) -> None:
    a = db.store(sample("a"))
    b = db.store(sample("b"))
    db.delete(b)
    c = db.store(sample("c"))
    assert c > b > a


def test_revision_rises_with_every_change_and_survives_reopening(tmp_path) -> None:
    path = tmp_path / "env.db"
    with EnvDatabase(path) as db:
        seen = [db.revision]
        env_id = db.store(sample("a"))
        seen.append(db.revision)
        db.rename(env_id, "b")
        seen.append(db.revision)
        db.replace("b", sample("b", n=2, seed=7))
        seen.append(db.revision)
        db.store(sample("c"))
        seen.append(db.revision)
        db.delete("c")
        seen.append(db.revision)
    assert seen == sorted(set(seen)) and seen[0] == 0
    with EnvDatabase(path, create=False) as db:
        assert db.revision == seen[-1]
        assert [r.name for r in db.records()] == ["b"]


def test_rename_replace_delete(db) -> None:
    a = db.store(sample("a", n=3, seed=1, note="kept"))
    db.store(sample("b"))
    with pytest.raises(DatabaseError, match="already exists"):
        db.rename(a, "b")
    db.rename(a, "a")  # to its own name: allowed
    db.rename("a", "hall")
    new = sample("ignored", n=5, seed=9)
    db.replace("hall", new)
    got = db.get(a)
    assert same_landmarks(got, new) and got.name == "hall" and got.metadata["note"] == "kept"
    db.delete("hall")
    with pytest.raises(DatabaseError, match="no environment"):
        db.get(a)
    rows = db._conn.execute("SELECT COUNT(*) FROM landmark_sets WHERE env_id = ?", (a,)).fetchone()
    assert rows == (0,)  # ON DELETE CASCADE removed the landmarks
    for action in (lambda: db.delete(a), lambda: db.rename("nope", "x"), lambda: db.replace(99, new)):
        with pytest.raises(DatabaseError, match="no environment"):
            action()
    for key in (True, 1.0, None):
        with pytest.raises(DatabaseError, match="expected an environment id or name"):
            db.get(key)


def test_replace_is_all_or_nothing_and_refuses_an_empty_map(db, monkeypatch) -> None:
    a = db.store(sample("a", n=6, seed=2))
    before, revision = db.get(a), db.revision
    with pytest.raises(DatabaseError, match="has no landmarks"):
        db.replace(a, sample("empty", n=0))

    def half_then_fail(codes, env_id, landmark_map):  # a write that fails after some rows went in
        codes.blob(["X"])
        codes.conn.execute("INSERT OR REPLACE INTO landmark_sets (env_id, n_landmarks, codes, numbers) "
                           "VALUES (?, 0, x'', x'')", (env_id,))
        raise sqlite3.OperationalError("disk I/O error")

    monkeypatch.setattr(envdb, "_insert_landmarks", half_then_fail)
    with pytest.raises(DatabaseError, match="nothing was stored"):
        db.replace(a, sample("new", n=3, seed=3))
    assert same_landmarks(db.get(a), before) and db.revision == revision


def test_two_writers_at_once_both_get_everything_stored(tmp_path) -> None:
    path = tmp_path / "env.db"
    EnvDatabase(path).close()

    def write(prefix: str) -> list[int]:
        with EnvDatabase(path) as db:  # its own connection: BEGIN IMMEDIATE serialises the writers
            return [db.store(sample(f"{prefix}{i}", seed=i)) for i in range(40)]

    with ThreadPoolExecutor(2) as pool:
        ids_a, ids_b = pool.map(write, ["a", "b"])
    with EnvDatabase(path) as db:
        assert sorted(ids_a + ids_b) == [r.env_id for r in db.records()] and len(set(ids_a + ids_b)) == 80
        assert db.revision == 80
        assert all(same_landmarks(db.get(f"b{i}"), sample(seed=i)) for i in range(40))


def test_store_many_is_all_or_nothing(db) -> None:
    db.store(sample("taken"))
    before = (db.revision, db.maps())
    with pytest.raises(DatabaseError, match="already exists"):
        db.store_many([sample("new1"), sample("taken"), sample("new2")])
    assert (db.revision, db.maps()) == before
    assert len(db.store_many([sample("n1"), sample("n2")])) == 2


def test_metadata_that_is_not_plain_data_is_refused(db) -> None:
    with pytest.raises(DatabaseError, match="metadata"):
        db.store(sample("bad", when=object()))
    assert len(db) == 0 and db.revision == 0


def test_file_settings_and_schema(tmp_path) -> None:
    path = tmp_path / "env.db"
    with EnvDatabase(path) as db:
        conn = db._conn
        assert conn.execute("PRAGMA journal_mode").fetchone() == ("wal",)
        assert conn.execute("PRAGMA synchronous").fetchone() == (2,)  # FULL
        assert conn.execute("PRAGMA foreign_keys").fetchone() == (1,)
        assert conn.execute("SELECT version FROM schema_version").fetchall() == [(SCHEMA_VERSION,)]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["env.db"]  # no temporary left behind


def test_closed_database_and_missing_file(tmp_path) -> None:
    db = EnvDatabase(tmp_path / "env.db")
    db.close()
    db.close()
    with pytest.raises(DatabaseError, match="closed"):
        db.records()
    with pytest.raises(DatabaseError, match="no such environment database"):
        EnvDatabase(tmp_path / "missing.db", create=False)
    assert not (tmp_path / "missing.db").exists()


def test_maps_of_ten_thousand_is_one_query_over_the_maps(tmp_path) -> None:
    world = load_world("configs/worlds/sdr4x_a.yaml")
    rng = np.random.default_rng(3)
    base = world.as_map(0.05)
    with EnvDatabase(tmp_path / "big.db") as db:
        db.store_many(LandmarkMap(base.ids, base.means_m + rng.normal(0, 0.1, (len(base), 2)),
                                  base.covs_m2, f"m{i}") for i in range(10_000))
        statements: list[str] = []
        db._conn.set_trace_callback(statements.append)
        maps = db.maps()
        packed = db.packed()
        db._conn.set_trace_callback(None)
        # Per call: one query over the maps, one over the landmark ids; none per map.
        assert len(statements) == 4 and all(" FROM landmark_ids " in q for q in statements[0::2])
        assert len(maps) == 10_000 and all(len(m) == len(base) for _, m in maps)
        assert maps[1234][1] == db.get(maps[1234][0])
        assert packed.env_ids.tolist() == [env_id for env_id, _ in maps]
        assert same_landmarks(packed.landmark_map(1234), maps[1234][1])


# ---- files that are not envid databases: refused, and left byte for byte as they were ----

def _random_bytes(path: Path) -> None:
    path.write_bytes(np.random.default_rng(5).integers(0, 256, 8192, dtype=np.uint8).tobytes())


def _other_app(path: Path) -> None:
    conn = sqlite3.connect(path)
    conn.executescript("CREATE TABLE notes (body TEXT); INSERT INTO notes VALUES ('hello');")
    conn.close()


def _other_app_with_schema_table(path: Path) -> None:
    conn = sqlite3.connect(path)
    conn.executescript("CREATE TABLE schema_version (version INTEGER);"
                       "INSERT INTO schema_version VALUES (1);")
    conn.close()


def _envid_db(path: Path, n_maps: int = 300) -> None:
    with EnvDatabase(path) as db:
        db.store_many(sample(f"m{i}", n=8, seed=i) for i in range(n_maps))


def _newer_schema(path: Path) -> None:
    _envid_db(path, 2)
    conn = sqlite3.connect(path)
    conn.execute("UPDATE schema_version SET version = ?", (SCHEMA_VERSION + 1,))
    conn.commit()
    conn.close()


def _truncated(path: Path) -> None:
    _envid_db(path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def _damaged_page(path: Path) -> None:
    _envid_db(path)
    data = bytearray(path.read_bytes())
    page = 4096
    data[5 * page: 6 * page] = np.random.default_rng(1).integers(0, 256, page, dtype=np.uint8).tobytes()
    path.write_bytes(bytes(data))


NOT_OURS = [
    ("empty", lambda p: p.write_bytes(b""), "empty"),
    ("text", lambda p: p.write_text("landmarks: []\n" * 20), "not an SQLite file"),
    ("random", _random_bytes, "not an SQLite file"),
    ("sqlite-header-only", lambda p: p.write_bytes(b"SQLite format 3\x00" + bytes(84)), "not a readable"),
    ("other-app", _other_app, "another application"),
    ("other-app-schema-table", _other_app_with_schema_table, "another application"),
    ("newer-schema", _newer_schema, "newer"),
    ("truncated", _truncated, "truncated"),
    ("truncated-header", lambda p: p.write_bytes(b"SQLite format 3\x00\x10\x00"), "truncated"),
    ("damaged-page", _damaged_page, "damaged"),
]


@pytest.mark.parametrize(("make", "expected"), [(m, e) for _, m, e in NOT_OURS],
                         ids=[n for n, _, _ in NOT_OURS])
@pytest.mark.parametrize("create", [True, False])
def test_files_that_are_not_envid_databases_are_refused_untouched(tmp_path, make, expected, create) -> None:
    path = tmp_path / "file.db"
    make(path)
    before = path.read_bytes()
    listing = sorted(p.name for p in tmp_path.iterdir())
    with pytest.raises(DatabaseError) as info:
        EnvDatabase(path, create=create)
    assert expected in str(info.value) and str(path) in str(info.value)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == listing


# ---- the input limits (agent.models.bounds) on the way in and on the way out ----

def test_a_map_outside_the_limits_is_never_stored(db) -> None:
    far = LandmarkMap(("A", "B"), [[0.0, 0.0], [1e300, 0.0]], np.stack([np.eye(2)] * 2), "far")
    with pytest.raises(DatabaseError, match=r"map 'far': landmark 'B': mean_m: .*limits.max_extent_m.*nothing"):
        db.store(far)
    vague = LandmarkMap(("A",), [[0.0, 0.0]], [np.eye(2) * 1e308], "vague")
    with pytest.raises(DatabaseError, match=r"limits.max_variance_m2"):
        db.store_many([sample("fine"), vague])
    db.store(sample("kept"))
    with pytest.raises(DatabaseError, match=r"limits.min_variance_m2"):
        db.replace("kept", LandmarkMap(("A",), [[0.0, 0.0]], [np.eye(2) * 1e-20]))
    assert [r.name for r in db.records()] == ["kept"] and len(db.get("kept")) == 4


@pytest.mark.parametrize("values", [{"mean_x_m": 1e300}, {"cov_xx_m2": 1e308, "cov_yy_m2": 1e308},
                                    {"cov_xy_m2": 5.0}, {"cov_xx_m2": 0.0}])
def test_a_stored_map_outside_the_limits_never_reaches_an_identification(tmp_path, values) -> None:
    """The issue's poisoned map (1e300 mean, 1e308 covariance) made every identification NaN."""
    path = tmp_path / "env.db"
    with EnvDatabase(path) as db:
        ids = db.store_many([sample("a"), sample("poisoned", seed=1), sample("c", seed=2)])
    poison(path, ids[1], **values)
    with EnvDatabase(path) as db:
        assert [env_id for env_id, _ in db.maps()] == [ids[0], ids[2]]
        assert [(env_id, name) for env_id, name, _ in db.refused] == [(ids[1], "poisoned")]
        assert "landmark 'L0'" in db.refused[0][2]
        with pytest.raises(DatabaseError, match=rf"environment {ids[1]} 'poisoned' is outside the limits.*db rm"):
            db.get(ids[1])
        db.delete(ids[1])  # and it can be removed
        assert len(db.maps()) == 2 and db.refused == []


def test_a_stored_map_above_the_landmark_limit_is_left_out_unread(tmp_path) -> None:
    path = tmp_path / "env.db"
    with EnvDatabase(path) as db:
        db.store_many([sample("small", n=3), sample("big", n=6), sample("empty", n=0)])
    with EnvDatabase(path, limits=InputLimits(max_landmarks_per_map=5)) as db:
        statements: list[str] = []
        assert db._conn is not None
        db._conn.set_trace_callback(statements.append)
        assert [m.name for _, m in db.maps()] == ["small", "empty"]
        assert len(statements) == 2
        assert db.refused == [(2, "big", "6 landmarks, more than limits.max_landmarks_per_map (5)")]


def test_read_only_never_creates_never_writes_and_leaves_no_side_files(tmp_path) -> None:
    path = tmp_path / "env.db"
    with pytest.raises(DatabaseError, match="no such environment database"):
        EnvDatabase(path, read_only=True)
    assert list(tmp_path.iterdir()) == []
    with EnvDatabase(path) as db:
        assert db.created
        db.store(sample("a"))
    with EnvDatabase(path) as db:
        assert not db.created
    before = path.read_bytes()
    with EnvDatabase(path, read_only=True) as db:
        assert [m.name for _, m in db.maps()] == ["a"] and db.revision == 1
        for change in (lambda: db.store(sample("b")), lambda: db.delete("a"), lambda: db.rename("a", "z")):
            with pytest.raises(DatabaseError, match="opened read-only; nothing was stored"):
                change()
    assert path.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["env.db"]


def test_only_a_new_empty_database_is_discarded(tmp_path) -> None:
    new = EnvDatabase(tmp_path / "new.db")
    new.discard_if_new()
    assert list(tmp_path.iterdir()) == []
    used = EnvDatabase(tmp_path / "used.db")
    used.store(sample("kept"))
    used.discard_if_new()
    with EnvDatabase(tmp_path / "used.db") as old:
        old.discard_if_new()  # not created by this one
    with EnvDatabase(tmp_path / "used.db") as db:
        assert [r.name for r in db.records()] == ["kept"]


# ---- schema 1 (one row per landmark) is migrated in place, losing nothing ----

_POINT = {"twin_prior": 0.1, "twin_difference": 0.3, "temperature": 0.5, "accept_posterior": 0.9,
          "target_fa": 0.01, "false_accept": 0.005, "false_reject": 0.02, "visits_own": 10, "visits_new": 10,
          "revision": 3, "robot": "aibo", "twin_priors": {"3": 0.2}, "twin_differences": {}}


def _schema_1_entries() -> list[tuple[int, LandmarkMap]]:
    meta = {"created": "2020-01-02T03:04:05.000000Z", "source": "learned", "robot": "aibo"}
    maps = [sample("a", n=5, seed=1, note="x", **meta), sample("empty", n=0, **meta),
            sample("b", n=12, seed=2, **meta).with_name("b", nested={"k": [1, 2]})]
    return list(zip((3, 7, 8), maps, strict=True))


def _optional_blobs(path: Path) -> list[tuple]:
    conn = sqlite3.connect(path)
    rows = conn.execute("SELECT env_id, classes, facings FROM landmark_sets ORDER BY env_id").fetchall()
    conn.close()
    return rows


@pytest.mark.parametrize("read_only", [False, True])
@pytest.mark.parametrize("version", [1, 2])
def test_an_older_database_opens_with_everything_it_stored(tmp_path, version, read_only) -> None:
    path = tmp_path / "old.db"
    entries = _schema_1_entries()
    point = OperatingPoint.from_dict(_POINT)
    write = {1: envdb_files.write_schema_1, 2: envdb_files.write_schema_2}[version]
    write(path, entries, deleted_after=9, operating_point=point.as_dict())
    before = path.read_bytes()
    with EnvDatabase(path, read_only=read_only) as db:
        assert db.revision == len(entries) + 7 and db.operating_point() == point
        assert [(r.env_id, r.name, r.n_landmarks) for r in db.records()] == [(3, "a", 5), (7, "empty", 0), (8, "b", 12)]
        for (env_id, want), (got_id, got) in zip(entries, db.maps(), strict=True):
            assert got_id == env_id and same_landmarks(got, want) and got.name == want.name
            assert got.classes == got.ids and not got.has_facing.any()  # what the older schemas meant
            assert dict(got.metadata) == {**want.metadata, "env_id": env_id}
        assert db.packed().names == ("a", "empty", "b")
        if not read_only:
            rich = with_classes_and_facings(sample("new", n=4))
            assert db.store(rich) == 10  # ids are never reused, across the migration too
            assert same_landmarks(db.get(10), rich)
    conn = sqlite3.connect(path)
    found = conn.execute("SELECT version FROM schema_version").fetchone()[0]
    tables = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
    columns = [r[1] for r in conn.execute("PRAGMA table_info(landmark_sets)")]
    conn.close()
    if read_only:
        assert path.read_bytes() == before and found == version
    else:
        assert found == SCHEMA_VERSION and "landmarks" not in tables and columns[-2:] == ["classes", "facings"]
        assert [row[1:] for row in _optional_blobs(path)[:3]] == [(None, None)] * 3


def test_a_migration_that_fails_leaves_schema_1_as_it_was(tmp_path, monkeypatch) -> None:
    path = tmp_path / "old.db"
    envdb_files.write_schema_1(path, _schema_1_entries())

    def fail_midway(conn, path):
        conn.execute("DROP TABLE landmarks")
        raise sqlite3.OperationalError("disk I/O error")

    monkeypatch.setattr(envdb, "_pack_landmark_rows", fail_midway)
    with pytest.raises(DatabaseError, match=r"cannot migrate schema 1 to 3.*left untouched"):
        EnvDatabase(path)
    monkeypatch.undo()
    with EnvDatabase(path, read_only=True) as db:  # still schema 1 on disk, every map there
        assert [m.name for _, m in db.maps()] == ["a", "empty", "b"]


def test_a_schema_1_landmark_holding_text_is_refused_not_dropped(tmp_path) -> None:
    path = tmp_path / "old.db"
    envdb_files.write_schema_1(path, _schema_1_entries())
    conn = sqlite3.connect(path)
    conn.execute("UPDATE landmarks SET mean_x_m = 'abc' WHERE env_id = 8 AND seq = 3")
    conn.commit()
    conn.close()
    with pytest.raises(DatabaseError, match="environment 8 holds"):
        EnvDatabase(path)
    conn = sqlite3.connect(path)
    assert conn.execute("SELECT COUNT(*) FROM landmarks").fetchone() == (17,)
    conn.close()


# ---- damaged landmark sets: refused with a reason, never a crash ----

def _set(path: Path, env_id: int, sql: str, *params) -> None:
    conn = sqlite3.connect(path)
    conn.execute(f"UPDATE landmark_sets SET {sql} WHERE env_id = ?", (*params, env_id))
    conn.commit()
    conn.close()


DAMAGE = [
    ("short-numbers", lambda p, e: _set(p, e, "numbers = substr(numbers, 1, 39)"), "numbers BLOB holds 39 bytes"),
    ("text-numbers", lambda p, e: _set(p, e, "numbers = 'abc'"), "numbers BLOB holds a str"),
    ("long-codes", lambda p, e: _set(p, e, "codes = ?", bytes(33)), "codes BLOB holds 33 bytes"),
    ("absurd-count", lambda p, e: _set(p, e, "n_landmarks = 4000000000"), "more than limits.max_landmarks"),
    ("negative-count", lambda p, e: _set(p, e, "n_landmarks = -1"), "landmark count is -1"),
    ("text-count", lambda p, e: _set(p, e, "n_landmarks = 'four'"), "landmark count is 'four'"),
    ("unknown-code", lambda p, e: _set(p, e, "codes = ?", np.array([1, 2, 3, 99], "<i8").tobytes()),
     "landmark 3 has code 99"),
    ("id-twice", lambda p, e: _set(p, e, "codes = ?", np.array([1, 2, 1, 3], "<i8").tobytes()),
     "landmark id 'L0' appears twice"),
    ("nan", lambda p, e: poison(p, e, landmark=2, mean_y_m=float("nan")), "landmark 'L2': mean_m"),
    ("missing-set", lambda p, e: _set(p, e, "env_id = 99"), "no landmark set"),
]


@pytest.mark.parametrize(("damage", "expected"), [(d, e) for _, d, e in DAMAGE], ids=[n for n, _, _ in DAMAGE])
def test_a_damaged_landmark_set_is_refused_with_its_reason(tmp_path, damage, expected) -> None:
    path = tmp_path / "env.db"
    with EnvDatabase(path) as db:
        ids = db.store_many([sample("a"), sample("damaged", seed=1), sample("c", seed=2)])
    damage(path, ids[1])
    with EnvDatabase(path) as db:
        packed = db.packed()
        assert packed.env_ids.tolist() == [ids[0], ids[2]] and packed.names == ("a", "c")
        assert [(env_id, name) for env_id, name, _ in db.refused] == [(ids[1], "damaged")]
        assert expected in db.refused[0][2]
        assert [env_id for env_id, _ in db.maps()] == [ids[0], ids[2]]
        assert same_landmarks(db.get(ids[2]), sample("c", seed=2))
        with pytest.raises(DatabaseError, match=rf"environment {ids[1]} 'damaged'.*{re.escape(expected)}"):
            db.get(ids[1])
        db.delete(ids[1])
        assert db.packed().names == ("a", "c") and db.refused == []


def test_the_index_built_from_the_packed_load_equals_the_one_built_from_maps(tmp_path) -> None:
    maps = [sample(f"m{i}", n=i % 7, seed=i) for i in range(30)]
    maps += [LandmarkMap.isotropic(("Z", "L1"), [[1.0, 2.0], [-3.0, 0.5]], 0.1, "other")]
    with EnvDatabase(tmp_path / "env.db") as db:
        db.store_many(maps)
        packed, index = MapIndex(db.packed()), MapIndex.from_maps(db.maps())
    for attr in ("env_ids", "x_m", "y_m", "var_m2", "aniso_m2", "lam_max", "starts", "extent_m"):
        assert np.array_equal(getattr(packed, attr), getattr(index, attr)), attr
    assert packed.names == index.names and packed.postings.keys() == index.postings.keys()
    for lid, (owners, rows) in index.postings.items():
        assert np.array_equal(packed.postings[lid][0], owners) and np.array_equal(packed.postings[lid][1], rows)


# ---- classes and facings (schema 3) ----

def test_classes_and_facings_are_stored_exactly_and_the_defaults_as_null(tmp_path) -> None:
    path = tmp_path / "env.db"
    plain, rich = sample("plain", n=5, seed=1), with_classes_and_facings(sample("rich", n=7, seed=2))
    only_classes = LandmarkMap(plain.ids, plain.means_m, plain.covs_m2, "classes", {}, ("Y",) * 5)
    with EnvDatabase(path) as db:
        ids = db.store_many([plain, rich, only_classes])
        for env_id, want in zip(ids, (plain, rich, only_classes), strict=True):
            assert same_landmarks(db.get(env_id), want)
        assert [m for _, m in db.maps()] == [db.get(i) for i in ids]
        db.replace(ids[0], rich)
        assert same_landmarks(db.get(ids[0]), rich)
        db.replace(ids[0], plain)
        assert same_landmarks(db.get(ids[0]), plain)
    blobs = _optional_blobs(path)
    assert blobs[0][1:] == (None, None)  # the defaults take no space
    assert blobs[1][1] is not None and blobs[1][2] is not None
    assert blobs[2][1] is not None and blobs[2][2] is None
    with EnvDatabase(path, read_only=True) as db:
        assert db.packed().names == ("plain", "rich", "classes") and db.refused == []


def test_a_migration_from_schema_2_that_fails_leaves_it_as_it_was(tmp_path, monkeypatch) -> None:
    path = tmp_path / "old.db"
    envdb_files.write_schema_2(path, _schema_1_entries())
    # The third column cannot be added: the two before it must not stay either.
    monkeypatch.setattr(envdb, "_OPTIONAL_COLUMNS", ("classes", "facings", "no such;type"))
    with pytest.raises(DatabaseError, match=r"cannot migrate schema 2 to 3.*left untouched"):
        EnvDatabase(path)
    monkeypatch.undo()
    conn = sqlite3.connect(path)
    assert conn.execute("SELECT version FROM schema_version").fetchone() == (2,)
    assert [r[1] for r in conn.execute("PRAGMA table_info(landmark_sets)")][-1] == "numbers"
    conn.close()
    with EnvDatabase(path) as db:
        assert [m.name for _, m in db.maps()] == ["a", "empty", "b"]


OPTIONAL_DAMAGE = [
    ("short-classes", "classes = substr(classes, 1, 9)", (), "classes BLOB holds 9 bytes"),
    ("text-facings", "facings = 'abc'", (), "facings BLOB holds a str"),
    ("unknown-class", "classes = ?", (np.array([1, 2, 99, 3], "<i8").tobytes(),),
     "landmark 'L2' has a class code that names no landmark class"),
    ("facing-without-variance", "facings = ?", (np.array([[0.5, np.nan]] + [[np.nan, np.nan]] * 3, "<f8").tobytes(),),
     "landmark 'L0' has a facing without a finite positive variance"),
    ("variance-without-facing", "facings = ?", (np.array([[np.nan, np.nan], [np.nan, 1.0]] + [[np.nan, np.nan]] * 2,
                                                         "<f8").tobytes(),),
     "landmark 'L1' has a facing that is not finite"),
]


@pytest.mark.parametrize(("sql", "params", "expected"), [(q, a, e) for _, q, a, e in OPTIONAL_DAMAGE],
                         ids=[n for n, _, _, _ in OPTIONAL_DAMAGE])
def test_damaged_classes_or_facings_are_refused_with_their_reason(tmp_path, sql, params, expected) -> None:
    path = tmp_path / "env.db"
    with EnvDatabase(path) as db:
        ids = db.store_many([with_classes_and_facings(sample(name, seed=i)) for i, name in enumerate("abc")])
    _set(path, ids[1], sql, *params)
    with EnvDatabase(path) as db:
        assert db.packed().names == ("a", "c")
        assert [(env_id, name) for env_id, name, _ in db.refused] == [(ids[1], "b")]
        assert expected in db.refused[0][2]
        assert [m.name for _, m in db.maps()] == ["a", "c"]
        with pytest.raises(DatabaseError, match=re.escape(expected)):
            db.get(ids[1])
        assert same_landmarks(db.get(ids[2]), with_classes_and_facings(sample("c", seed=2)))


def test_sqlites_in_memory_name_is_refused_and_makes_no_file(tmp_path, monkeypatch) -> None:
    """`--db :memory:` would otherwise leave a database file named `:memory:` in the current folder."""
    monkeypatch.chdir(tmp_path)
    for path in (":memory:", Path(":memory:")):
        with pytest.raises(DatabaseError, match="in-memory"):
            EnvDatabase(path)
    assert list(tmp_path.iterdir()) == []
