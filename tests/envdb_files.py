"""Environment database files made behind the database's back: schemas 1 and 2 as earlier envids
wrote them, and stored numbers changed by hand (an older envid without limits, a hand edit)."""

from __future__ import annotations

import json
import sqlite3
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from agent.models.landmark_map import LandmarkMap
from agent.runtime.envdb import APPLICATION_ID

SCHEMA_1 = """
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
# Schema 2: the environments table of schema 1, landmarks packed one row per map (no classes, no facings).
# A frozen copy, like SCHEMA_1: the tables as that envid made them, not as envdb.py makes them now.
SCHEMA_2 = SCHEMA_1.split("CREATE TABLE landmarks")[0] + """
CREATE TABLE landmark_ids (
    code INTEGER PRIMARY KEY,
    landmark_id TEXT NOT NULL UNIQUE
);
CREATE TABLE landmark_sets (
    env_id INTEGER PRIMARY KEY REFERENCES environments(id) ON DELETE CASCADE,
    n_landmarks INTEGER NOT NULL,
    codes BLOB NOT NULL,
    numbers BLOB NOT NULL
);
"""
NUMBER_COLUMNS = ("mean_x_m", "mean_y_m", "cov_xx_m2", "cov_xy_m2", "cov_yy_m2")


def write_schema_1(path: Path, entries: Sequence[tuple[int, LandmarkMap]], deleted_after: int = 0,
                   operating_point: dict | None = None) -> None:
    """A schema-1 database holding `entries` (env_id, map) with metadata `created`, `source` and
    `robot`; ids up to `deleted_after` were handed out (their maps since removed)."""
    _write_old_schema(path, 1, entries, deleted_after, operating_point)


def write_schema_2(path: Path, entries: Sequence[tuple[int, LandmarkMap]], deleted_after: int = 0,
                   operating_point: dict | None = None) -> None:
    """A schema-2 database holding `entries`, as write_schema_1."""
    _write_old_schema(path, 2, entries, deleted_after, operating_point)


def _write_old_schema(path: Path, version: int, entries: Sequence[tuple[int, LandmarkMap]], deleted_after: int,
                      operating_point: dict | None) -> None:
    conn = sqlite3.connect(path, isolation_level=None)
    conn.execute("PRAGMA journal_mode = WAL")
    conn.execute("BEGIN")
    for statement in filter(str.strip, {1: SCHEMA_1, 2: SCHEMA_2}[version].split(";")):
        conn.execute(statement)
    conn.execute("INSERT INTO schema_version VALUES (?)", (version,))
    conn.execute("INSERT INTO db_state VALUES (?)", (len(entries) + 7,))
    conn.execute(f"PRAGMA application_id = {APPLICATION_ID}")
    codes: dict[str, int] = {}
    for revision, (env_id, m) in enumerate(entries, start=1):
        meta = {k: v for k, v in m.metadata.items() if k not in ("env_id", "created", "source", "robot")}
        conn.execute("INSERT INTO environments VALUES (?, ?, ?, ?, ?, ?, ?)",
                     (env_id, m.name, m.metadata["created"], m.metadata["source"], m.metadata["robot"],
                      json.dumps(meta), revision))
        c = m.covs_m2
        if version == 1:
            conn.executemany("INSERT INTO landmarks VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                             [(env_id, seq, lid, *m.means_m[seq].tolist(), c[seq, 0, 0].item(), c[seq, 0, 1].item(),
                               c[seq, 1, 1].item()) for seq, lid in enumerate(m.ids)])
            continue
        for lid in m.ids:
            if lid not in codes:
                codes[lid] = len(codes) + 1
                conn.execute("INSERT INTO landmark_ids VALUES (?, ?)", (codes[lid], lid))
        numbers = np.column_stack([m.means_m, c[:, 0, 0], c[:, 0, 1], c[:, 1, 1]]).reshape(-1, 5)
        conn.execute("INSERT INTO landmark_sets VALUES (?, ?, ?, ?)",
                     (env_id, len(m), np.array([codes[lid] for lid in m.ids], "<i8").tobytes(),
                      numbers.astype("<f8").tobytes()))
    if deleted_after:
        conn.execute("UPDATE sqlite_sequence SET seq = ? WHERE name = 'environments'", (deleted_after,))
    if operating_point is not None:
        conn.execute("CREATE TABLE calibration (id INTEGER PRIMARY KEY CHECK (id = 1), value TEXT NOT NULL)")
        conn.execute("INSERT INTO calibration VALUES (1, ?)", (json.dumps(operating_point),))
    conn.execute("COMMIT")
    conn.close()


def poison(path: Path, env_id: int, landmark: int = 0, **values: float) -> None:
    """Write numbers (named as NUMBER_COLUMNS) into one stored landmark of a schema-2 database."""
    conn = sqlite3.connect(path)
    (blob,) = conn.execute("SELECT numbers FROM landmark_sets WHERE env_id = ?", (env_id,)).fetchone()
    numbers = np.frombuffer(blob, "<f8").reshape(-1, len(NUMBER_COLUMNS)).copy()
    for column, value in values.items():
        numbers[landmark, NUMBER_COLUMNS.index(column)] = value
    conn.execute("UPDATE landmark_sets SET numbers = ? WHERE env_id = ?", (numbers.astype("<f8").tobytes(), env_id))
    conn.commit()
    conn.close()
