"""The environment database: landmark maps of known environments in one SQLite file.

Schema version 1 (the `schema_version` table holds it; the SQLite header's application_id
marks the file as envid's):

    environments(id INTEGER PRIMARY KEY AUTOINCREMENT  -- the environment index, never reused
                 name TEXT UNIQUE, created TEXT (ISO 8601 UTC), source TEXT, robot TEXT,
                 metadata TEXT (JSON object), revision INTEGER (db revision of its last change))
    landmarks(env_id -> environments.id ON DELETE CASCADE, seq (order in the map),
              landmark_id, mean_x_m, mean_y_m, cov_xx_m2, cov_xy_m2, cov_yy_m2)
    db_state(revision INTEGER)  -- increases with every change; survives restarts

Numbers are stored as SQLite REALs and read back bit for bit, except that a zero loses its sign
(SQLite keeps an integral REAL as an integer), and a covariance is stored as its upper triangle
(xx, xy, yy), so it reads back exactly symmetric. The file runs in WAL mode with
synchronous=FULL, so a store() that returned survives a crash.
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
"""

from __future__ import annotations

import contextlib
import datetime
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
from agent.models.landmark_map import LandmarkMap
from agent.runtime.map_yaml import fsync_folder
from agent.runtime.operating_point import OperatingPoint

SCHEMA_VERSION = 1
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
CREATE TABLE landmarks (
    env_id INTEGER NOT NULL REFERENCES environments(id) ON DELETE CASCADE,
    seq INTEGER NOT NULL,
    landmark_id TEXT NOT NULL,
    mean_x_m REAL NOT NULL,
    mean_y_m REAL NOT NULL,
    cov_xx_m2 REAL NOT NULL,
    cov_xy_m2 REAL NOT NULL,
    cov_yy_m2 REAL NOT NULL,
    PRIMARY KEY (env_id, seq),
    UNIQUE (env_id, landmark_id)
) WITHOUT ROWID;
"""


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
        self.path = Path(path)
        self.limits = limits
        self.read_only = read_only
        #: Maps the last maps() left out for breaking the limits: (env_id, name, what is wrong).
        self.refused: list[tuple[int, str, str]] = []
        self.created = False
        if self.path.exists():
            _inspect(self.path)
        elif create and not read_only:
            _create(self.path)
            self.created = True
        else:
            raise DatabaseError(f"{self.path}: no such environment database (import a map to create one)")
        self._conn: sqlite3.Connection | None = _connect(self.path, _read_only_mode(self.path) if read_only
                                                         else None)

    # ---- reading -------------------------------------------------------------------------

    @property
    def revision(self) -> int:
        """Increases with every change to the database (also across processes and restarts)."""
        return int(self._query("SELECT revision FROM db_state")[0][0])

    def get(self, key: EnvKey) -> LandmarkMap:
        """The stored map; metadata holds env_id, created, source and robot besides its own.

        A stored map outside the limits raises DatabaseError saying why."""
        env_id = self._env_id(key)
        maps, refused = self._read_maps("WHERE e.id = ?", (env_id,))
        if refused:
            _, name, problem = refused[0]
            raise DatabaseError(f"{self.path}: environment {env_id} {name!r} is outside the limits "
                                f"({problem}); remove it with `envid db rm {env_id}`")
        return maps[0][1]

    def maps(self) -> list[tuple[int, LandmarkMap]]:
        """Every stored map within the limits with its env_id, in id order (one query); the
        others are left out and listed in `refused`."""
        maps, self.refused = self._read_maps("", ())
        return maps

    def _read_maps(self, where: str, params: tuple) -> tuple[list[tuple[int, LandmarkMap]],
                                                             list[tuple[int, str, str]]]:
        rows = self._query(_MAPS_SQL.format(where=where), (self.limits.max_landmarks_per_map, *params))
        return _maps_from_rows(rows, self.limits, self.path)

    def records(self) -> list[EnvRecord]:
        """A small record per environment, in id order."""
        rows = self._query(
            "SELECT e.id, e.name, COUNT(l.seq), e.created, e.source, e.robot FROM environments e "
            "LEFT JOIN landmarks l ON l.env_id = e.id GROUP BY e.id ORDER BY e.id")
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
            return _insert(conn, self._within_limits(landmark_map), name, source, robot)

    def store_many(self, maps: Iterable[LandmarkMap]) -> list[int]:
        """Store several maps (named by their names) in ONE transaction: all or none."""
        with self._write() as conn:
            return [_insert(conn, self._within_limits(m), None, None, None) for m in maps]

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
            conn.execute("DELETE FROM landmarks WHERE env_id = ?", (env_id,))
            _insert_landmarks(conn, env_id, self._within_limits(landmark_map))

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

    def _query(self, sql: str, params: tuple = ()) -> list[tuple]:
        try:
            return self._connection().execute(sql, params).fetchall()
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


# One query for every map: environments joined with their landmarks in (id, seq) order, with each
# environment's landmark count; the landmarks of one with more than the limit (the first
# parameter) are not read at all: it comes as one row whose landmark columns are NULL. The
# counts are taken once per environment, by the primary key's index, in a subquery that LIMIT
# keeps from being flattened into the join (flattened, each count would run once per landmark).
_MAPS_SQL = (
    "SELECT e.id, e.name, e.created, e.source, e.robot, e.metadata, e.n, l.landmark_id, "
    "l.mean_x_m, l.mean_y_m, l.cov_xx_m2, l.cov_xy_m2, l.cov_yy_m2 FROM "
    "(SELECT *, (SELECT COUNT(*) FROM landmarks c WHERE c.env_id = x.id) AS n FROM environments x "
    "LIMIT -1) e LEFT JOIN landmarks l ON l.env_id = e.id AND e.n <= ? {where} ORDER BY e.id, l.seq"
)


def _maps_from_rows(rows: list[tuple], limits: InputLimits, path: Path
                    ) -> tuple[list[tuple[int, LandmarkMap]], list[tuple[int, str, str]]]:
    """Group joined rows (id order) into maps, numbers reshaped and checked against `limits` in
    one numpy pass; returns the maps within the limits and (env_id, name, problem) of the others."""
    if not rows:
        return [], []
    env_ids = np.fromiter((r[0] for r in rows), np.int64, len(rows))
    try:
        numbers = np.array([r[8:13] if r[7] is not None else (1.0, 1.0, 0.0, 0.0, 1.0) for r in rows],
                           dtype=np.float64)
    except (TypeError, ValueError) as exc:  # only a file edited by hand holds text among the numbers
        raise DatabaseError(f"{path}: damaged envid database (a landmark holds {exc}); {_RESTORE}") from exc
    means = numbers[:, 0:2]
    covs = numbers[:, [2, 3, 3, 4]].reshape(-1, 2, 2)
    # Within the limits also means a valid covariance: symmetric as stored, variances >= a floor > 0.
    flawed = limits.landmark_flaws(means, covs) != 0
    starts = np.flatnonzero(np.r_[True, env_ids[1:] != env_ids[:-1]])
    ends = np.r_[starts[1:], len(rows)]
    out, refused = [], []
    for start, end in zip(starts.tolist(), ends.tolist(), strict=True):
        env_id, name, created, source, robot, metadata, n_landmarks = rows[start][:7]
        if rows[start][7] is None:  # LEFT JOIN of an environment without landmarks (or too many)
            end = start
        if n_landmarks > limits.max_landmarks_per_map:
            refused.append((env_id, name, f"{n_landmarks} landmarks, more than "
                                          f"limits.max_landmarks_per_map ({limits.max_landmarks_per_map})"))
            continue
        ids = tuple(r[7] for r in rows[start:end])
        if flawed[start:end].any():
            refused.append((env_id, name, str(limits.map_problem(ids, means[start:end], covs[start:end]))))
            continue
        meta = {**json.loads(metadata), "env_id": env_id, "created": created, "source": source,
                "robot": robot}
        out.append((env_id, LandmarkMap(ids, means[start:end], covs[start:end], name, meta)))
    return out, refused


def _insert(conn: sqlite3.Connection, landmark_map: LandmarkMap, name: str | None,
            source: str | None, robot: str | None) -> int:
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
    _insert_landmarks(conn, next_id, landmark_map)
    return int(next_id)


def _insert_landmarks(conn: sqlite3.Connection, env_id: int, landmark_map: LandmarkMap) -> None:
    m, c = landmark_map.means_m, landmark_map.covs_m2
    conn.executemany(
        "INSERT INTO landmarks VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
        [(env_id, seq, lid, *m[seq].tolist(), c[seq, 0, 0].item(), c[seq, 0, 1].item(), c[seq, 1, 1].item())
         for seq, lid in enumerate(landmark_map.ids)],
    )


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


def _inspect(path: Path) -> None:
    """Raise DatabaseError unless `path` is a sound envid database; reads only, writes nothing."""
    header, size = _read_header(path)
    _check_sqlite_header(path, header, size)
    wal = Path(f"{path}-wal")
    _check_length(path, header, size, wal)
    conn = _connect(path, _read_only_mode(path))
    try:
        _check_contents(path, conn)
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


def _check_contents(path: Path, conn: sqlite3.Connection) -> None:
    """DatabaseError unless the open SQLite file is envid's, of a schema this envid reads, and sound."""
    try:
        ours = _marked_as_envid(conn)
    except sqlite3.Error as exc:
        raise DatabaseError(f"{path}: not a readable envid database ({exc}); {_NOT_OURS}") from exc
    if not ours:
        raise DatabaseError(f"{path}: an SQLite database of another application, not an envid "
                            f"database; {_NOT_OURS}")
    try:
        _check_schema_version(path, conn)
        problems = [r[0] for r in conn.execute("PRAGMA quick_check").fetchall()]
    except sqlite3.Error as exc:
        raise DatabaseError(f"{path}: damaged envid database ({exc}); {_RESTORE}") from exc
    if problems != ["ok"]:
        raise DatabaseError(f"{path}: damaged envid database ({'; '.join(problems[:3])}); {_RESTORE}")


def _marked_as_envid(conn: sqlite3.Connection) -> bool:
    """Whether the file carries envid's application id and its schema_version table."""
    (app_id,) = conn.execute("PRAGMA application_id").fetchone()
    tables = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
    return app_id == APPLICATION_ID and "schema_version" in tables


def _check_schema_version(path: Path, conn: sqlite3.Connection) -> None:
    """DatabaseError unless schema_version holds one version, and one this envid can read."""
    rows = conn.execute("SELECT version FROM schema_version").fetchall()
    if len(rows) != 1 or not isinstance(rows[0][0], int) or rows[0][0] < 1:
        raise DatabaseError(f"{path}: damaged envid database (schema_version holds {rows!r}); {_RESTORE}")
    if rows[0][0] > SCHEMA_VERSION:
        raise DatabaseError(f"{path}: envid database schema version {rows[0][0]} is newer than this "
                            f"envid supports ({SCHEMA_VERSION}); upgrade envid. {_NOT_OURS}")


def _create(path: Path) -> None:
    """Build an empty database in a temporary file beside `path`, then link it into place."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.creating")
    for stale in (tmp, Path(f"{tmp}-wal"), Path(f"{tmp}-shm")):
        stale.unlink(missing_ok=True)
    try:
        conn = _connect(tmp)
        try:
            conn.execute("BEGIN IMMEDIATE")
            for statement in filter(str.strip, _SCHEMA.split(";")):
                conn.execute(statement)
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
