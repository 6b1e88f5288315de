"""Where the jobs of `envid eval` and `envid calibrate` run: in this process, in local processes
(`--jobs N`) or on a Ray cluster (`--ray [ADDRESS]`), behind one interface.

An executor runs fn(job, context) for every job and hands back (index, result) pairs as the jobs
finish, in any order; agent.commands.parallel puts them back in the order of the jobs, so what a
command reports never depends on which executor ran it or on which job finished first. The
context (worlds, stored maps, the agent's configuration) goes to each worker once, not with
every job.

Each executor also keeps the books of its last run (`Accounts`): how long its workers were busy
with the jobs themselves, so that what it costs beyond them — sending jobs and results, starting
workers — is a number (`overhead_ms_per_job`), not a guess.

Ray is an optional extra (`pip install '.[cluster]'`): it is imported only when `--ray` is given.
Without an address a local Ray instance is started for the run, with one worker per core, and
stopped after it; with one (`HOST:PORT`, as `ray start --head` prints) the run joins that
cluster, whose workers need envid installed in the same version.
"""

from __future__ import annotations

import argparse
import hashlib
import itertools
import logging
import os
import socket
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from agent.errors import EnvidError

JobFunction = Callable[[Any, Any], Any]

#: The one line `--ray` prints, exit 2, where Ray is not installed.
RAY_MISSING = "--ray needs Ray, an optional extra: pip install 'envid[cluster]' (or '.[cluster]' in a checkout)"


@dataclass
class Accounts:
    """The books of one run: the workers it had, the jobs run, the wall time from the first job
    sent to the last result back, and per worker the wall seconds its jobs took (measured around
    fn, in the worker), and their CPU seconds in all (of the worker's process)."""

    workers: int = 1
    jobs: int = 0
    wall_s: float = 0.0
    busy_s: dict[str, float] = field(default_factory=dict)
    cpu_s: float = 0.0

    def overhead_ms_per_job(self) -> float | None:
        """Wall time the executor's workers were not running a job, per job, ms: the cost of
        sending jobs and results and of starting workers, plus the idle tail where fewer jobs
        are left than workers."""
        if self.jobs == 0:
            return None
        return 1000.0 * max(self.workers * self.wall_s - sum(self.busy_s.values()), 0.0) / self.jobs


class Executor(Protocol):
    """Runs jobs (module docstring)."""

    kind: str
    workers: int
    accounts: Accounts
    #: Seconds spent starting or joining the workers, outside the books (0 but for Ray).
    start_s: float

    def run(self, fn: JobFunction, jobs: Sequence[Any], context: Any) -> Iterator[tuple[int, Any]]:
        """(index, fn(jobs[index], context)) for every job, as the jobs finish."""
        ...

    def close(self) -> None:
        """Release the workers (a local Ray instance is stopped)."""
        ...


#: What a worker sends back for a job: its result, the worker's name, the job's wall and CPU seconds.
Timed = tuple[Any, str, float, float]


def timed_call(fn: JobFunction, job: Any, context: Any) -> Timed:
    """fn(job, context), timed where it runs (`Timed`): what a worker runs."""
    wall, cpu = time.perf_counter(), time.process_time()
    result = fn(job, context)
    return result, f"{os.uname().nodename}:{os.getpid()}", time.perf_counter() - wall, time.process_time() - cpu


class InProcess:
    """Every job in this process, one after the other (the default of `envid calibrate`)."""

    kind, workers, start_s = "in-process", 1, 0.0

    def __init__(self) -> None:
        self.accounts = Accounts()

    def run(self, fn: JobFunction, jobs: Sequence[Any], context: Any) -> Iterator[tuple[int, Any]]:
        books = self.accounts = Accounts()
        started = time.perf_counter()
        for i, job in enumerate(jobs):
            result, *timing = timed_call(fn, job, context)
            _book(books, timing, started)
            yield i, result

    def close(self) -> None:
        pass


# The job function and context of this worker process, set once when the pool starts it.
_WORKER_TASK: tuple[JobFunction, Any] | None = None


def _start_worker(fn: JobFunction, context: Any) -> None:
    global _WORKER_TASK
    logging.disable(logging.WARNING)  # the commands' own warnings are the parent's to print
    _WORKER_TASK = (fn, context)


def _run_in_worker(job: Any) -> Timed:
    assert _WORKER_TASK is not None, "the pool starts every worker with its task"
    return timed_call(_WORKER_TASK[0], job, _WORKER_TASK[1])


class LocalProcesses:
    """The jobs over `workers` processes of this machine (`--jobs N`); a pool per run."""

    kind, start_s = "processes", 0.0

    def __init__(self, workers: int):
        if workers < 1:
            raise EnvidError(f"--jobs must be at least 1, got {workers}")
        self.workers = workers
        self.accounts = Accounts()

    def run(self, fn: JobFunction, jobs: Sequence[Any], context: Any) -> Iterator[tuple[int, Any]]:
        books = self.accounts = Accounts(min(self.workers, len(jobs)))
        if not jobs:
            return
        started = time.perf_counter()
        with ProcessPoolExecutor(books.workers, initializer=_start_worker,
                                 initargs=(fn, context)) as pool:
            # As many jobs in flight as workers, and one more each, so that no worker waits for
            # the parent between jobs; not all at once, so that stopping the command stops them.
            queue = iter(enumerate(jobs))
            pending: dict[Future[Timed], int] = {}

            def submit(n: int) -> None:
                for i, job in itertools.islice(queue, n):
                    pending[pool.submit(_run_in_worker, job)] = i

            submit(2 * self.workers)
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for future in done:
                    i = pending.pop(future)
                    result, *timing = future.result()
                    _book(books, timing, started)
                    yield i, result
                submit(len(done))

    def close(self) -> None:
        pass


def code_digest() -> str:
    """SHA-256 of this envid's code and configuration files (the packages agent, drivers and
    firmware_proto, and the config folder), path and bytes: whether two machines run the same
    envid. Read once per process."""
    global _CODE_DIGEST
    if _CODE_DIGEST is None:
        import agent
        import drivers
        import firmware_proto
        from agent.config_files import CONFIG_DIR

        digest = hashlib.sha256()
        roots = [(m.__name__, Path(next(iter(m.__path__)))) for m in (agent, drivers, firmware_proto)]
        # The configs by one name wherever they lie (a checkout's configs/, an install's agent/configs/).
        for name, root in [*roots, ("configs", CONFIG_DIR)]:
            for path in sorted(p for p in root.rglob("*") if p.is_file() and "__pycache__" not in p.parts
                               and (name == "configs" or not p.is_relative_to(CONFIG_DIR))):
                digest.update(f"{name}/{path.relative_to(root).as_posix()}\0".encode())
                digest.update(path.read_bytes())
        _CODE_DIGEST = digest.hexdigest()
    return _CODE_DIGEST


_CODE_DIGEST: str | None = None


class _RayWorker:
    """One worker of a Ray run (a Ray actor: a process of its own on some node of the cluster),
    holding the run's job function and context, sent to it once per run."""

    def __init__(self) -> None:
        logging.disable(logging.WARNING)
        self._task: tuple[JobFunction, Any] | None = None

    def identity(self) -> tuple[str, str]:
        """(the worker's node, the digest of the envid it runs)."""
        return os.uname().nodename, code_digest()

    def take(self, fn: JobFunction, context: Any) -> None:
        self._task = (fn, context)

    def run(self, job: Any) -> Timed:
        assert self._task is not None, "a run gives every worker its task first"
        return timed_call(self._task[0], job, self._task[1])


class RayCluster:
    """The jobs on a Ray cluster at `address`, or on a local Ray instance started here (address
    None), stopped by `close` if started here: one worker (actor) per CPU of the cluster, each
    given the run's function and context once, then its jobs one after the other."""

    kind = "ray"

    def __init__(self, address: str | None):
        try:
            import ray
        except ImportError as exc:
            raise EnvidError(RAY_MISSING) from exc
        self._ray = ray
        started = time.perf_counter()
        if address:
            _check_reachable(address)
        try:
            if address:
                ray.init(address=address, log_to_driver=False, configure_logging=False)
            else:  # the object store holds a context and results: far less than Ray's default share of memory
                ray.init(num_cpus=os.cpu_count() or 1, include_dashboard=False, log_to_driver=False,
                         configure_logging=False, object_store_memory=256 * 2**20)
        except ConnectionError as exc:
            raise EnvidError(f"--ray {address}: no Ray cluster there ({exc})") from exc
        self.workers = max(int(ray.cluster_resources().get("CPU", 1)), 1)
        self._actors: list[Any] = [ray.remote(_RayWorker).options(num_cpus=1).remote() for _ in range(self.workers)]
        # A node with another envid would give other answers, silently: refused before any job.
        for node, digest in ray.get([actor.identity.remote() for actor in self._actors]):
            if digest != code_digest():
                self.close()
                raise EnvidError(f"--ray {address or '(local)'}: a worker on {node} runs other envid code or "
                                 "configs than this machine; install the same envid on every node")
        #: Seconds to start or join the cluster and its workers, and to hand them each run's task.
        self.start_s = time.perf_counter() - started
        self.accounts = Accounts()

    def run(self, fn: JobFunction, jobs: Sequence[Any], context: Any) -> Iterator[tuple[int, Any]]:
        ray = self._ray
        books = self.accounts = Accounts(min(self.workers, len(jobs)))
        if not jobs:
            return
        handed = time.perf_counter()
        fn_ref, context_ref = ray.put(fn), ray.put(context)
        ray.get([actor.take.remote(fn_ref, context_ref) for actor in self._actors])
        self.start_s += time.perf_counter() - handed
        started = time.perf_counter()
        queue = iter(enumerate(jobs))
        pending: dict[Any, tuple[int, Any]] = {}  # in flight: (job index, its worker)

        def submit(actor: Any, n: int) -> None:
            for i, job in itertools.islice(queue, n):
                pending[actor.run.remote(job)] = (i, actor)

        # Two jobs queued at each worker, so that none waits for this process between jobs.
        for actor in self._actors:
            submit(actor, 2)
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                i, actor = pending.pop(ref)
                result, *timing = ray.get(ref)
                _book(books, timing, started)
                yield i, result
                submit(actor, 1)

    def close(self) -> None:
        self._ray.shutdown()


#: How long a cluster's head may take to accept a connection before `--ray ADDRESS` gives up, s.
CONNECT_TIMEOUT_S = 10.0


def _check_reachable(address: str) -> None:
    """EnvidError unless a HOST:PORT address accepts a connection within CONNECT_TIMEOUT_S (Ray
    itself retries an address where nothing listens for minutes); other forms (`auto`, `ray://`)
    are Ray's to resolve."""
    host, colon, port = address.rpartition(":")
    if not colon or not port.isdigit() or "/" in host:
        return
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=CONNECT_TIMEOUT_S).close()
    except OSError as exc:
        raise EnvidError(f"--ray {address}: no Ray cluster answers there ({exc.strerror or exc}); start one "
                         "with `ray start --head` and give the address it prints") from exc


def _book(books: Accounts, timing: list[Any], started: float) -> None:
    """One job more in the books: timing is (worker, wall s, CPU s) of `Timed`."""
    worker, wall_s, cpu_s = timing
    books.jobs += 1
    books.busy_s[worker] = books.busy_s.get(worker, 0.0) + wall_s
    books.cpu_s += cpu_s
    books.wall_s = time.perf_counter() - started


def add_executor_arguments(parser: argparse.ArgumentParser, default_jobs: int) -> None:
    """`--jobs N` and `--ray [ADDRESS]` on a command's parser."""
    parser.add_argument("--jobs", type=int, default=default_jobs, metavar="N",
                        help=f"local worker processes (default {default_jobs}; 1: in this process)")
    parser.add_argument("--ray", nargs="?", const="", default=None, metavar="ADDRESS",
                        help="run the jobs on the Ray cluster at ADDRESS (HOST:PORT), or on a local Ray "
                             "instance started for the run if no address is given, one worker per core "
                             "(instead of --jobs; pip install '.[cluster]')")


def executor_from_args(args: argparse.Namespace) -> Executor:
    """The executor `--jobs` and `--ray` ask for; EnvidError for a bad count or a missing Ray."""
    if args.ray is not None:
        return RayCluster(args.ray or None)
    return InProcess() if args.jobs == 1 else LocalProcesses(args.jobs)
