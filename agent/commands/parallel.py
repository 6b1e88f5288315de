"""Jobs over local processes, in order, with progress on stderr (shared by eval and calibrate;
agent/commands/progress.py draws it)."""

from __future__ import annotations

import logging
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from typing import Any, TypeVar

from agent.commands.progress import Progress

_Job = TypeVar("_Job")
_Result = TypeVar("_Result")


def map_jobs(fn: Callable[[_Job, Any], _Result], jobs: list[_Job], context: Any, n_jobs: int, what: str,
             units: Callable[[_Job], int] | None = None) -> list[_Result]:
    """fn(job, context) over jobs in `n_jobs` processes; results in the order of `jobs`.

    units: how many of the things progress counts (visits) a job holds; default one."""
    count = units or (lambda job: 1)
    progress = Progress(what, sum(map(count, jobs)))
    out: list[_Result] = []
    if n_jobs <= 1:
        for job in jobs:
            out.append(fn(job, context))
            progress.advance(count(job))
        return out
    with ProcessPoolExecutor(n_jobs, initializer=_quiet) as pool:
        for job, result in zip(jobs, pool.map(fn, jobs, [context] * len(jobs), chunksize=1), strict=True):
            out.append(result)
            progress.advance(count(job))
    return out


def _quiet() -> None:
    logging.disable(logging.WARNING)
