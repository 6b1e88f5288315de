"""Jobs over local processes, in order, with progress on stderr (shared by eval and calibrate).

Progress is a bar redrawn in place on a terminal and plain lines (one per tenth of the jobs)
otherwise, so logs and CI output stay readable.
"""

from __future__ import annotations

import logging
import sys
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from typing import Any, TextIO, TypeVar

_Job = TypeVar("_Job")
_Result = TypeVar("_Result")


def map_jobs(fn: Callable[[_Job, Any], _Result], jobs: list[_Job], context: Any, n_jobs: int, what: str
             ) -> list[_Result]:
    """fn(job, context) over jobs in `n_jobs` processes; results in the order of `jobs`."""
    progress = Progress(what, len(jobs))
    out: list[_Result] = []
    if n_jobs <= 1:
        for job in jobs:
            out.append(fn(job, context))
            progress.advance()
        return out
    with ProcessPoolExecutor(n_jobs, initializer=_quiet) as pool:
        for result in pool.map(fn, jobs, [context] * len(jobs), chunksize=1):
            out.append(result)
            progress.advance()
    return out


class Progress:
    """`what: [####......] done/total` on a terminal; `what: done/total` lines otherwise."""

    def __init__(self, what: str, total: int, stream: TextIO | None = None, width: int = 30):
        self.what, self.total, self.width = what, total, width
        self.stream = stream or sys.stderr
        self.done = 0
        self._tty = self.stream.isatty()
        self._next_line = 0

    def advance(self, n: int = 1) -> None:
        self.done += n
        if self._tty:
            filled = self.width * self.done // max(self.total, 1)
            end = "\n" if self.done >= self.total else ""
            print(f"\r{self.what}: [{'#' * filled}{'.' * (self.width - filled)}] {self.done}/{self.total}",
                  end=end, file=self.stream, flush=True)
        elif self.done >= self._next_line or self.done >= self.total:
            print(f"{self.what}: {self.done}/{self.total}", file=self.stream, flush=True)
            self._next_line = self.done + max(1, self.total // 10)


def _quiet() -> None:
    logging.disable(logging.WARNING)
