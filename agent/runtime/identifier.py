"""When the pipeline's identification runs, and when the loop uses its answer.

Identifying a map costs from well under a millisecond (ten stored maps) to a hundred and more
(a hundred thousand), while a tick has 33 ms, and a third of that on a three times slower core.
So the tick does not identify: the pipeline takes a `Snapshot` of what identification reads (the
current map's arrays, a copy of where the camera looked, the stored maps, the parameters, and the
robot time the map stands at) and a worker thread makes the map and identifies it while the loop
goes on ticking. One snapshot is in work at a time; the next is taken once the last one's answer
was used and the identification period (`loop.identify_rate_hz`) has passed since it was taken.
Every answer carries the robot time of the map it answers (`EnvEstimate.map_time_us`, on the
wire `map_time_usec`), so a receiver knows how old it is.

When the answer is used is the `Scheduling`:
- `realtime` (a live run on the wall clock): at the first step that finds it ready. A step never
  waits for it: a slow identification makes the answer late, never the tick.
- `lockstep` (simulated or robot time): at the first step one identification period of LOOP time
  after the snapshot, waiting there for the worker if it is not done yet. When an answer is used
  then depends on the loop's time alone, never on how fast the machine was, so the same bytes give
  the same answers at the same ticks. The period is the pipeline's own cadence: the worker has all
  of it, the answer is one period old, and identifications come as often as before.
- `inline`: identified inside the step that took the snapshot and used at once (offline tools, and
  tests of the pipeline on its own).

Why a worker thread, not an identification spread over ticks (a few stored maps per tick) nor a
process: identification decides over all stored maps together (its screen prunes against the best
maps so far, the posterior needs every candidate), so cutting it into per-tick pieces would mean a
second implementation of it; a process would need its own copy of the stored maps (40 MB at
100 000 maps), sent again after every learn. A thread reads the snapshot's arrays in place, and
numpy releases the interpreter lock in its passes over large arrays; the loop thread's wait for
the lock is bounded by the interpreter's switch interval.
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, replace
from typing import Literal

from agent.method.identify import IdentifyParams, MapIndex, identify
from agent.method.stochastic_map import LandmarkExport
from agent.method.views import CameraViews
from agent.models.landmark_map import LandmarkMap
from agent.types import EnvEstimate

Scheduling = Literal["inline", "lockstep", "realtime"]
#: identify(current, index, params, views), as agent.method.identify has it (tests inject others).
IdentifyFunction = Callable[[LandmarkMap, MapIndex, IdentifyParams, CameraViews | None], EnvEstimate]


@dataclass(frozen=True)
class Snapshot:
    """What one identification reads, frozen at one step. landmarks: the current map's arrays as
    copied out of the filter, made a LandmarkMap (eigen-decompositions, checks) by whoever
    identifies, off the loop's thread; views: a copy, so that the loop's own goes on changing;
    map_time_us: the robot time (µs) the map stands at, None before any odometry."""

    landmarks: LandmarkExport
    views: CameraViews | None
    index: MapIndex
    params: IdentifyParams
    map_time_us: int | None

    @classmethod
    def of(cls, landmarks: LandmarkExport, views: CameraViews | None, index: MapIndex, params: IdentifyParams,
           map_time_us: int | None) -> Snapshot:
        return cls(landmarks, views.snapshot() if views is not None else None, index, params, map_time_us)


class Identifier:
    """Identifies one snapshot at a time and hands its answer out when the scheduling says (module
    docstring). identify_fn: the identification to run (agent.method.identify.identify).

    worker_thread: identify on the worker thread (the default of `realtime` and `lockstep`), or
    in the step that submits (`inline` always). A lockstep run on simulated time that nothing
    else waits for (an evaluation's visit) is better off without one: its answers are the same
    by construction (used one period of loop time after the snapshot either way), and handing
    every snapshot to another thread and back, on another core, costs a visit a third of its time."""

    def __init__(self, scheduling: Scheduling = "inline", identify_fn: IdentifyFunction = identify,
                 worker_thread: bool = True):
        self.scheduling = scheduling
        self.identify_fn = identify_fn
        self._worker = (ThreadPoolExecutor(1, thread_name_prefix="envid-identify")
                        if scheduling != "inline" and worker_thread else None)
        self._job: tuple[Future[EnvEstimate], float] | None = None  # the answer, and the loop time (µs) due

    @property
    def busy(self) -> bool:
        """A snapshot is in work, or its answer not yet taken."""
        return self._job is not None

    def submit(self, snapshot: Snapshot, due_us: float) -> None:
        """Identify `snapshot`; `lockstep` hands the answer out at the first `take` at or after
        `due_us` (loop time). One snapshot at a time: `take` or `drop` the last one first."""
        if self._job is not None:
            raise RuntimeError("an identification is still in work")
        if self._worker is not None:
            self._job = (self._worker.submit(self.answer, snapshot), due_us)
            return
        future: Future[EnvEstimate] = Future()
        try:
            future.set_result(self.answer(snapshot))
        except Exception as exc:  # handed out by take(), as the worker's would be
            future.set_exception(exc)
        self._job = (future, due_us)

    def answer(self, snapshot: Snapshot) -> EnvEstimate:
        """The identification of `snapshot`, stamped with its map time."""
        current = snapshot.landmarks.landmark_map()
        estimate = self.identify_fn(current, snapshot.index, snapshot.params, snapshot.views)
        return replace(estimate, map_time_us=snapshot.map_time_us)

    def take(self, now_us: int) -> EnvEstimate | None:
        """The answer to use at loop time `now_us`, or None (none in work, or not due yet). Raises
        what the identification raised; the snapshot is gone either way."""
        if self._job is None:
            return None
        future, due_us = self._job
        if (self.scheduling == "realtime" and not future.done()) or (
                self.scheduling == "lockstep" and now_us < due_us):
            return None
        self._job = None
        return future.result()

    def drop(self) -> None:
        """Forget the snapshot in work: the map or the stored maps it was taken of were replaced.
        (Its identification still runs to its end on the worker, its answer never used: every
        snapshot submitted is identified, however fast the worker was, so what a simulated run
        counts of them is the same on any machine.)"""
        self._job = None

    def close(self) -> None:
        """Stop the worker once the identification in work, if any, has finished."""
        if self._worker is not None:
            self._worker.shutdown(wait=True)
