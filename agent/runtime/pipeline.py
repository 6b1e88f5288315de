"""What the agent does with the typed messages from the robot, without ports, clocks or files.

Per step: every message is checked against physical bounds first (agent.runtime.intake); what
fails is dropped and counted by reason in `counters.dropped`. Odometry samples that continue the
robot's stream are buffered; a confirmed discontinuity of robot time (a firmware reboot, a jump
beyond the limit) starts a new map session. One camera frame is detected per step (one more may
wait for the next step, others are dropped and counted). Landmark observations from frames and
from the link are placed at their own timestamps: the stochastic map is predicted to the
odometric pose INTERPOLATED at each measurement's stamp, then updated; ids the map does not hold
go through admission (agent.method.landmark_admission) first. Ambiguous observations (a class_id:
the sender cannot tell that class's instances apart) of one stamp are associated together by the
map (agent.method.association); those it takes for no mapped landmark go through admission by
class and position, and enter the map as `<class>#<k>`. The filter stays `hold_ms` behind
the newest odometry so that frames still in transit keep their time; a measurement that odometry
does not cover waits at most `measurement_wait_ms` after its arrival (loop time, so that a robot
clock that differs from the loop's does not matter). When the map changed, the current map is
identified against the stored maps (at most `identify_rate_hz`), with where the camera looked
(the filter's pose plus the head's pan, at every prediction) and the ranges it saw landmarks at
(agent.method.views); the `Identifier` decides whether that happens in the step or on a worker,
and at which step its answer is used (agent.runtime.identifier). Exploration counts as finished
once `finished_confirmations` consecutive statuses say so, they have stood uncontradicted for
`finished_hold_s` of loop time, and the map has been built for `min_exploration_s` of robot time:
stray "finished" statuses, even several in one burst, are contradicted by the robot's next
genuine status (it sends one every second) before they can end exploration.
"""

from __future__ import annotations

import bisect
import dataclasses
import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from agent.errors import FrameError
from agent.method.identify import MapIndex
from agent.method.landmark_admission import LandmarkAdmission, sighting_in_map
from agent.method.stochastic_map import StochasticMap
from agent.method.views import CameraViews
from agent.method.vision import LandmarkDetector
from agent.models.angles import wrap_angle
from agent.models.landmark_map import LandmarkMap
from agent.models.palette import Palette
from agent.models.robot_profile import RobotProfile
from agent.ports import Inbound
from agent.runtime.identifier import Identifier, Snapshot
from agent.runtime.intake import DISCONTINUITIES, OdometryClock, head_flaw, observation_flaw
from agent.runtime.settings import AgentConfig
from agent.types import (
    CameraFrame,
    EnvEstimate,
    ExplorationStatus,
    HeadState,
    Observation,
    OdometryDelta,
    OdometrySample,
)

_HEAD_HISTORY = 256
_ODOMETRY_HISTORY = 4096


@dataclass
class PipelineCounters:
    """What the pipeline has seen and skipped since start (never reset by `reset`).

    dropped: messages refused by the intake checks, by reason (`observation_range`, ...).
    reboots / time_jumps / odometry_jumps: confirmed discontinuities of the robot's stream (each
    started a new map session).
    """

    odometry: int = 0
    odometry_out_of_order: int = 0
    frames: int = 0
    frames_detected: int = 0
    frames_dropped: int = 0
    frames_bad: int = 0
    observations: int = 0
    observations_late: int = 0
    observations_unaligned: int = 0
    identifications: int = 0
    last_frame_error: str = ""
    dropped: dict[str, int] = field(default_factory=dict)
    reboots: int = 0
    time_jumps: int = 0
    odometry_jumps: int = 0

    def drop(self, reason: str, n: int = 1) -> None:
        self.dropped[reason] = self.dropped.get(reason, 0) + n


@dataclass(frozen=True)
class StepResult:
    """What one step changed. `decision_changed`: the state or the environment differs from before."""

    estimate: EnvEstimate
    identified: bool
    decision_changed: bool
    exploration_finished: bool
    frame_errors: tuple[str, ...] = field(default=())
    new_session: str = ""  # why a new map session started in this step ("reboot", ...), else ""


class Pipeline:
    """Map building and identification from a stream of typed messages (see module docstring)."""

    def __init__(self, config: AgentConfig, profile: RobotProfile, detector: LandmarkDetector | None,
                 stored: MapIndex, palette: Palette | None = None, identifier: Identifier | None = None):
        """palette: the landmark ids allowed (default the detector's; none: any id the link carries).
        identifier: runs the identifications (default: inline, in the step)."""
        self.config = config
        self.identifier = identifier or Identifier()
        self.profile = profile
        self.detector = detector
        self.palette = palette or (detector.palette if detector is not None else None)
        self.index = stored
        self.counters = PipelineCounters()
        self.mapper = StochasticMap(profile.motion_noise, config.mapping)
        self.admission = LandmarkAdmission(config.admission)
        self.robot_clock = OdometryClock(config.intake, profile.locomotion)
        # The camera's horizontal half field of view, for where it looked (agent/method/views.py).
        self._half_fov_rad = profile.camera.half_fov_rad
        self._odometry: deque[OdometrySample] = deque(maxlen=_ODOMETRY_HISTORY)
        self._heads: deque[HeadState] = deque(maxlen=_HEAD_HISTORY)
        # (stamp, arrival number, arrival loop time, observations), in stamp order
        self._pending: list[tuple[int, int, int, list[Observation]]] = []
        self._waiting: CameraFrame | None = None
        self._arrivals = 0
        self.session = 0
        self.reset()

    # -- state changes from outside ------------------------------------------------------------
    def reset(self) -> None:
        """Start a new map (the robot was carried elsewhere); the stored maps stay. The odometry
        history goes too: the next sample starts the robot's stream afresh."""
        self.robot_clock.reset()
        self._start_map()

    def _start_map(self) -> None:
        """A new map session: empty map, tentative landmarks, measurement and sensor history."""
        self.session += 1
        self.identifier.drop()
        self.mapper.reset()
        self.admission.reset()
        self._odometry.clear()
        self._heads.clear()
        self._pending.clear()
        self._waiting = None
        self._filter_pose: OdometrySample | None = None
        self.views = CameraViews()
        self.estimate: EnvEstimate = self.identifier.answer(self._snapshot())  # of the empty map
        self.exploration_finished = False
        self._finished_streak = 0
        self._finished_since_us: int | None = None
        self._map_changed = False
        self._last_identify_us: int | None = None
        self.map_started_us: int | None = None

    def set_stored(self, stored: MapIndex) -> None:
        """Replace the stored maps (after learn or forget); the next step identifies again."""
        self.identifier.drop()
        self.index = stored
        self._map_changed = True
        self._last_identify_us = None

    def set_config(self, config: AgentConfig) -> None:
        self.config = config
        self.mapper.params = config.mapping
        self.admission.params = config.admission
        self.robot_clock.params = config.intake
        self._map_changed = True

    def current_map(self, name: str = "") -> LandmarkMap:
        return self.mapper.landmark_map(name)

    # -- the step ------------------------------------------------------------------------------
    def step(self, messages: list[Inbound], now_us: int) -> StepResult:
        """Consume the messages that arrived since the last step; identify when due."""
        frames: list[CameraFrame] = []
        errors: list[str] = []
        new_session = ""
        for message in messages:
            if isinstance(message, OdometrySample):
                new_session = self._add_odometry(message) or new_session
            elif isinstance(message, HeadState):
                self._add_head(message)
            elif isinstance(message, CameraFrame):
                self.counters.frames += 1
                if self._stamp_ahead(message.stamp_us):
                    self.counters.drop("frame_stamp_ahead")
                else:
                    frames.append(message)
            elif isinstance(message, Observation):
                self.counters.observations += 1
                self._queue(message.stamp_us, [message], now_us)
            elif isinstance(message, ExplorationStatus):
                self._add_exploration(message, now_us)
        frame = self._next_frame(frames)
        if frame is not None:
            error = self._detect(frame, now_us)
            if error:
                errors.append(error)
        self._apply_due(now_us)
        before = self.estimate
        identified = self._identify_if_due(now_us)
        changed = identified and _decision(before) != _decision(self.estimate)
        return StepResult(self.estimate, identified, changed, self.exploration_finished, tuple(errors),
                          new_session)

    def _next_frame(self, frames: list[CameraFrame]) -> CameraFrame | None:
        """The frame to detect in this step: one per step, the oldest of those waiting.

        At most one frame waits for the next step (a camera as fast as the loop delivers two
        frames in one step now and then); any other frame that came meanwhile is dropped and
        counted, so nothing queues without bound and the map never lags more than a frame.
        """
        waiting = sorted(([self._waiting] if self._waiting is not None else []) + frames,
                         key=lambda f: f.stamp_us)
        if not waiting:
            return None
        self.counters.frames_dropped += max(len(waiting) - 2, 0)
        self._waiting = waiting[-1] if len(waiting) > 1 else None
        return waiting[0] if len(waiting) <= 2 else waiting[-2]

    def _add_odometry(self, sample: OdometrySample) -> str:
        """Take one odometry sample; returns the discontinuity it confirmed ("" for none)."""
        verdict, began = self.robot_clock.check(sample)
        if verdict == "out_of_order":
            self.counters.odometry_out_of_order += 1
        elif verdict not in ("accept", *DISCONTINUITIES):
            self.counters.drop(f"odometry_{verdict}")
        if verdict in DISCONTINUITIES:
            counter = {"reboot": "reboots", "time_jump": "time_jumps", "odometry_jump": "odometry_jumps"}[verdict]
            setattr(self.counters, counter, getattr(self.counters, counter) + 1)
            self._start_map()
        for s in began:
            self.counters.odometry += 1
            self._odometry.append(s)
            if self._filter_pose is None:
                self._filter_pose = s
                self.map_started_us = s.stamp_us
        return verdict if verdict in DISCONTINUITIES else ""

    def _add_head(self, head: HeadState) -> None:
        flaw = head_flaw(head, self.profile.head)
        if not flaw and self._stamp_ahead(head.stamp_us):
            flaw = "head_stamp_ahead"
        if flaw:
            self.counters.drop(flaw)
        else:
            self._heads.append(head)

    def _add_exploration(self, status: ExplorationStatus, now_us: int) -> None:
        """Exploration is finished after enough consecutive "finished" statuses that stood long
        enough (loop time since the first of them) and enough map time (module docstring)."""
        intake = self.config.intake
        if not status.finished:
            self._finished_streak, self._finished_since_us = 0, None
            return
        self._finished_streak += 1
        if self._finished_since_us is None:
            self._finished_since_us = now_us
        held_s = (now_us - self._finished_since_us) * 1e-6
        last = self.robot_clock.last
        started = self.map_started_us
        explored_s = (last.stamp_us - started) * 1e-6 if last is not None and started is not None else 0.0
        if (self._finished_streak >= intake.finished_confirmations and held_s >= intake.finished_hold_s
                and explored_s >= intake.min_exploration_s):
            if not self.exploration_finished:
                # The robot has seen all there is to see here: every landmark of the room it is
                # in should be in the map now (agent/method/views.py). Identify again with that.
                self.views.explored = True
                self._map_changed = True
            self.exploration_finished = True

    def _stamp_ahead(self, stamp_us: int) -> bool:
        """A stamp further ahead of the robot's newest odometry than robot time can jump."""
        last = self.robot_clock.last
        return last is not None and stamp_us - last.stamp_us > self.config.intake.max_time_jump_s * 1e6

    def _detect(self, frame: CameraFrame, now_us: int) -> str:
        if self.detector is None:
            return ""
        try:
            observations = self.detector.detect_frame(frame, self._head_at(frame.stamp_us))
        except FrameError as exc:
            self.counters.frames_bad += 1
            self.counters.last_frame_error = str(exc)
            return str(exc)
        self.counters.frames_detected += 1
        self.counters.observations += len(observations)
        if observations:
            self._queue(frame.stamp_us, observations, now_us)
        return ""

    def _head_at(self, stamp_us: int) -> HeadState:
        """The head state nearest in time to `stamp_us` (head joints move slowly against a frame).

        Head states arrive in time order and a frame is recent, so the search runs from the end.
        """
        if not self._heads:
            return HeadState(stamp_us, 0.0, 0.0)
        best = self._heads[-1]
        for head in reversed(self._heads):
            if abs(head.stamp_us - stamp_us) > abs(best.stamp_us - stamp_us):
                break
            best = head
        return best

    def _queue(self, stamp_us: int, observations: list[Observation], now_us: int) -> None:
        """Queue the observations that pass the intake checks, to be applied at `stamp_us`."""
        kept = []
        for obs in observations:
            flaw = observation_flaw(obs, self.config.intake, self.palette)
            if not flaw and self._stamp_ahead(obs.stamp_us):
                flaw = "observation_stamp_ahead"
            if flaw:
                self.counters.drop(flaw)
            else:
                kept.append(obs)
        if kept:
            self._arrivals += 1
            bisect.insort(self._pending, (stamp_us, self._arrivals, now_us, kept), key=lambda p: p[:2])

    def _apply_due(self, now_us: int) -> None:
        """Apply measurements whose time odometry covers, or that waited too long; then predict on."""
        newest = self._odometry[-1].stamp_us if self._odometry else None
        wait_us = int(self.config.loop.measurement_wait_ms * 1000)
        while self._pending:
            stamp, _, arrived_us, observations = self._pending[0]
            covered = newest is not None and stamp <= newest
            if not covered and now_us - arrived_us < wait_us:
                break
            self._pending.pop(0)
            # Observations of one stamp are one frame's (the link sends one per message): the map
            # associates ambiguous ones frame by frame.
            while (self._pending and self._pending[0][0] == stamp
                   and (covered or now_us - self._pending[0][2] >= wait_us)):
                observations = observations + self._pending.pop(0)[3]
            if self._filter_pose is not None and stamp < self._filter_pose.stamp_us:
                self.counters.observations_late += len(observations)
            elif not covered:
                self.counters.observations_unaligned += len(observations)
            else:
                self._predict_to(stamp)
            self._update_map(observations)
            self._map_changed = True
        if newest is not None:
            horizon = newest - int(self.config.loop.hold_ms * 1000)
            if self._pending:
                horizon = min(horizon, self._pending[0][0])
            self._predict_to(horizon)

    def _update_map(self, observations: list[Observation]) -> None:
        """Known landmarks update the map; others go through admission first (module docstring).
        Ambiguous observations follow the others (as in StochasticMap.update)."""
        gate_chi2 = self.config.mapping.gate_chi2
        for obs in observations:
            if obs.class_id:
                continue
            self.views.saw(obs.landmark_id, obs.range_m)
            mapped = self.mapper.landmark_ids
            if obs.landmark_id not in mapped:
                mean, cov = self._sighting_in_map(obs)
                if not self.admission.offer(obs.landmark_id, mean, cov, obs.stamp_us, len(mapped), gate_chi2):
                    continue
            self.mapper.update([obs])
        frame = [obs for obs in observations if obs.class_id]
        for obs, landmark_id in zip(frame, self.mapper.associate(frame), strict=True):
            self.views.saw(landmark_id or obs.landmark_id, obs.range_m)
            if landmark_id:
                self.mapper.update([dataclasses.replace(obs, landmark_id=landmark_id, class_id="")])
            elif landmark_id is None:  # new: admitted by class and position
                mean, cov = self._sighting_in_map(obs)
                count = len(self.mapper.landmark_ids)
                if self.admission.offer_instance(obs.class_id, mean, cov, obs.stamp_us, count, gate_chi2):
                    self.mapper.add_instance(obs)

    def _sighting_in_map(self, obs: Observation) -> tuple[np.ndarray, np.ndarray]:
        """Map position (2,) and covariance (2, 2) of a sighting from the filter's pose now."""
        return sighting_in_map(self.mapper.robot_pose(), self.mapper.robot_cov(), obs.range_m, obs.bearing_rad,
                               obs.cov_rb)

    def _predict_to(self, stamp_us: int) -> None:
        """Predict the map to the odometric pose interpolated at `stamp_us`."""
        start = self._filter_pose
        if start is None or stamp_us <= start.stamp_us:
            return
        pose = _interpolate(self._odometry, stamp_us)
        c, s = math.cos(start.theta_rad), math.sin(start.theta_rad)
        dx, dy = pose.x_m - start.x_m, pose.y_m - start.y_m
        self.mapper.predict(OdometryDelta(
            stamp_us, c * dx + s * dy, -s * dx + c * dy, wrap_angle(pose.theta_rad - start.theta_rad),
            (stamp_us - start.stamp_us) * 1e-6,
        ))
        self._filter_pose = pose
        x_m, y_m, theta_rad = self.mapper.robot_pose()
        pan_rad = self._heads[-1].pan_rad if self._heads else 0.0
        self.views.look(x_m, y_m, theta_rad + pan_rad, self._half_fov_rad)
        while len(self._odometry) > 1 and self._odometry[1].stamp_us <= stamp_us:
            self._odometry.popleft()

    def _identify_if_due(self, now_us: int) -> bool:
        """Use the answer the identifier hands out now; then, if the map changed, nothing is in work
        and a period has passed since the last snapshot, hand it the next. True: an answer was used."""
        answered = self._take_answer(now_us)
        period_us = 1e6 / self.config.loop.identify_rate_hz
        if (not self._map_changed or self.identifier.busy
                or (self._last_identify_us is not None and now_us - self._last_identify_us < period_us)):
            return answered
        self._last_identify_us = now_us
        self._map_changed = False
        self.identifier.submit(self._snapshot(), now_us + period_us)
        return self._take_answer(now_us) or answered  # inline: answered at once

    def _take_answer(self, now_us: int) -> bool:
        estimate = self.identifier.take(now_us)
        if estimate is None:
            return False
        self.estimate = estimate
        self.counters.identifications += 1
        return True

    def _snapshot(self) -> Snapshot:
        """What identification reads now; the map stands at the filter's time (every measurement it
        took in is stamped at or before it)."""
        map_time_us = self._filter_pose.stamp_us if self._filter_pose is not None else None
        return Snapshot.of(self.mapper.landmark_export(), self.views, self.index, self.config.identify, map_time_us)


def _decision(estimate: EnvEstimate) -> tuple[str, int | None]:
    return estimate.state, estimate.env_id


def _interpolate(samples: deque[OdometrySample], stamp_us: int) -> OdometrySample:
    """The odometric pose at `stamp_us`, linear between the samples around it (held past the ends)."""
    after = next((s for s in samples if s.stamp_us >= stamp_us), samples[-1])
    before = next((s for s in reversed(samples) if s.stamp_us <= stamp_us), samples[0])
    if after.stamp_us == before.stamp_us or stamp_us >= after.stamp_us:
        return OdometrySample(stamp_us, after.x_m, after.y_m, after.theta_rad)
    if stamp_us <= before.stamp_us:
        return OdometrySample(stamp_us, before.x_m, before.y_m, before.theta_rad)
    f = (stamp_us - before.stamp_us) / (after.stamp_us - before.stamp_us)
    return OdometrySample(
        stamp_us,
        before.x_m + f * (after.x_m - before.x_m),
        before.y_m + f * (after.y_m - before.y_m),
        wrap_angle(before.theta_rad + f * wrap_angle(after.theta_rad - before.theta_rad)),
    )
