"""The agent's fixed-rate loop: drain the link, run the pipeline, publish, learn, serve the console.

It depends only on the small interfaces of agent.ports (link, frame source, clock) and on the
environment database; the `envid run` command builds the real drivers and hands them in, tests
hand in the emulator or fakes. Time comes from the injected clock; a separate `stopwatch`
(seconds, monotonic) measures how long each tick's work took, for the deadline accounting.
Identification runs off the tick (agent/runtime/identifier.py): `lockstep` by default, so that a
loop on simulated or robot time answers the same at the same ticks however busy the machine is;
a live run on the wall clock passes a `realtime` identifier, whose answers never hold a tick up.
While the loop runs, the objects alive when it started are out of the garbage collector's reach
(`start_up_heap_frozen`): the loop itself allocates little.
"""

from __future__ import annotations

import contextlib
import gc
import logging
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from typing import Literal

import cv2
import numpy as np

import firmware_proto
from agent import __version__
from agent.errors import DatabaseError, EnvidError
from agent.method.identify import MapIndex, estimate_as_dict
from agent.method.vision import LandmarkDetector
from agent.models.robot_profile import RobotProfile
from agent.ports import Clock, FrameSource, RobotLink
from agent.runtime.envdb import EnvDatabase
from agent.runtime.identifier import Identifier
from agent.runtime.json_text import versioned
from agent.runtime.operating_point import Calibration, with_operating_point
from agent.runtime.pipeline import Pipeline, StepResult
from agent.runtime.settings import AgentConfig
from agent.types import EnvEstimate

# STATUSTEXT severities the loop uses, by their MAV_SEVERITY names.
Severity = Literal["WARNING", "NOTICE", "INFO"]

_DURATION_WINDOW = 8192
# What the STATUSTEXT says about a new map session, by the pipeline's reason.
_SESSION_CAUSES = {"reboot": "robot rebooted", "time_jump": "robot time jumped",
                   "odometry_jump": "odometry jumped"}

log = logging.getLogger("envid.loop")

# Pace check: over windows of this much loop time, a robot clock that advanced more than
# _MAX_ROBOT_PACE times as far while frames were dropped is a robot simulated faster than real
# time read on the wall clock. A real robot's clock keeps the wall's pace to a few ppm; 2x leaves
# room for a link that delivers a backlog in a burst after an outage of up to half the window.
_PACE_WINDOW_US = 5_000_000
_MAX_ROBOT_PACE = 2.0


@dataclass
class TickStats:
    """Deadline accounting over the last ticks: work durations (ms) and overruns."""

    period_ms: float
    ticks: int = 0
    overruns: int = 0
    max_ms: float = 0.0
    _durations: np.ndarray = field(default_factory=lambda: np.zeros(_DURATION_WINDOW))

    def add(self, duration_ms: float) -> None:
        self._durations[self.ticks % _DURATION_WINDOW] = duration_ms
        self.ticks += 1
        self.max_ms = max(self.max_ms, duration_ms)
        if duration_ms > self.period_ms:
            self.overruns += 1

    def summary(self) -> dict[str, float]:
        recent = self._durations[: min(self.ticks, _DURATION_WINDOW)]
        p50, p99 = (np.percentile(recent, [50, 99]) if recent.size else (0.0, 0.0))
        return {
            "ticks": self.ticks, "p50_ms": round(float(p50), 3), "p99_ms": round(float(p99), 3),
            "max_ms": round(self.max_ms, 3), "overruns": self.overruns,
            "overruns_pct": round(100.0 * self.overruns / max(self.ticks, 1), 3),
        }


@dataclass
class LoopEvents:
    """Faults and decisions the loop reported (kept for `stats` and the tests)."""

    link_outages: int = 0
    link_restored: int = 0
    learned: list[tuple[int, str]] = field(default_factory=list)
    database_errors: int = 0
    last_database_error: str = ""
    published: int = 0
    step_errors: int = 0  # faults raised while processing the robot's messages, caught and counted
    last_step_error: str = ""


class AgentLoop:
    """See the module docstring. `tick()` does one step; `run()` ticks at the configured rate."""

    def __init__(self, config: AgentConfig, profile: RobotProfile, link: RobotLink, clock: Clock,
                 db: EnvDatabase, *, frames: FrameSource | None = None,
                 detector: LandmarkDetector | None = None,
                 stopwatch: Callable[[], float] = time.perf_counter,
                 notify: Callable[[str], None] | None = None, identifier: Identifier | None = None):
        self.profile = profile
        self.link = link
        self.clock = clock
        self.db = db
        self.frames = frames
        self.stopwatch = stopwatch
        self.notify = notify
        self.events = LoopEvents()
        self.base_config = config  # as configured; `config` adds the database's operating point
        self.config, self.calibration = self._with_operating_point(config)
        _use_opencv_threads(config.loop.opencv_threads)
        self.pipeline = Pipeline(self.config, profile, detector, MapIndex(db.packed()),
                                 identifier=identifier or Identifier("lockstep"))
        self.stats = TickStats(1e3 / config.loop.rate_hz)
        self.tick_hooks: list[Callable[[], None]] = []  # run after every tick: console ports, observers
        self.pending_name: str | None = None
        self.auto_learn = True  # store a new place when exploration ends (paper §3)
        self._learned_this_map = False
        self._learn_retry_us = 0  # after a failed store, auto-learn waits until then
        self._next_publish_us = 0
        self._robot_stamp_us = 0  # the newest robot time seen (_robot_time_us)
        self._peer_alive: bool | None = None
        self._filter_overconfident = False
        self._pace_start: tuple[int, int, int] | None = None  # (loop µs, robot µs, frames dropped)
        self._pace_warned = False
        self._stop = False

    # -- running -------------------------------------------------------------------------------
    def run(self, until_us: int | None = None, stop: Callable[[], bool] | None = None) -> None:
        """Tick at `loop.rate_hz` until `until_us` (clock time), `stop()` is true, or `request_stop`."""
        period_us = int(1e6 / self.config.loop.rate_hz)
        deadline = self.clock.now_us()
        if self.notify:
            self.notify("READY=1")
        with start_up_heap_frozen():
            while not self._stop and not (stop and stop()):
                if until_us is not None and self.clock.now_us() >= until_us:
                    break
                self.tick()
                deadline += period_us
                now = self.clock.now_us()
                if now > deadline:
                    deadline = now  # behind schedule: do not burst to catch up
                self.clock.sleep_until_us(deadline)

    def request_stop(self) -> None:
        self._stop = True

    def close(self) -> None:
        """Stop the identification worker, once the identification in work has ended (the link and
        the database are the caller's to close)."""
        self.pipeline.identifier.close()

    def tick(self) -> None:
        """One step of the loop; never raises for bad input or a faulty link."""
        started = self.stopwatch()
        now = self.clock.now_us()
        messages = self._receive()
        if self.frames is not None:
            frame = self.frames.latest()
            if frame is not None:
                messages.append(frame)
        result = self._step(messages, now)
        if result is None:
            result = StepResult(self.estimate, False, False, self.pipeline.exploration_finished)
        if result.new_session:
            self._learned_this_map = False
            self._status("WARNING", f"{_SESSION_CAUSES[result.new_session]}: new map, "
                                    f"session {self.pipeline.session}")
        if (self.auto_learn and result.exploration_finished and not self._learned_this_map
                and now >= self._learn_retry_us and self._is_new_place(result.estimate)):
            try:
                self.learn(self.pending_name)
                result = self._step([], now) or result
            except EnvidError:  # reported by learn(); the map stays and is offered again later
                self._learn_retry_us = now + int(self.config.loop.learn_retry_s * 1e6)
        self._watch_filter()
        self._watch_pace(now)
        if result.decision_changed:
            self._announce(result.estimate)
        if result.decision_changed or now >= self._next_publish_us:
            self._publish(now)
        self._watch_link()
        for handle in self.tick_hooks:
            handle()
        self.stats.add((self.stopwatch() - started) * 1e3)
        if self.notify and self.stats.ticks % max(int(self.config.loop.rate_hz), 1) == 0:
            self.notify("WATCHDOG=1")

    def _step(self, messages: list, now_us: int) -> StepResult | None:
        """One pipeline step; a fault it raises is counted and reported, and the loop goes on."""
        try:
            return self.pipeline.step(messages, now_us)
        except Exception as exc:  # a message must never stop the loop, whatever it breaks
            text = f"{type(exc).__name__}: {exc}"
            self.events.step_errors += 1
            if text != self.events.last_step_error:  # one STATUSTEXT per kind of fault, not per tick
                self._status("WARNING", f"step failed: {text}")
            self.events.last_step_error = text
            return None

    def _is_new_place(self, estimate: EnvEstimate) -> bool:
        """Paper §3: exploration done and no stored map fits. Learned: a poor fit, no shared
        landmarks, or a fit but for some landmarks that was not accepted (a twin of a stored room
        is as likely as that room changed: storing it costs a duplicate at worst, not storing it
        means never knowing the place). Never learned: an ambiguous fit (several stored maps share
        the probability: a known place not yet told apart) or one merely short of evidence."""
        enough = len(self.pipeline.mapper.landmark_ids) >= self.config.identify.min_landmarks
        return enough and estimate.state != "identified" and estimate.reason in (
            "poor-fit", "changed", "too-few-landmarks", "empty-database")

    def _receive(self) -> list:
        try:
            return self.link.receive(0.0)
        except EnvidError as exc:
            # The link driver reconnects by itself; a failed read is a fault to report, not a crash.
            self._status("WARNING", f"link read failed: {exc}")
            return []

    def _publish(self, now_us: int) -> None:
        period_us = int(1e6 / self.config.loop.publish_rate_hz)
        self._next_publish_us = now_us + period_us
        try:
            self.link.send_estimate(self.estimate, self._robot_time_us(), len(self.pipeline.mapper.landmark_ids),
                                    self.db.revision)
            self.events.published += 1
        except EnvidError as exc:
            self._status("WARNING", f"publish failed: {exc}")

    def _robot_time_us(self) -> int:
        """The robot's time as far as the agent knows it: the stamp of the newest odometry sample
        taken in (ENV_IDENTIFICATION.time_usec; the loop's own clock is the robot's only with
        --robot-time or in simulation). Kept across a map reset, which forgets the odometry; 0
        before any."""
        newest = self.pipeline.robot_clock.last
        if newest is not None:
            self._robot_stamp_us = newest.stamp_us
        return self._robot_stamp_us

    def _announce(self, estimate: EnvEstimate) -> None:
        if estimate.state == "identified":
            text = f"identified {estimate.env_name} (confidence {estimate.confidence:.2f})"
        else:
            text = f"{estimate.state} ({estimate.reason})"
        self._status("INFO", text)

    def _watch_filter(self) -> None:
        """STATUSTEXT when the map filter turns overconfident (its windowed NIS above the band: the
        odometry is worse than the robot profile says, and the noise adaptation is catching up)
        and when it is consistent again."""
        c = self.pipeline.mapper.consistency()
        overconfident = c.state == "overconfident"
        if overconfident != self._filter_overconfident:
            self._filter_overconfident = overconfident
            if overconfident:
                self._status("WARNING", f"map filter inconsistent: NIS {c.nis_mean:.1f} > {c.nis_high:.1f}")
            else:
                self._status("NOTICE", f"map filter consistent again: NIS {c.nis_mean:.1f}")

    def _watch_pace(self, now_us: int) -> None:
        """Say once why frames are being dropped when the robot's clock outruns the loop's (see
        _MAX_ROBOT_PACE): a simulated robot sends frames faster than a wall-clock loop takes them,
        one per tick, and the rest are dropped; on the robot's own time (`--robot-time`) the loop
        keeps the robot's pace and drops none."""
        last = self.pipeline.robot_clock.last
        if self._pace_warned or last is None:
            return
        dropped = self.pipeline.counters.frames_dropped
        if self._pace_start is None or last.stamp_us < self._pace_start[1]:  # first, or a new robot clock
            self._pace_start = (now_us, last.stamp_us, dropped)
            return
        loop0, robot0, dropped0 = self._pace_start
        if now_us - loop0 < _PACE_WINDOW_US:
            return
        pace = (last.stamp_us - robot0) / (now_us - loop0)
        self._pace_start = (now_us, last.stamp_us, dropped)
        if pace > _MAX_ROBOT_PACE and dropped > dropped0:
            self._pace_warned = True
            log.warning("%d frames dropped in %.0f s: the robot's clock runs %.1fx as fast as this loop's (a robot "
                        "simulated faster than real time?); run the agent on the robot's time (envid run "
                        "--robot-time)", dropped - dropped0, (now_us - loop0) / 1e6, pace)
            self._status("WARNING", f"robot clock {pace:.1f}x ours: frames dropped")

    def _watch_link(self) -> None:
        alive = self.link.health().peer_alive
        if alive == self._peer_alive:
            return
        if self._peer_alive is not None:
            if alive:
                self.events.link_restored += 1
                self._status("NOTICE", "link to the robot restored")
            else:
                self.events.link_outages += 1
                self._status("WARNING", "link to the robot lost")
        self._peer_alive = alive

    def _status(self, severity: Severity, text: str) -> None:
        # A link that is down cannot carry it; the fault already shows in the link's health.
        with contextlib.suppress(EnvidError):
            self.link.send_status(firmware_proto.severity(severity), f"envid: {text}"[:50])

    # -- what the console and the command line can do --------------------------------------------
    @property
    def estimate(self) -> EnvEstimate:
        return self.pipeline.estimate

    def learn(self, name: str | None = None) -> tuple[int, str]:
        """Store the current map as a new environment; returns (env id, name)."""
        current = self.pipeline.current_map(name or "")
        if len(current) < self.config.identify.min_landmarks:
            raise EnvidError(f"the current map has {len(current)} landmarks; "
                             f"{self.config.identify.min_landmarks} are needed to learn it")
        try:
            env_id = self.db.store(current, name=name, source="learned", robot=self.profile.name)
        except DatabaseError as exc:
            self.events.database_errors += 1
            self.events.last_database_error = str(exc)
            log.warning("could not store the map: %s", exc)
            self._status("WARNING", f"could not store the map: {exc}")
            raise
        stored_name = self.db.get(env_id).name
        self.events.learned.append((env_id, stored_name))
        self._learned_this_map = True
        self.pending_name = None
        self.refresh_database()
        self._status("NOTICE", f"learned new environment {env_id} {stored_name}")
        return env_id, stored_name

    def forget(self, key: int | str) -> None:
        self.db.delete(key)
        self.refresh_database()

    def refresh_database(self) -> None:
        self.pipeline.set_stored(MapIndex(self.db.packed()))
        self.set_config(self.base_config)

    def reset(self) -> None:
        """Start a new map: the robot was carried somewhere else."""
        self.pipeline.reset()
        self._learned_this_map = False
        self._status("NOTICE", "map reset")

    def set_config(self, config: AgentConfig) -> None:
        self.base_config = config
        self.config, self.calibration = self._with_operating_point(config)
        self.pipeline.set_config(self.config)
        self.stats.period_ms = 1e3 / config.loop.rate_hz
        _use_opencv_threads(config.loop.opencv_threads)

    def _with_operating_point(self, config: AgentConfig) -> tuple[AgentConfig, Calibration]:
        """`config` with the database's operating point (keys the config file sets win)."""
        try:
            point = self.db.operating_point()
        except DatabaseError as exc:
            self.events.database_errors += 1
            self._status("WARNING", f"operating point ignored: {exc}")
            point = None
        params, calibration = with_operating_point(config.identify, config.data.get("identify") or {}, point,
                                                   self.db.revision)
        return replace(config, identify=params), calibration

    def status(self) -> dict:
        """The current decision and health, JSON-ready: the estimate's keys (estimate_as_dict: an
        absent score is null), then n_mapped (landmarks in the map now, the ENV message's
        `n_mapped`; the estimate's n_landmarks counts those of the map it answers) and the loop's
        state (docs/schema/status.json)."""
        return versioned({
            **estimate_as_dict(self.estimate), "n_mapped": len(self.pipeline.mapper.landmark_ids),
            "exploration_finished": self.pipeline.exploration_finished,
            "db_revision": self.db.revision, "calibration": self.calibration.as_dict(),
            "peer_alive": bool(self._peer_alive),
            "session": self.pipeline.session, "reboots": self.pipeline.counters.reboots,
            "consistency": self.pipeline.mapper.consistency().as_dict(),
            "version": __version__,
        })


@contextlib.contextmanager
def start_up_heap_frozen() -> Iterator[None]:
    """Keep the objects alive now (modules, OpenCV's and numpy's, the configuration, the stored
    maps' index: hundreds of thousands) out of the cyclic garbage collector's passes until the
    block ends. Its full pass would otherwise walk all of them to find the little garbage a tick
    makes, tens of milliseconds inside one tick. Objects made later are collected as ever; garbage
    already made at the start waits for the first pass after the block (gc.freeze moves lists,
    it collects nothing, so it costs no time itself). The freeze is process-wide: where loops run
    side by side in one process, the first to end ends it for all (only their speed changes)."""
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()


def _use_opencv_threads(threads: int) -> None:
    """OpenCV's thread count for the process (LoopParams.opencv_threads; 0: OpenCV's default, its -1)."""
    cv2.setNumThreads(threads if threads > 0 else -1)
