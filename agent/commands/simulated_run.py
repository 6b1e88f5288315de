"""One visit of the agent to an emulated world, in one process, on simulated time (for `envid eval`).

The emulator writes its bytes onto an in-memory wire; the agent's link reads them through the
same codec as over a serial port. Both step on one simulated clock in lock-step (the emulator
up to t, then one agent tick at t), so a visit is deterministic for its seed and runs as fast
as the CPU allows. This is the composition the evaluation uses; tests that need a real pty use
the `envid emulator` process instead.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

from agent.method.identify import IdentifyParams, MapIndex, identify
from agent.method.stochastic_map import MapHealth
from agent.method.views import CameraViews
from agent.method.vision import LandmarkDetector
from agent.models.landmark_map import LandmarkMap
from agent.models.palette import load_palette
from agent.models.robot_profile import RobotProfile
from agent.models.world import World
from agent.runtime.envdb import EnvDatabase
from agent.runtime.identifier import Identifier, IdentifyFunction
from agent.runtime.loop import AgentLoop
from agent.runtime.settings import AgentConfig
from agent.types import EnvEstimate
from drivers.emulator.clock import SimClock
from drivers.emulator.runner import Emulator
from drivers.emulator.scenario import EmulatorConfig
from drivers.link import open_link


@dataclass(frozen=True)
class TimelineEntry:
    """The agent's estimate after one identification, with the robot time and landmarks mapped."""

    t_s: float
    n_landmarks: int
    estimate: EnvEstimate


@dataclass
class VisitResult:
    """What a visit ended with; map_health: the stochastic map's counters at the end;
    identify_cpu_ms: the CPU time of every identification the agent ran, ms, in order."""

    world: str
    seed: int
    final: EnvEstimate
    final_map: LandmarkMap
    timeline: list[TimelineEntry] = field(default_factory=list)
    exploration_finished_s: float | None = None
    learned: list[tuple[int, str]] = field(default_factory=list)
    map_health: MapHealth | None = None
    identify_cpu_ms: list[float] = field(default_factory=list)

    def first_right(self, env_name: str) -> TimelineEntry | None:
        """The first entry whose answer is `env_name`, lasting or not."""
        return next((e for e in self.timeline
                     if e.estimate.state == "identified" and e.estimate.env_name == env_name), None)

    def first_lasting(self, env_name: str) -> TimelineEntry | None:
        """The entry from which the answer is `env_name` and stays so to the end."""
        found = None
        for entry in self.timeline:
            ok = entry.estimate.state == "identified" and entry.estimate.env_name == env_name
            found = (found or entry) if ok else None
        return found


def visit(world: World, profile: RobotProfile, config: AgentConfig, db: EnvDatabase, seed: int,
          duration_s: float, emulator: EmulatorConfig, *, learn: bool = False,
          stop_after_finish_s: float | None = None) -> VisitResult:
    """Run the agent in `world` for `duration_s` simulated seconds.

    learn: let the agent store the map as a new environment when exploration ends (else the
    database is left as it is). stop_after_finish_s: end the visit that long after the agent
    took exploration as finished (its last identification then knows the whole place was
    explored; None: run the whole duration). In frames mode the detector reads the robot's
    palette, marked `unique_ids: false` for a world whose landmarks look alike (as a site of
    them would configure it).
    """
    clock = SimClock()
    emu, agent_end = Emulator.on_wire(world, profile, replace(emulator, seed=seed), clock)
    link = open_link(lambda: agent_end, clock)
    detector = None
    if emulator.mode == "frames":
        palette = load_palette(robot=profile.name)
        if any(lm.ambiguous for lm in world.landmarks):
            palette = replace(palette, unique_ids=False)
        detector = LandmarkDetector(profile, palette)
    cpu_ms: list[float] = []
    identifier = Identifier("lockstep", _timed(identify, cpu_ms), worker_thread=False)
    loop = AgentLoop(config, profile, link, clock, db, detector=detector, stopwatch=lambda: 0.0,
                     identifier=identifier)
    loop.auto_learn = learn
    result = VisitResult(world.name, seed, loop.estimate, loop.pipeline.current_map(), identify_cpu_ms=cpu_ms)
    period_us = int(1e6 / config.loop.rate_hz)
    start = clock.now_us()
    end = start + int(duration_s * 1e6)
    seen = -1
    agent_finished_us: int | None = None
    t = start
    while t <= end:
        emu.step(t)
        loop.tick()
        count = loop.pipeline.counters.identifications
        if count != seen:
            seen = count
            result.timeline.append(TimelineEntry((t - start) / 1e6, len(loop.pipeline.mapper.landmark_ids),
                                                 loop.estimate))
        finished = emu.stats().finished_at_us
        if finished is not None and result.exploration_finished_s is None:
            result.exploration_finished_s = (finished - start) / 1e6
        if loop.pipeline.exploration_finished and agent_finished_us is None:
            agent_finished_us = t
        if (stop_after_finish_s is not None and agent_finished_us is not None
                and t - agent_finished_us >= stop_after_finish_s * 1e6):
            break
        t += period_us
    result.final = loop.estimate
    result.final_map = loop.pipeline.current_map(world.name)
    result.learned = list(loop.events.learned)
    result.map_health = loop.pipeline.mapper.health()
    link.close()
    loop.close()  # the identification in work at the end, if any, is in cpu_ms whatever the machine's speed
    return result


def _timed(identify_fn: IdentifyFunction, cpu_ms: list[float]) -> IdentifyFunction:
    """identify_fn, appending the CPU time of each call (ms, of the thread that runs it) to cpu_ms.
    CPU time, not wall time: the visits of an evaluation share the machine's cores."""
    def timed(current: LandmarkMap, index: MapIndex, params: IdentifyParams, views: CameraViews | None
              ) -> EnvEstimate:
        started = time.thread_time()
        try:
            return identify_fn(current, index, params, views)
        finally:
            cpu_ms.append((time.thread_time() - started) * 1e3)
    return timed
