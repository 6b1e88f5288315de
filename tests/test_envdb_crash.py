"""Crash safety: SIGKILL a process that is writing the database, at random moments, many times.

After every kill the file must pass `PRAGMA integrity_check`, open as an envid database, and
hold exactly the changes whose calls returned (plus, possibly, the one in flight), each with its
full landmark set: no map is lost, none is partial.
"""

from __future__ import annotations

import shutil
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from agent.models.landmark_map import LandmarkMap
from agent.runtime.envdb import EnvDatabase
from tests import envdb_files
from tests.envdb_crash_writer import writer_map

REPO = Path(__file__).resolve().parent.parent


class Model:
    """What the database must hold: env_id -> (name, tag of the map its landmarks came from)."""

    def __init__(self) -> None:
        self.envs: dict[int, tuple[str, str]] = {}

    def apply(self, op: list[str], result: list[str]) -> None:
        if op[0] == "store":
            self.envs[int(result[0])] = (op[1], op[1])
        elif op[0] == "replace":
            self.envs[int(op[1])] = (self.envs[int(op[1])][0], op[2])
        else:
            del self.envs[int(op[1])]

    def settle_in_flight(self, op: list[str] | None, stored: dict[int, LandmarkMap]) -> None:
        """The change that was running at the kill either happened completely or not at all."""
        if op is None:
            return
        if op[0] == "store":
            new = [env_id for env_id, m in stored.items() if m.name == op[1] and env_id not in self.envs]
            if new:
                self.envs[new[0]] = (op[1], op[1])
        elif op[0] == "replace" and same_landmarks(stored[int(op[1])], writer_map(op[2])):
            self.envs[int(op[1])] = (self.envs[int(op[1])][0], op[2])
        elif op[0] == "delete" and int(op[1]) not in stored:
            del self.envs[int(op[1])]


def same_landmarks(a: LandmarkMap, b: LandmarkMap) -> bool:
    return a.ids == b.ids and np.array_equal(a.means_m, b.means_m) and np.array_equal(a.covs_m2, b.covs_m2)


def kill_writer_once(path: Path, seed: int, delay_s: float) -> tuple[list[tuple[list[str], list[str]]],
                                                                    list[str] | None]:
    """Start a writer, SIGKILL it `delay_s` after it is ready; (returned changes, change in flight)."""
    child = subprocess.Popen([sys.executable, "-m", "tests.envdb_crash_writer", str(path), str(seed)],
                             cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    ready = child.stdout.readline()
    time.sleep(delay_s)
    child.kill()  # SIGKILL
    # Read through the same buffered pipes as readline did (communicate() would skip their buffers);
    # the child is dead, so both reach their end without waiting on each other.
    out, err = child.stdout.read(), child.stderr.read()
    child.wait()
    child.stdout.close()
    child.stderr.close()
    assert ready == "ready\n" and child.returncode == -9, (ready, child.returncode, err)
    done: list[tuple[list[str], list[str]]] = []
    in_flight = None
    for line in out.splitlines():
        words = line.split()
        if words[0] == "try":
            in_flight = words[1:]
        else:
            done.append((in_flight, words[1:]))
            in_flight = None
    return done, in_flight


def check_after_kill(path: Path, model: Model, done, in_flight) -> None:
    conn = sqlite3.connect(path)
    assert conn.execute("PRAGMA integrity_check").fetchall() == [("ok",)]
    conn.close()
    for op, result in done:
        model.apply(op, result)
    with EnvDatabase(path, create=False) as db:
        stored = dict(db.maps())
    model.settle_in_flight(in_flight, stored)
    assert sorted(stored) == sorted(model.envs)
    for env_id, (name, tag) in model.envs.items():
        assert stored[env_id].name == name
        assert same_landmarks(stored[env_id], writer_map(tag)), (env_id, tag)


def run_kills(path: Path, rounds: int, seed: int) -> int:
    rng = np.random.default_rng(seed)
    EnvDatabase(path).close()
    model = Model()
    returned = 0
    for round_index in range(rounds):
        # Mostly 20-150 ms of writing, sometimes a kill within the first few changes.
        delay_s = rng.uniform(0.0, 0.005) if rng.random() < 0.2 else rng.uniform(0.02, 0.15)
        done, in_flight = kill_writer_once(path, seed * 100_000 + round_index, delay_s)
        check_after_kill(path, model, done, in_flight)
        returned += len(done)
    return returned


def test_sigkill_while_writing_loses_nothing_that_returned(tmp_path) -> None:
    returned = run_kills(tmp_path / "crash.db", rounds=50, seed=1)
    assert returned > 50  # the writers really did change the database between kills


@pytest.mark.slow
def test_sigkill_while_writing_a_thousand_times(tmp_path) -> None:
    assert run_kills(tmp_path / "crash.db", rounds=1000, seed=2) > 1000


_MIGRATOR = ("import sys; from agent.runtime.envdb import EnvDatabase; print('ready', flush=True); "
             "EnvDatabase(sys.argv[1]).close()")


def test_sigkill_while_migrating_schema_1_loses_nothing(tmp_path) -> None:
    """Schema 1 → 2 is one transaction: killed at any moment, the file holds every map, migrated or not."""
    rng = np.random.default_rng(7)
    entries = [(env_id, writer_map(f"old-{env_id}").with_name(f"old-{env_id}", created="2020-01-01", source="s",
                                                               robot="aibo"))
               for env_id in range(1, 3001)]
    original = tmp_path / "original.db"
    envdb_files.write_schema_1(original, entries)
    for round_index in range(6):
        path = tmp_path / f"migrating-{round_index}.db"
        shutil.copyfile(original, path)
        child = subprocess.Popen([sys.executable, "-c", _MIGRATOR, str(path)], cwd=REPO, stdout=subprocess.PIPE,
                                 stderr=subprocess.PIPE, text=True)
        assert child.stdout.readline() == "ready\n"
        time.sleep(rng.uniform(0.0, 0.3))
        child.kill()
        child.communicate()
        conn = sqlite3.connect(path)
        assert conn.execute("PRAGMA integrity_check").fetchall() == [("ok",)]
        conn.close()
        with EnvDatabase(path, create=False) as db:
            stored = db.maps()
        assert [env_id for env_id, _ in stored] == [env_id for env_id, _ in entries]
        for (_, want), (_, got) in zip(entries, stored, strict=True):
            assert got.name == want.name and same_landmarks(got, want)
