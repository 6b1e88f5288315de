"""The writing process of the crash test: changes an environment database until it is killed.

Run as `python -m tests.envdb_crash_writer DB SEED`. It prints `ready` once the database is
open, then for every change `try store TAG`, `try replace ENV_ID TAG` or `try delete ENV_ID`
before the call and `done` (`done ENV_ID` for a store) after the call returned, flushing each
line, so the parent knows which changes returned and which one was in flight when it was killed.
"""

from __future__ import annotations

import sys
import zlib

import numpy as np

from agent.models.landmark_map import LandmarkMap
from agent.runtime.envdb import EnvDatabase

LANDMARK_IDS = tuple(a + b + c for a in "RGBY" for b in "RGBY" for c in "MC")
MAX_LIVE = 40  # keep the database small so that checking it after every kill stays cheap


def writer_map(tag: str) -> LandmarkMap:
    """The map a change tagged `tag` writes: 1-16 landmarks, deterministic in the tag."""
    rng = np.random.default_rng(zlib.crc32(tag.encode()))
    n = int(rng.integers(1, 17))
    ids = tuple(rng.choice(LANDMARK_IDS, n, replace=False).tolist())
    a = rng.normal(0, 0.1, (n, 2, 2))
    covs = a @ a.transpose(0, 2, 1) + np.eye(2) * 1e-4
    return LandmarkMap(ids, rng.uniform(-5, 5, (n, 2)), covs, tag)


def run(path: str, seed: int) -> None:
    rng = np.random.default_rng(seed)

    def say(line: str) -> None:
        print(line, flush=True)

    with EnvDatabase(path, create=False) as db:
        live = [r.env_id for r in db.records()]
        say("ready")
        for k in range(10**9):
            tag = f"{seed}-{k}"
            u = rng.random()
            if live and (u < 0.15 or (len(live) > MAX_LIVE and u < 0.6)):
                victim = live.pop(int(rng.integers(len(live))))
                say(f"try delete {victim}")
                db.delete(victim)
                say("done")
            elif live and u < 0.3:
                target = live[int(rng.integers(len(live)))]
                say(f"try replace {target} {tag}")
                db.replace(target, writer_map(tag))
                say("done")
            else:
                say(f"try store {tag}")
                live.append(db.store(writer_map(tag), name=tag))
                say(f"done {live[-1]}")


if __name__ == "__main__":
    run(sys.argv[1], int(sys.argv[2]))
