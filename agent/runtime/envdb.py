"""The environment database: landmark maps of known environments in one SQLite file.

Schema version 3 (the `schema_version` table holds it; the SQLite header's application_id
marks the file as envid's):

    environments(id INTEGER PRIMARY KEY AUTOINCREMENT  -- the environment index, never reused
                 name TEXT UNIQUE, created TEXT (ISO 8601 UTC), source TEXT, robot TEXT,
                 metadata TEXT (JSON object), revision INTEGER (db revision of its last change))
    landmark_ids(code INTEGER PRIMARY KEY, landmark_id TEXT UNIQUE)  -- every landmark id and class stored
    landmark_sets(env_id -> environments.id ON DELETE CASCADE, n_landmarks INTEGER,
                  codes BLOB,    -- n little-endian int64: the landmark_ids code of each id, in map order
                  numbers BLOB,  -- n × 5 little-endian float64: x_m, y_m, cov_xx_m2, cov_xy_m2, cov_yy_m2
                  classes BLOB,  -- n little-endian int64: the landmark_ids code of each class;
                                 --   NULL: every class is its landmark's id
                  facings BLOB)  -- n × 2 little-endian float64: facing_rad, facing_var_rad2 (NaN, NaN
                                 --   where none is known); NULL: no landmark's facing is known
    db_state(revision INTEGER)  -- increases with every change; survives restarts

One row and two BLOBs per map, so loading N maps is one query and one numpy pass over the
concatenated BLOBs (`packed()`, which the identification index is built from without a Python
object per landmark). Numbers read back bit for bit, and a covariance is stored as its upper
triangle (xx, xy, yy), so it reads back exactly symmetric. The file runs in WAL mode with
synchronous=FULL, so a store() that returned survives a crash.

The two NULL defaults keep a map without repeated classes or facings (every map stored before
schema 3) as small and as fast to load as before.

Older schemas are migrated in place when such a file is opened for writing, in one transaction,
so a crash during it leaves the file as it was; ids, names, metadata, revision and the
operating point are not touched. Schema 2 (landmark_sets without classes and facings) gains the
two columns, NULL for every map. Schema 1 (one `landmarks` row per landmark: env_id, seq,
landmark_id, mean_x_m, mean_y_m, cov_xx_m2, cov_xy_m2, cov_yy_m2) has every map packed into
landmark_sets and `landmarks` dropped. Opened read-only, an older file is copied into memory
and the copy migrated.
Every change is one `BEGIN IMMEDIATE` transaction (one writer at a time). Before anything is
written, an existing file is inspected read-only; a file that is not an envid database (not
SQLite, another application's SQLite, a newer schema, truncated or damaged) raises
DatabaseError and is left byte-for-byte untouched. A new database is built in a temporary file
and linked into place, so a crash while creating leaves either nothing or a complete database.
A database opened read-only is never written (nor created).

Every map stored and every map read back is checked against the database's `InputLimits`
(agent.models.bounds): a map outside them is refused by `store`, and one found in the file
(stored by an older envid or under wider limits) is left out of `maps()`, listed in `refused`,
and refused by `get`, so that it never reaches an identification; `envid db rm` removes it.
A map whose row is damaged (a BLOB whose length disagrees with its count, a code missing from
landmark_ids, an id twice in one map, a facing without a positive variance) is refused the
same way, saying what is wrong.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime
import itertools
import json
import os
import sqlite3
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from agent.errors import DatabaseError
from agent.models.bounds import DEFAULT_LIMITS, InputLimits
from agent.models.landmark_map import FACING_FLAWS, LandmarkMap, facing_flaws
from agent.models.packed_maps import PackedMaps
from agent.runtime.map_yaml import fsync_folder
from agent.runtime.operating_point import OperatingPoint

SCHEMA_VERSION = 3
APPLICATION_ID = 0x656E7669  # "envi": marks the SQLite header as an envid database
BUSY_TIMEOUT_MS = 10_000
_SQLITE_MAGIC = b"SQLite format 3\x00"
# Metadata keys the database owns: stored as columns (or derived), not in the JSON column.
_COLUMN_KEYS = ("env_id", "created", "source", "robot")

_SCHEMA = """
CREATE TABLE schema_version (version INTEGER NOT NULL);
CREATE TABLE db_state (revision INTEGER NOT NULL);
CREATE TABLE environments (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    name TEXT NOT NULL UNIQUE,
    created TEXT NOT NULL,
    source TEXT NOT NULL,
    robot TEXT NOT NULL,
    metadata TEXT NOT NULL,
    revision INTEGER NOT NULL
);
"""
# The landmark tables (the migration from schema 1 creates them; from schema 2, adds _OPTIONAL_COLUMNS).
_LANDMARK_TABLES = """
CREATE TABLE landmark_ids (
    code INTEGER PRIMARY KEY,
    landmark_id TEXT NOT NULL UNIQUE
);
CREATE TABLE landmark_sets (
    env_id INTEGER PRIMARY KEY REFERENCES environments(id) ON DELETE CASCADE,
    n_landmarks INTEGER NOT NULL,
    codes BLOB NOT NULL,
    numbers BLOB NOT NULL,
    classes BLOB,
    facings BLOB
);
"""
_OPTIONAL_COLUMNS = ("classes", "facings")  # the columns schema 3 added to landmark_sets
_CODE = np.dtype("<i8")  # a landmark_ids code in a codes BLOB
_NUMBER = np.dtype("<f8")  # one of a landmark's five numbers in a numbers BLOB
_NUMBERS_PER_LANDMARK = 5
_FACING_NUMBERS = 2  # facing_rad, facing_var_rad2 in a facings BLOB


@dataclass(frozen=True)
class EnvRecord:
    """One stored environment, without its landmarks."""

    env_id: int
    name: str
    n_landmarks: int
    created: str
    source: str
    robot: str


EnvKey = int | str  # an environment id (int) or name (str)


class EnvDatabase:
    """The environment database at `path` (see the module docstring).

    create=True makes a new database when the file is missing (`created` then tells);
    create=False raises DatabaseError instead. read_only=True never writes (nor creates) the
    file: every change raises DatabaseError. limits: what a stored map must respect.
    Use as a context manager or call close().
    """

    def __init__(self, path: str | Path, create: bool = True, *, read_only: bool = False,
                 limits: InputLimits = DEFAULT_LIMITS):
        if str(path) == ":memory:":  # SQLite's name for a database in memory, a file here: say so
            raise DatabaseError(":memory: names an in-memory database; envid keeps its maps in a file: "
                                "give a file path (e.g. a temporary one)")
        self.path = Path(path)
        self.limits = limits
        self.read_only = read_only
        #: Maps the last maps() left out for breaking the limits: (env_id, name, what is wrong).
        self.refused: list[tuple[int, str, str]] = []
        self.created = False
        version = SCHEMA_VERSION
        if self.path.exists():
            version = _inspect(self.path)
        elif create and not read_only:
            _create(self.path)
            self.created = True
        else:
            raise DatabaseError(f"{self.path}: no such environment database (import a map to create one)")
        conn = _connect(self.path, _read_only_mode(self.path) if read_only else None)
        if version < SCHEMA_VERSION:
            conn = _migrated_copy(conn, self.path, version) if read_only else _migrate(conn, self.path, version)
        self._conn: sqlite3.Connection | None = conn

    # ---- reading -------------------------------------------------------------------------

    @property
    def revision(self) -> int:
        """Increases with every change to the database (also across processes and restarts)."""
        return int(self._query("SELECT revision FROM db_state")[0][0])

    def get(self, key: EnvKey) -> LandmarkMap:
        """The stored map; metadata holds env_id, created, source and robot besides its own.

        A stored map outside the limits raises DatabaseError saying why."""
        env_id = self._env_id(key)
        rows, packed, optional, refused = self._read("WHERE e.id = :env_id", {"env_id": env_id}, _META_COLUMNS)
        if refused:
            _, name, problem = refused[0]
            raise DatabaseError(f"{self.path}: environment {env_id} {name!r} is outside the limits "
                                f"({problem}); remove it with `envid db rm {env_id}`")
        return optional.landmark_map(packed, 0, _metadata(rows[0]))

    def maps(self) -> list[tuple[int, LandmarkMap]]:
        """Every stored map within the limits with its env_id, in id order (one pass, as `packed`);
        the others are left out and listed in `refused`."""
        rows, packed, optional, self.refused = self._read("", {}, _META_COLUMNS)
        return [(row[0], optional.landmark_map(packed, b, _metadata(row))) for b, row in enumerate(rows)]

    def packed(self) -> PackedMaps:
        """Every stored map within the limits, packed (without metadata), in id order: one query
        over the maps and one numpy pass over their BLOBs; the others are left out and listed in
        `refused`. What the identification index is built from: with the classes and the facings
        where a map stores them."""
        _, packed, optional, self.refused = self._read("", {}, "")
        classes, facings = optional.classes, optional.facings
        extra: dict[str, Any] = {}
        if classes.has.any():
            class_codes = packed.codes.copy()
            # The class rows are the rows of the maps that store classes, in map order, as the mask's.
            class_codes[np.repeat(classes.has, packed.sizes)] = classes.values[:, 0]
            extra["class_codes"] = class_codes
        if facings.has.any():  # the others' landmarks know no facing: NaN, NaN
            rows = np.full((len(packed.codes), 2), np.nan)
            rows[np.repeat(facings.has, packed.sizes)] = facings.values
            extra["facings"] = rows
        return dataclasses.replace(packed, **extra) if extra else packed

    def _read(self, where: str, params: dict[str, Any], columns: str
              ) -> tuple[list[tuple], PackedMaps, _OptionalColumns, list[tuple[int, str, str]]]:
        """(rows of the maps kept, those maps packed, their classes and facings, (env_id, name,
        problem) of the others)."""
        vocabulary = self._query("SELECT code, landmark_id FROM landmark_ids ORDER BY code")
        rows = self._stream(_SETS_SQL.format(columns=columns, where=where),
                            {"limit": self.limits.max_landmarks_per_map, **params})
        return _unpack(rows, vocabulary, self.limits)

    def records(self) -> list[EnvRecord]:
        """A small record per environment, in id order."""
        rows = self._query(
            "SELECT e.id, e.name, COALESCE(s.n_landmarks, 0), e.created, e.source, e.robot FROM environments e "
            "LEFT JOIN landmark_sets s ON s.env_id = e.id ORDER BY e.id")
        return [EnvRecord(*row) for row in rows]

    def __len__(self) -> int:
        return int(self._query("SELECT COUNT(*) FROM environments")[0][0])

    def operating_point(self) -> OperatingPoint | None:
        """The stored operating point (`envid calibrate`), or None; DatabaseError when unreadable."""
        if not self._query("SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = 'calibration'"):
            return None
        rows = self._query("SELECT value FROM calibration WHERE id = 1")
        if not rows:
            return None
        try:
            return OperatingPoint.from_dict(json.loads(rows[0][0]))
        except (ValueError, TypeError) as exc:
            raise DatabaseError(f"{self.path}: the stored operating point is damaged ({exc}); "
                                "run envid calibrate again") from exc

    def store_operating_point(self, point: OperatingPoint) -> None:
        """Store (or replace) the operating point; the maps and the revision are untouched (the
        point records the revision it was fitted on). The table is made on first use, so
        databases of earlier envid versions stay readable by them."""
        with self._write() as conn:
            conn.execute("CREATE TABLE IF NOT EXISTS calibration (id INTEGER PRIMARY KEY CHECK (id = 1), "
                         "value TEXT NOT NULL)")
            conn.execute("INSERT OR REPLACE INTO calibration VALUES (1, ?)",
                         (json.dumps(point.as_dict(), allow_nan=False),))

    # ---- writing -------------------------------------------------------------------------

    def store(self, landmark_map: LandmarkMap, name: str | None = None, source: str | None = None,
              robot: str | None = None) -> int:
        """Store a new environment and return its id.

        name defaults to the map's name when that is usable (non-empty, not a number), else
        `env-<id>`; source, robot and created default to
        the map's metadata (created to the current UTC time). A name in use raises DatabaseError.
        """
        with self._write() as conn:
            return _insert(_LandmarkCodes(conn), self._within_limits(landmark_map), name, source, robot)

    def store_many(self, maps: Iterable[LandmarkMap]) -> list[int]:
        """Store several maps (named by their names) in ONE transaction: all or none."""
        with self._write() as conn:
            codes = _LandmarkCodes(conn)
            return [_insert(codes, self._within_limits(m), None, None, None) for m in maps]

    def rename(self, key: EnvKey, new_name: str) -> None:
        _check_name(new_name)
        with self._write() as conn:
            env_id = self._env_id(key, conn)
            _require_free(conn, new_name, env_id)
            conn.execute("UPDATE environments SET name = ?, revision = ? WHERE id = ?",
                         (new_name, _bump(conn), env_id))

    def delete(self, key: EnvKey) -> None:
        with self._write() as conn:
            env_id = self._env_id(key, conn)
            _bump(conn)
            conn.execute("DELETE FROM environments WHERE id = ?", (env_id,))

    def replace(self, key: EnvKey, landmark_map: LandmarkMap) -> None:
        """Replace the landmarks of an existing environment in one transaction: all or none.

        Id, name and metadata stay. A map without landmarks is refused (to drop an environment,
        delete it).
        """
        with self._write() as conn:
            env_id = self._env_id(key, conn)
            if not len(landmark_map):
                raise DatabaseError(f"{self.path}: map {landmark_map.name!r} has no landmarks; environment "
                                    f"{env_id} keeps its own (to drop the environment, remove it)")
            conn.execute("UPDATE environments SET revision = ? WHERE id = ?", (_bump(conn), env_id))
            _insert_landmarks(_LandmarkCodes(conn), env_id, self._within_limits(landmark_map))

    # ---- lifetime ------------------------------------------------------------------------

    def close(self) -> None:
        if self._conn is not None:
            self._conn.close()
            self._conn = None

    def discard_if_new(self) -> None:
        """Close; and delete the file when this object created it and nothing was ever stored in
        it (revision 0), as when the command that opened it cannot start. Else it stays."""
        empty = self.created and self._conn is not None and not self.read_only and self.revision == 0
        self.close()
        if empty:
            for file in (self.path, Path(f"{self.path}-wal"), Path(f"{self.path}-shm")):
                file.unlink(missing_ok=True)

    def __enter__(self) -> EnvDatabase:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---- helpers -------------------------------------------------------------------------

    def _connection(self) -> sqlite3.Connection:
        if self._conn is None:
            raise DatabaseError(f"{self.path}: the database is closed")
        return self._conn

    def _query(self, sql: str, params: tuple | dict[str, Any] = ()) -> list[tuple]:
        try:
            return self._connection().execute(sql, params).fetchall()
        except sqlite3.Error as exc:
            raise DatabaseError(f"{self.path}: cannot read the database ({exc})") from exc

    def _stream(self, sql: str, params: dict[str, Any]) -> Iterator[tuple]:
        """The rows of a query, fetched a batch at a time (so that a caller that keeps only part of
        each row never holds them all)."""
        try:
            cursor = self._connection().execute(sql, params)
            while batch := cursor.fetchmany(_FETCH_ROWS):
                yield from batch
        except sqlite3.Error as exc:
            raise DatabaseError(f"{self.path}: cannot read the database ({exc})") from exc

    def _within_limits(self, landmark_map: LandmarkMap) -> LandmarkMap:
        problem = self.limits.map_problem(landmark_map.ids, landmark_map.means_m, landmark_map.covs_m2)
        if problem:
            raise DatabaseError(f"map {landmark_map.name!r}: {problem}; nothing was stored")
        return landmark_map

    @contextlib.contextmanager
    def _write(self) -> Iterator[sqlite3.Connection]:
        """One write transaction: BEGIN IMMEDIATE takes the write lock before anything is read."""
        if self.read_only:
            raise DatabaseError(f"{self.path}: opened read-only; nothing was stored")
        conn = self._connection()
        try:
            conn.execute("BEGIN IMMEDIATE")
        except sqlite3.Error as exc:
            raise DatabaseError(f"{self.path}: cannot start a write ({exc})") from exc
        try:
            yield conn
            conn.execute("COMMIT")
        except BaseException as exc:
            with contextlib.suppress(sqlite3.Error):  # a failed COMMIT may have ended it already
                conn.execute("ROLLBACK")
            if isinstance(exc, sqlite3.IntegrityError):
                raise DatabaseError(f"{self.path}: change refused ({exc}); nothing was stored") from exc
            if isinstance(exc, sqlite3.Error):
                raise DatabaseError(f"{self.path}: cannot write ({exc}); nothing was stored") from exc
            raise

    def _env_id(self, key: EnvKey, conn: sqlite3.Connection | None = None) -> int:
        """The id of environment `key` (an int id or a str name); DatabaseError when absent."""
        if isinstance(key, bool) or not isinstance(key, (int, str)):
            raise DatabaseError(f"expected an environment id or name, got {key!r}")
        column = "id" if isinstance(key, int) else "name"
        row = (conn or self._connection()).execute(
            f"SELECT id FROM environments WHERE {column} = ?", (key,)).fetchone()
        if row is None:
            what = f"with id {key}" if isinstance(key, int) else f"named {key!r}"
            raise DatabaseError(f"{self.path}: no environment {what} (see `envid db list`)")
        return int(row[0])


# One query for every map: each environment with its landmark set, in id order. The BLOBs of a
# map with more landmarks than the limit (:limit) are not read at all (they come as NULL).
_SETS_SQL = (
    "SELECT e.id, e.name, s.n_landmarks, "
    + ", ".join(f"CASE WHEN s.n_landmarks <= :limit THEN s.{blob} END"
                for blob in ("codes", "numbers", *_OPTIONAL_COLUMNS))
    + "{columns} FROM environments e LEFT JOIN landmark_sets s ON s.env_id = e.id {where} ORDER BY e.id"
)
_BLOB_COLUMNS = slice(3, 7)  # where a row of _SETS_SQL holds its BLOBs: codes, numbers, classes, facings
# What maps() and get() read besides, for a map's metadata (kept rows[3:7]).
_META_COLUMNS = ", e.created, e.source, e.robot, e.metadata"
# Rows fetched at a time, and landmarks checked at a time: both bound the memory a load needs on
# top of the packed numbers themselves (a batch of rows ≈ 2 MB, a check's temporaries ≈ 2 MB each).
_FETCH_ROWS = 4096
_CHECK_ROWS = 65_536


def _metadata(row: tuple) -> dict[str, Any]:
    env_id, created, source, robot, metadata = row[0], *row[3:7]
    return {**json.loads(metadata), "env_id": env_id, "created": created, "source": source, "robot": robot}


def _unpack(rows: Iterable[tuple], vocabulary_rows: list[tuple], limits: InputLimits
            ) -> tuple[list[tuple], PackedMaps, _OptionalColumns, list[tuple[int, str, str]]]:
    """Unpack the maps of `rows` (_SETS_SQL's, id order) in one numpy pass: (the rows of the maps
    kept without their BLOBs, those maps, their classes and facings, (env_id, name, problem) of
    the maps refused). A map is refused when its row is damaged or a landmark breaks `limits`;
    vocabulary_rows are landmark_ids' (code, id)."""
    refused = []
    kept: list[tuple] = []
    code_bytes, number_bytes = bytearray(), bytearray()  # grown in place, never held twice
    class_bytes, facing_bytes = bytearray(), bytearray()
    class_maps: list[int] = []  # the kept maps that store classes, and facings (the others: NULL)
    facing_maps: list[int] = []
    for row in rows:
        codes_blob, numbers_blob, classes_blob, facings_blob = row[_BLOB_COLUMNS]
        problem = _set_problem(row[2], codes_blob, numbers_blob, classes_blob, facings_blob, limits)
        if problem:
            refused.append((row[0], row[1], problem))
            continue
        if classes_blob is not None:
            class_maps.append(len(kept))
            class_bytes += classes_blob
        if facings_blob is not None:
            facing_maps.append(len(kept))
            facing_bytes += facings_blob
        kept.append(row[:3] + row[7:])
        code_bytes += codes_blob
        number_bytes += numbers_blob
    usable = [(code, lid) for code, lid in vocabulary_rows if isinstance(lid, str) and lid]
    vocabulary = tuple(lid for _, lid in usable)
    known_codes = np.array([code for code, _ in usable], dtype=np.int64)
    codes = np.frombuffer(code_bytes, _CODE).astype(np.int64, copy=False)
    numbers = np.frombuffer(number_bytes, _NUMBER).reshape(-1, _NUMBERS_PER_LANDMARK)
    sizes = np.fromiter((row[2] for row in kept), np.int64, len(kept))
    owner = np.repeat(np.arange(len(kept)), sizes)
    classes = _OptionalColumn.unpack(class_maps, class_bytes, _CODE, 1, sizes)
    facings = _OptionalColumn.unpack(facing_maps, facing_bytes, _NUMBER, _FACING_NUMBERS, sizes)
    # Per landmark: its code names an id (the vocabulary is in code order), ...
    index, known = _vocabulary_index(known_codes, codes)
    class_index, class_known = _vocabulary_index(known_codes, classes.values[:, 0])
    classes = classes.with_values(class_index[:, None])
    facing_flaw = facing_flaws(facings.values[:, 0], facings.values[:, 1])
    # ... the id appears once in its map, ...
    key = owner * (len(known_codes) + 1) + index
    ordered = np.sort(key)
    repeated = ordered[1:][ordered[1:] == ordered[:-1]]
    twice = np.isin(key, repeated) if repeated.size else np.zeros(len(key), dtype=bool)
    del key, ordered
    # ... and its numbers are within the limits.
    means = numbers[:, 0:2]
    flawed = np.concatenate([np.zeros(0, dtype=bool)] + [
        limits.landmark_flaws(means[i:i + _CHECK_ROWS], _covariances(numbers[i:i + _CHECK_ROWS])) != 0
        for i in range(0, len(numbers), _CHECK_ROWS)])
    # ... and its class names a class and its facing is sound (where the map stores them).
    bad = np.unique(np.concatenate([owner[~known | twice | flawed], classes.owners()[~class_known],
                                    facings.owners()[facing_flaw != 0]]))
    if bad.size:
        starts = np.concatenate([[0], np.cumsum(sizes)])
        for b in bad.tolist():
            rows_b = slice(int(starts[b]), int(starts[b + 1]))
            if (~known[rows_b] | twice[rows_b] | flawed[rows_b]).any():
                problem = _landmark_problem(codes[rows_b], known[rows_b], twice[rows_b], index[rows_b], vocabulary,
                                            means[rows_b], _covariances(numbers[rows_b]), limits)
            else:
                ids = tuple(vocabulary[k] for k in index[rows_b].tolist())
                problem = _optional_problem(ids, classes.rows_of(b, class_known), facings.rows_of(b, facing_flaw))
            refused.append((kept[b][0], kept[b][1], problem))
        keep = np.ones(len(kept), dtype=bool)
        keep[bad] = False
        rows_kept = keep[owner]
        kept = [row for row, k in zip(kept, keep.tolist(), strict=True) if k]
        index, numbers, sizes = index[rows_kept], numbers[rows_kept], sizes[keep]
        classes, facings = classes.kept(keep), facings.kept(keep)
        refused.sort()
    packed = PackedMaps(
        env_ids=np.fromiter((row[0] for row in kept), np.int64, len(kept)),
        names=tuple(row[1] for row in kept),
        starts=np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64),
        vocabulary=vocabulary, codes=index, means_m=numbers[:, 0:2], cov_triples_m2=numbers[:, 2:5])
    return kept, packed, _OptionalColumns(classes, facings), refused


def _vocabulary_index(known_codes: np.ndarray, codes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per code: (its index in the vocabulary (known_codes, increasing), whether it is there)."""
    index = np.searchsorted(known_codes, codes)
    known = index < len(known_codes)
    known[known] = known_codes[index[known]] == codes[known]
    return index, known


@dataclass(frozen=True)
class _OptionalColumn:
    """An optional landmark_sets column (NULL by default) of M maps, unpacked: has (M,) bool, whether
    each map stores it; values (K, width), the rows of the maps that do, in map order; map b's
    rows are values[starts[b]:starts[b + 1]] (none where it stores none)."""

    has: np.ndarray
    values: np.ndarray
    starts: np.ndarray

    @classmethod
    def unpack(cls, maps: list[int], blobs: bytearray, dtype: np.dtype, width: int, sizes: np.ndarray
               ) -> _OptionalColumn:
        """The column of the maps `maps` (increasing) stored, as their concatenated BLOBs."""
        has = np.zeros(len(sizes), dtype=bool)
        has[maps] = True
        starts = np.concatenate([[0], np.cumsum(np.where(has, sizes, 0))]).astype(np.int64)
        return cls(has, np.frombuffer(blobs, dtype).reshape(-1, width), starts)

    def with_values(self, values: np.ndarray) -> _OptionalColumn:
        return _OptionalColumn(self.has, values, self.starts)

    def owners(self) -> np.ndarray:
        """(K,) the map of each row of values."""
        return np.repeat(np.arange(len(self.has)), np.diff(self.starts))

    def rows(self, b: int) -> np.ndarray | None:
        """Map b's rows, or None where it stores none."""
        return self.values[self.starts[b]:self.starts[b + 1]] if self.has[b] else None

    def rows_of(self, b: int, per_row: np.ndarray) -> np.ndarray | None:
        """Map b's part of `per_row` (K,), an array along values, or None where it stores none."""
        return per_row[self.starts[b]:self.starts[b + 1]] if self.has[b] else None

    def kept(self, keep: np.ndarray) -> _OptionalColumn:
        """The column of the maps `keep` (M,) bool selects."""
        sizes = np.diff(self.starts)[keep]
        return _OptionalColumn(self.has[keep], self.values[keep[self.owners()]],
                               np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64))


@dataclass(frozen=True)
class _OptionalColumns:
    """The classes (vocabulary indices) and facings (facing_rad, facing_var_rad2) of packed maps."""

    classes: _OptionalColumn
    facings: _OptionalColumn

    def landmark_map(self, packed: PackedMaps, b: int, metadata: dict[str, Any]) -> LandmarkMap:
        """Packed map b with its classes and facings, as a LandmarkMap."""
        landmark_map = packed.landmark_map(b, metadata)
        classes, facings = self.classes.rows(b), self.facings.rows(b)
        if classes is None and facings is None:  # the defaults: nothing to add
            return landmark_map
        extra: dict[str, Any] = {}
        if classes is not None:
            extra["classes"] = tuple(packed.vocabulary[k] for k in classes[:, 0].tolist())
        if facings is not None:
            extra["facing_rad"], extra["facing_var_rad2"] = facings[:, 0], facings[:, 1]
        m = landmark_map
        return LandmarkMap(m.ids, m.means_m, m.covs_m2, m.name, m.metadata, **extra)


def _covariances(numbers: np.ndarray) -> np.ndarray:
    """(n, 5) landmark numbers → (n, 2, 2) covariances, m²."""
    return numbers[:, [2, 3, 3, 4]].reshape(-1, 2, 2)


def _set_problem(n_landmarks: Any, codes: Any, numbers: Any, classes: Any, facings: Any, limits: InputLimits
                 ) -> str | None:
    """What is wrong with a landmark_sets row as a whole (its count and BLOB sizes), or None."""
    if n_landmarks is None:
        return "damaged: it has no landmark set"
    if not isinstance(n_landmarks, int) or n_landmarks < 0:
        return f"damaged: its landmark count is {n_landmarks!r}"
    if n_landmarks > limits.max_landmarks_per_map:
        return f"{n_landmarks} landmarks, more than limits.max_landmarks_per_map ({limits.max_landmarks_per_map})"
    for what, blob, width in (("codes", codes, _CODE.itemsize),
                              ("numbers", numbers, _NUMBER.itemsize * _NUMBERS_PER_LANDMARK),
                              ("classes", classes, _CODE.itemsize),
                              ("facings", facings, _NUMBER.itemsize * _FACING_NUMBERS)):
        if what in _OPTIONAL_COLUMNS and blob is None:
            continue
        if not isinstance(blob, bytes) or len(blob) != width * n_landmarks:
            held = f"{len(blob)} bytes" if isinstance(blob, bytes) else f"a {type(blob).__name__}"
            return (f"damaged: its {what} BLOB holds {held}, expected {width * n_landmarks} bytes "
                    f"for {n_landmarks} landmarks")
    return None


def _landmark_problem(codes: np.ndarray, known: np.ndarray, twice: np.ndarray, index: np.ndarray,
                      vocabulary: tuple[str, ...], means: np.ndarray, covs: np.ndarray,
                      limits: InputLimits) -> str:
    """What is wrong with the landmarks of one refused map (arrays of its rows)."""
    if not known.all():
        i = int(np.flatnonzero(~known)[0])
        return f"damaged: landmark {i} has code {int(codes[i])}, which names no landmark id"
    ids = tuple(vocabulary[k] for k in index.tolist())
    if twice.any():
        return f"damaged: landmark id {ids[int(np.flatnonzero(twice)[0])]!r} appears twice"
    return str(limits.map_problem(ids, means, covs))


def _optional_problem(ids: tuple[str, ...], class_known: np.ndarray | None, facing_flaw: np.ndarray | None
                      ) -> str:
    """What is wrong with the classes or facings of one refused map (arrays of its rows; None where
    it stores none)."""
    if class_known is not None and not class_known.all():
        i = int(np.flatnonzero(~class_known)[0])
        return f"damaged: landmark {ids[i]!r} has a class code that names no landmark class"
    assert facing_flaw is not None  # a map refused for neither ids nor classes has a flawed facing
    i = int(np.flatnonzero(facing_flaw)[0])
    return f"damaged: landmark {ids[i]!r} {FACING_FLAWS[facing_flaw[i]]}"


def _insert(codes: _LandmarkCodes, landmark_map: LandmarkMap, name: str | None,
            source: str | None, robot: str | None) -> int:
    conn = codes.conn
    meta = dict(landmark_map.metadata)
    created = meta.get("created") or _utc_now()
    source = meta.get("source", "") if source is None else source
    robot = meta.get("robot", "") if robot is None else robot
    for key, value in (("created", created), ("source", source), ("robot", robot)):
        if not isinstance(value, str):
            raise DatabaseError(f"map {landmark_map.name!r}: {key} is {value!r}, expected text")
    try:
        meta_json = json.dumps({k: v for k, v in meta.items() if k not in _COLUMN_KEYS}, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise DatabaseError(f"map {landmark_map.name!r}: metadata is not plain data ({exc})") from exc
    revision = _bump(conn)
    (next_id,) = conn.execute(
        "SELECT COALESCE((SELECT seq FROM sqlite_sequence WHERE name = 'environments'), 0) + 1").fetchone()
    if name is None:  # the map's own name when it can be one, else a generated one
        name = landmark_map.name if name_problem(landmark_map.name) is None else \
            _free_generated_name(conn, next_id)
    _check_name(name)
    _require_free(conn, name, None)
    conn.execute("INSERT INTO environments VALUES (?, ?, ?, ?, ?, ?, ?)",
                 (next_id, name, created, source, robot, meta_json, revision))
    _insert_landmarks(codes, next_id, landmark_map)
    return int(next_id)


def _insert_landmarks(codes: _LandmarkCodes, env_id: int, landmark_map: LandmarkMap) -> None:
    """Store (or replace) the landmark set of environment env_id; classes and facings NULL where
    they are the defaults (every class its id; no facing known)."""
    m = landmark_map
    c = m.covs_m2
    numbers = np.column_stack([m.means_m, c[:, 0, 0], c[:, 0, 1], c[:, 1, 1]])
    classes = None if m.classes == m.ids else codes.blob(m.classes)
    facings = np.column_stack([m.facing_rad, m.facing_var_rad2]).astype(_NUMBER).tobytes() \
        if m.has_facing.any() else None
    codes.conn.execute("INSERT OR REPLACE INTO landmark_sets VALUES (?, ?, ?, ?, ?, ?)",
                       (env_id, len(m), codes.blob(m.ids), numbers.astype(_NUMBER).tobytes(), classes, facings))


class _LandmarkCodes:
    """The landmark_ids codes of landmark ids (and classes), within ONE write transaction on conn
    (a rollback voids the codes it assigned, so it must not outlive it); new ids get the next code."""

    def __init__(self, conn: sqlite3.Connection):
        self.conn = conn
        self._known: dict[str, int] = {}

    def blob(self, ids: Iterable[str]) -> bytes:
        """The codes BLOB of `ids`, in their order."""
        return np.array([self._code(lid) for lid in ids], dtype=_CODE).tobytes()

    def _code(self, lid: str) -> int:
        if lid not in self._known:
            row = self.conn.execute("SELECT code FROM landmark_ids WHERE landmark_id = ?", (lid,)).fetchone()
            if row is None:
                row = self.conn.execute("INSERT INTO landmark_ids (landmark_id) VALUES (?) RETURNING code",
                                        (lid,)).fetchone()
            self._known[lid] = int(row[0])
        return self._known[lid]


def _bump(conn: sqlite3.Connection) -> int:
    """Increase the database revision inside the current write transaction; the new value."""
    conn.execute("UPDATE db_state SET revision = revision + 1")
    return int(conn.execute("SELECT revision FROM db_state").fetchone()[0])


def name_problem(name: Any) -> str | None:
    """Why `name` cannot name an environment, or None when it can: the one rule for every way a
    name comes in (learn, rename, import). A name is one printable line, so that it can never
    break a listing or the console's line protocol."""
    if not isinstance(name, str) or not name.strip():
        return "expected non-empty text"
    if not name.isprintable():
        return "expected printable text (no line breaks, tabs or other control characters)"
    if name.isdecimal():
        return "expected a name that is not a number (numbers select environments by id)"
    return None


def _check_name(name: Any) -> None:
    problem = name_problem(name)
    if problem:
        raise DatabaseError(f"environment name {name!r}: {problem}")


def _require_free(conn: sqlite3.Connection, name: str, own_id: int | None) -> None:
    row = conn.execute("SELECT id FROM environments WHERE name = ?", (name,)).fetchone()
    if row is not None and row[0] != own_id:
        raise DatabaseError(f"an environment named {name!r} already exists (id {row[0]}); "
                            "choose another name or remove it first")


def _free_generated_name(conn: sqlite3.Connection, env_id: int) -> str:
    name, k = f"env-{env_id}", 1
    while conn.execute("SELECT 1 FROM environments WHERE name = ?", (name,)).fetchone():
        k += 1
        name = f"env-{env_id}-{k}"
    return name


def _utc_now() -> str:
    """The one place the database reads the wall clock: `created` of a map that has none."""
    return datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


# ---- opening, inspecting and creating files ---------------------------------------------

def _connect(path: Path, uri_mode: str | None = None) -> sqlite3.Connection:
    """A connection with envid's settings; uri_mode="ro" opens read-only and sets nothing."""
    try:
        if uri_mode:
            return sqlite3.connect(f"{path.resolve().as_uri()}?mode={uri_mode}", uri=True,
                                   isolation_level=None)
        conn = sqlite3.connect(path, isolation_level=None, timeout=BUSY_TIMEOUT_MS / 1000)
        conn.execute("PRAGMA journal_mode = WAL")
        conn.execute("PRAGMA synchronous = FULL")
        conn.execute("PRAGMA foreign_keys = ON")
        return conn
    except sqlite3.Error as exc:
        raise DatabaseError(f"{path}: cannot open the database ({exc})") from exc


# How _inspect's errors end: a file that is not envid's (or too new) is someone else's to keep; an
# envid database that is damaged needs its backup.
_NOT_OURS = "it was left untouched; use another path"
_RESTORE = "it was left untouched; restore it from a backup"


def _inspect(path: Path) -> int:
    """The schema version of the envid database at `path`; DatabaseError unless it is a sound
    one. Reads only, writes nothing."""
    header, size = _read_header(path)
    _check_sqlite_header(path, header, size)
    wal = Path(f"{path}-wal")
    _check_length(path, header, size, wal)
    conn = _connect(path, _read_only_mode(path))
    try:
        return _check_contents(path, conn)
    finally:
        conn.close()


def _read_only_mode(path: Path) -> str:
    """How to open `path` read-only: while a WAL exists (a writer has it open, or crashed) through
    it, sharing the writer's locks; without one there is nothing to recover or lock against, so
    immutable, which creates no side files (and works in a folder that cannot be written)."""
    return "ro" if Path(f"{path}-wal").exists() else "ro&immutable=1"


def _read_header(path: Path) -> tuple[bytes, int]:
    """The file's first 100 bytes (the SQLite header, if it is one) and its size in bytes."""
    try:
        with open(path, "rb") as f:
            header = f.read(100)
        size = path.stat().st_size
    except OSError as exc:
        raise DatabaseError(f"{path}: cannot read ({exc.strerror or exc})") from exc
    return header, size


def _check_sqlite_header(path: Path, header: bytes, size: int) -> None:
    """DatabaseError unless the file starts with a whole SQLite header."""
    if size == 0:
        raise DatabaseError(f"{path}: the file is empty, not an envid database; {_NOT_OURS}")
    if len(header) < 100 and _SQLITE_MAGIC.startswith(header[:16]):
        raise DatabaseError(f"{path}: the file is truncated ({size} bytes, shorter than an SQLite "
                            f"header); {_RESTORE}")
    if not header.startswith(_SQLITE_MAGIC):
        raise DatabaseError(f"{path}: not an envid database (not an SQLite file); {_NOT_OURS}")


def _check_length(path: Path, header: bytes, size: int, wal: Path) -> None:
    """DatabaseError if the file is shorter than its SQLite header says and its WAL cannot explain it."""
    (page_size,) = struct.unpack_from(">H", header, 16)
    page_size = 65536 if page_size == 1 else page_size
    change_counter, n_pages = struct.unpack_from(">II", header, 24)
    (valid_for,) = struct.unpack_from(">I", header, 92)  # the change counter n_pages is valid for
    wal_frames = wal.exists() and wal.stat().st_size > 0
    # With frames in the WAL the main file may legitimately lag its header until recovery.
    if valid_for == change_counter and not wal_frames and size < n_pages * page_size:
        raise DatabaseError(f"{path}: the file is truncated ({size} bytes; its header says "
                            f"{n_pages * page_size}); {_RESTORE}")


def _check_contents(path: Path, conn: sqlite3.Connection) -> int:
    """The schema version of the open SQLite file; DatabaseError unless it is envid's, of a schema
    this envid reads, and sound."""
    try:
        ours = _marked_as_envid(conn)
    except sqlite3.Error as exc:
        raise DatabaseError(f"{path}: not a readable envid database ({exc}); {_NOT_OURS}") from exc
    if not ours:
        raise DatabaseError(f"{path}: an SQLite database of another application, not an envid "
                            f"database; {_NOT_OURS}")
    try:
        version = _check_schema_version(path, conn)
        problems = [r[0] for r in conn.execute("PRAGMA quick_check").fetchall()]
    except sqlite3.Error as exc:
        raise DatabaseError(f"{path}: damaged envid database ({exc}); {_RESTORE}") from exc
    if problems != ["ok"]:
        raise DatabaseError(f"{path}: damaged envid database ({'; '.join(problems[:3])}); {_RESTORE}")
    return version


def _marked_as_envid(conn: sqlite3.Connection) -> bool:
    """Whether the file carries envid's application id and its schema_version table."""
    (app_id,) = conn.execute("PRAGMA application_id").fetchone()
    tables = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
    return app_id == APPLICATION_ID and "schema_version" in tables


def _check_schema_version(path: Path, conn: sqlite3.Connection) -> int:
    """The version schema_version holds; DatabaseError unless it holds one, and one this envid reads."""
    rows = conn.execute("SELECT version FROM schema_version").fetchall()
    if len(rows) != 1 or not isinstance(rows[0][0], int) or rows[0][0] < 1:
        raise DatabaseError(f"{path}: damaged envid database (schema_version holds {rows!r}); {_RESTORE}")
    if rows[0][0] > SCHEMA_VERSION:
        raise DatabaseError(f"{path}: envid database schema version {rows[0][0]} is newer than this "
                            f"envid supports ({SCHEMA_VERSION}); upgrade envid. {_NOT_OURS}")
    return int(rows[0][0])


def _create(path: Path) -> None:
    """Build an empty database in a temporary file beside `path`, then link it into place."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.creating")
    for stale in (tmp, Path(f"{tmp}-wal"), Path(f"{tmp}-shm")):
        stale.unlink(missing_ok=True)
    try:
        conn = _connect(tmp)
        try:
            conn.execute("BEGIN IMMEDIATE")
            _execute_script(conn, _SCHEMA + _LANDMARK_TABLES)
            conn.execute("INSERT INTO schema_version VALUES (?)", (SCHEMA_VERSION,))
            conn.execute("INSERT INTO db_state VALUES (0)")
            conn.execute(f"PRAGMA application_id = {APPLICATION_ID}")
            conn.execute("COMMIT")
        finally:
            conn.close()  # the last connection checkpoints the WAL into the file and removes it
        os.link(tmp, path)  # fails if another process created `path` meanwhile: never overwrite
        fsync_folder(path.parent)
    except FileExistsError:
        pass  # created concurrently; inspected below like any existing file
    except (OSError, sqlite3.Error) as exc:
        raise DatabaseError(f"{path}: cannot create the database ({exc})") from exc
    finally:
        tmp.unlink(missing_ok=True)
    _inspect(path)


def _execute_script(conn: sqlite3.Connection, script: str) -> None:
    """Run `;`-separated statements inside the caller's transaction (executescript would commit it)."""
    for statement in filter(str.strip, script.split(";")):
        conn.execute(statement)


# ---- schema 1 or 2 → 3 ------------------------------------------------------------------

def _migrate(conn: sqlite3.Connection, path: Path, version: int) -> sqlite3.Connection:
    """Migrate the schema-`version` database on conn to the current schema in one transaction and
    return conn (module docstring). All or nothing; another process that migrated first leaves
    nothing to do."""
    try:
        conn.execute("BEGIN IMMEDIATE")
    except sqlite3.Error as exc:
        conn.close()
        raise DatabaseError(f"{path}: cannot start migrating schema {version} to {SCHEMA_VERSION} ({exc}); "
                            "it was left untouched") from exc
    try:
        found = conn.execute("SELECT version FROM schema_version").fetchone()[0]
        if found == 1:
            _pack_landmark_rows(conn, path)
        elif found == 2:
            for column in _OPTIONAL_COLUMNS:  # NULL for every stored map: the defaults
                conn.execute(f"ALTER TABLE landmark_sets ADD COLUMN {column} BLOB")
        conn.execute("UPDATE schema_version SET version = ?", (SCHEMA_VERSION,))
        conn.execute("COMMIT")
    except BaseException as exc:
        with contextlib.suppress(sqlite3.Error):
            conn.execute("ROLLBACK")
        conn.close()
        if isinstance(exc, sqlite3.Error):
            raise DatabaseError(f"{path}: cannot migrate schema {version} to {SCHEMA_VERSION} ({exc}); "
                                "it was left untouched") from exc
        raise
    return conn


def _pack_landmark_rows(conn: sqlite3.Connection, path: Path) -> None:
    """Schema 1's landmarks table → landmark_ids and landmark_sets, classes and facings NULL (inside
    the caller's transaction)."""
    _execute_script(conn, _LANDMARK_TABLES)
    codes = _LandmarkCodes(conn)
    rows = conn.execute("SELECT env_id, landmark_id, mean_x_m, mean_y_m, cov_xx_m2, cov_xy_m2, cov_yy_m2 "
                        "FROM landmarks ORDER BY env_id, seq")
    for env_id, landmark_rows in itertools.groupby(rows, key=lambda row: row[0]):
        group = list(landmark_rows)
        try:
            numbers = np.array([row[2:] for row in group], dtype=_NUMBER)
        except (TypeError, ValueError) as exc:  # only a file edited by hand holds text among the numbers
            raise DatabaseError(f"{path}: cannot migrate schema 1 to {SCHEMA_VERSION}: a landmark of "
                                f"environment {env_id} holds {exc}; {_RESTORE}") from exc
        conn.execute("INSERT INTO landmark_sets (env_id, n_landmarks, codes, numbers) VALUES (?, ?, ?, ?)",
                     (env_id, len(group), codes.blob(row[1] for row in group), numbers.tobytes()))
    rows.close()
    conn.execute("INSERT INTO landmark_sets (env_id, n_landmarks, codes, numbers) SELECT id, 0, x'', x'' "
                 "FROM environments WHERE id NOT IN (SELECT env_id FROM landmark_sets)")
    conn.execute("DROP TABLE landmarks")


def _migrated_copy(conn: sqlite3.Connection, path: Path, version: int) -> sqlite3.Connection:
    """A migrated in-memory copy of the schema-`version` database on conn (opened read-only: the
    file is never written); conn is closed."""
    try:
        memory = sqlite3.connect(":memory:", isolation_level=None)
        conn.backup(memory)
    except sqlite3.Error as exc:
        raise DatabaseError(f"{path}: cannot read the database ({exc})") from exc
    finally:
        conn.close()
    return _migrate(memory, path, version)
