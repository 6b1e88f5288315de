"""Jobs through an executor (agent/commands/executors.py), their results in the order of the
jobs, with progress on stderr and, given a journal (agent/commands/journal.py), each result
streamed to it as it arrives and taken from it instead of run again (shared by eval and calibrate)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

from agent.commands.executors import Executor, JobFunction
from agent.commands.journal import Journal
from agent.commands.progress import Progress
from agent.errors import EnvidError

_Job = TypeVar("_Job")
_Result = TypeVar("_Result")


@dataclass(frozen=True)
class JobCodec(Generic[_Job, _Result]):
    """How one kind of job's results go to a journal: the job's key there (unique within the
    journal: it names the part of the command too), and the result as plain JSON data and back."""

    key: Callable[[_Job], str]
    encode: Callable[[_Result], Any]
    decode: Callable[[Any], _Result]


@dataclass
class JobRunner:
    """Runs a command's jobs on `executor`, journalling those given a codec in `journal`."""

    executor: Executor
    journal: Journal | None = None

    def map(self, fn: JobFunction, jobs: list[Any], context: Any, what: str,
            units: Callable[[Any], int] | None = None, codec: JobCodec | None = None) -> list[Any]:
        """fn(job, context) over jobs; results in the order of `jobs`, whichever finished first.

        what: the progress line's name; units: how many of the things progress counts (visits)
        a job holds (default one); codec: the journal's results of these jobs are decoded from it
        instead of run, the others recorded as they finish."""
        count = units or (lambda job: 1)
        progress = Progress(what, sum(map(count, jobs)))
        journal = self.journal if codec is not None else None
        results: dict[int, Any] = {}  # by the job's index
        if journal is not None and codec is not None:
            for i, job in enumerate(jobs):
                stored = journal.result(codec.key(job))
                if stored is not None:  # no job's result is null
                    results[i] = _decoded(codec, stored, journal, codec.key(job))
            progress.resumed(sum(count(jobs[i]) for i in results))
        todo = [i for i in range(len(jobs)) if i not in results]
        for k, result in self.executor.run(fn, [jobs[i] for i in todo], context):
            i = todo[k]
            if journal is not None and codec is not None:
                journal.record(codec.key(jobs[i]), codec.encode(result))
            results[i] = result
            progress.advance(count(jobs[i]))
        return [results[i] for i in range(len(jobs))]


def _decoded(codec: JobCodec, stored: Any, journal: Journal, key: str) -> Any:
    """codec.decode(stored), or EnvidError naming the file and the job where a line holds what no
    run of this envid wrote (a decoder's own errors differ: a missing key, a bad map, ...)."""
    try:
        return codec.decode(stored)
    except Exception as exc:
        raise EnvidError(f"{journal.path}: the result of job {key} is not one this run can use ({exc}); "
                         "not resumed (remove the file to start again)") from exc
