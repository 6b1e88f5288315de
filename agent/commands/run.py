"""`envid run`: the agent on the robot's companion computer.

Builds the drivers (link, camera, console, systemd notification), hands them to the fixed-rate
loop and runs until interrupted (SIGINT/SIGTERM stop it cleanly; stored maps are never at risk:
every store is one database transaction). A database it creates is announced on stderr, and
removed again when the run cannot start (a console port in use).
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from pathlib import Path

from agent.errors import EnvidError
from agent.method.identify import estimate_summary
from agent.method.vision import LandmarkDetector
from agent.models.palette import load_palette
from agent.models.robot_profile import load_robot_profile
from agent.ports import Clock, RobotLink
from agent.runtime.console_commands import ConsoleCommands
from agent.runtime.envdb import EnvDatabase, name_problem
from agent.runtime.identifier import Identifier, Scheduling
from agent.runtime.json_text import json_text
from agent.runtime.loop import AgentLoop
from agent.runtime.map_yaml import save_map_yaml
from agent.runtime.settings import load_agent_config
from agent.runtime.trace import trace_line
from drivers.camera_sources import MAX_IMAGE_FILE_BYTES, open_camera
from drivers.clock import MonotonicClock
from drivers.console import ConsolePort
from drivers.link import LinkOptions, open_link
from drivers.robot_time import RobotTimeLink, StampClock
from drivers.systemd import SystemdNotifier
from drivers.tlog import TlogRecorder


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="run the agent (on the robot, or against the emulator)", description=__doc__)
    add_agent_options(p)
    p.add_argument("--link", required=True, metavar="ADDR",
                   help="link to the firmware: /dev/ttyUSB0:921600, pty, udpin:HOST:PORT, tcp:HOST:PORT, loop://")
    p.add_argument("--camera", metavar="SPEC",
                   help="camera source when frames do not come over the link: device index, video file, "
                        "stream URL or a folder of PNG and JPEG stills (each at most "
                        f"{MAX_IMAGE_FILE_BYTES >> 20} MiB); frames at most the robot profile's camera size")
    p.add_argument("--console", metavar="ADDR", help="serve the line console here (e.g. tcpin:127.0.0.1:5770, pty)")
    p.add_argument("--signing-key", metavar="FILE", help="MAVLink 2 signing key (32 bytes or 64 hex digits)")
    p.add_argument("--record", metavar="LOG.tlog",
                   help="record every MAVLink message received and sent (tlog format)")
    p.add_argument("--robot-time", action="store_true",
                   help="tick on the robot's message time instead of the wall clock (emulator in simulated "
                        "time: waits for the robot, never for the wall clock); the run ends when the robot "
                        "powers off or the link hangs up")
    p.add_argument("--duration-s", type=float, help="stop after this many seconds (of the loop's clock)")
    p.add_argument("--live", action="store_true", help="print a status line every second")
    p.set_defaults(run=run)


def add_agent_options(p: argparse.ArgumentParser) -> None:
    """Options shared by every command that runs the agent pipeline (run, replay)."""
    p.add_argument("--config", metavar="C", help="agent config (default configs/agent.yaml)")
    p.add_argument("--db", default="envid.db", metavar="DB", help="environment database (default envid.db)")
    p.add_argument("--robot", metavar="PROFILE", help="robot profile (default: the config's loop.robot)")
    p.add_argument("--learn-name", metavar="NAME", help="name for the environment learned when exploration ends")
    p.add_argument("--trace", metavar="FILE.jsonl",
                   help="write every identification as one JSON line, with the map's robot pose (robot_pose)")
    p.add_argument("--save-map", metavar="MAP.yaml", help="write the final map here at the end")
    p.add_argument("--json", action="store_true", help="print the final status as one JSON object")


def build_loop(args: argparse.Namespace, link, clock, camera: str | None = None, *, learn: bool = True,
               scheduling: Scheduling = "lockstep") -> AgentLoop:
    """The loop on the database `args.db`: created if missing and learned into when `learn`,
    else opened read-only (it must exist) and never written; its frames from `camera`
    (open_camera's text, within the profile's camera size), if any. scheduling: of the
    identifications (agent/runtime/identifier.py): `realtime` on the wall clock, `lockstep` on
    the robot's time."""
    config = load_agent_config(args.config)
    if args.learn_name is not None and (problem := name_problem(args.learn_name)):
        raise EnvidError(f"--learn-name {args.learn_name!r}: {problem}")
    profile = load_robot_profile(args.robot or config.loop.robot)
    detector = LandmarkDetector(profile, load_palette(robot=profile.name))
    frames = open_camera(camera, (profile.camera.width_px, profile.camera.height_px)) if camera else None
    db = EnvDatabase(args.db, create=learn, read_only=not learn, limits=config.limits)
    loop = AgentLoop(config, profile, link, clock, db, frames=frames, detector=detector,
                     stopwatch=time.perf_counter, notify=SystemdNotifier(), identifier=Identifier(scheduling))
    loop.pending_name = args.learn_name
    loop.auto_learn = learn
    return loop


def report_database(loop: AgentLoop) -> None:
    """Once the run has started: say that the database is new, and which stored maps are left out."""
    if loop.db.created:
        print(f"envid: created a new environment database {loop.db.path}", file=sys.stderr, flush=True)
    for env_id, name, problem in loop.db.refused:
        print(f"envid: warning: environment {env_id} {name!r} left out: {problem}", file=sys.stderr)


def run(args: argparse.Namespace) -> int:
    recorder = TlogRecorder(args.record) if args.record else None
    link: RobotLink
    clock: Clock
    robot_time: RobotTimeLink | None = None
    if args.robot_time:
        stamps, options = StampClock(), LinkOptions()
        robot_time = RobotTimeLink(open_link(args.link, stamps, signing_key=args.signing_key, recorder=recorder,
                                             options=options),
                                   stamps, time.monotonic, silence_s=None, max_jump_s=options.peer_timeout_s)
        link = clock = robot_time
    else:
        clock = MonotonicClock()
        link = open_link(args.link, clock, signing_key=args.signing_key, recorder=recorder)
    if link_path := getattr(link, "peer_path", None):
        print(f"link on pty {link_path}", flush=True)
    loop = build_loop(args, link, clock, args.camera, scheduling="lockstep" if robot_time is not None else "realtime")
    try:
        console = _open_console(args.console, loop) if args.console else None
    except BaseException:
        loop.db.discard_if_new()  # a run that cannot start leaves no new database behind
        raise
    report_database(loop)
    if console:
        loop.tick_hooks.append(console.poll)
        if console.peer_path:
            print(f"console on pty {console.peer_path}", flush=True)

    def stop_on_signal(*_: object) -> None:
        loop.request_stop()
        if robot_time is not None:
            robot_time.stop_waiting("stopped by a signal")  # a wait for the robot returns too

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, stop_on_signal)
    ended = None if robot_time is None else (lambda: robot_time.finished)
    ticks = drive(args, loop, clock, stop=ended)
    if robot_time is not None and robot_time.ended is not None:
        print(f"run ended: {robot_time.ended}", file=sys.stderr, flush=True)
    return finish(args, loop, ticks)


def _open_console(address: str, loop: AgentLoop) -> ConsolePort:
    console_clock = MonotonicClock()  # clients wait in real time, also when the loop follows the robot's
    params = loop.config.console
    commands = ConsoleCommands(loop, console_clock)
    return ConsolePort(address, commands.handle, console_clock, max_clients=params.max_clients,
                       idle_timeout_s=params.idle_timeout_s, guarded=params.token is not None,
                       counters=commands.counters)


class RunObserver:
    """Per tick: one trace line per new identification (the estimate, and `robot_pose`: the
    filter's robot pose x_m, y_m, theta_rad in the map's frame), a live line every second, and a
    line on stderr for every new place the agent learns."""

    def __init__(self, loop: AgentLoop, clock, trace_path: str | None, live: bool):
        self.loop = loop
        self.clock = clock
        self.start_us = clock.now_us()
        self.trace = Path(trace_path).open("w", encoding="utf-8") if trace_path else None
        self.live = live
        self._identifications = -1
        self._last_line_us = self.start_us
        self._learned = len(loop.events.learned)

    def __call__(self) -> None:
        now = self.clock.now_us()
        t_s = (now - self.start_us) / 1e6
        count = self.loop.pipeline.counters.identifications
        if self.trace is not None and count != self._identifications:
            self._identifications = count
            self.trace.write(trace_line(t_s, self.loop.estimate, self.loop.pipeline.mapper.robot_pose()))
        for env_id, name in self.loop.events.learned[self._learned:]:
            print(f"envid: learned a new place at t={t_s:.1f} s: environment {env_id} {name!r} "
                  f"({len(self.loop.pipeline.mapper.landmark_ids)} landmarks)", file=sys.stderr, flush=True)
        self._learned = len(self.loop.events.learned)
        if self.live and now - self._last_line_us >= 1_000_000:
            self._last_line_us = now
            print(live_line(t_s, self.loop), flush=True)

    def close(self) -> None:
        if self.trace is not None:
            self.trace.close()


def drive(args: argparse.Namespace, loop: AgentLoop, clock, stop=None) -> int:
    """Run the loop with the tracing and live-line hooks the options ask for, until the duration,
    a signal or `stop()`; returns ticks run."""
    observer = RunObserver(loop, clock, args.trace, getattr(args, "live", False))
    until = observer.start_us + int(args.duration_s * 1e6) if args.duration_s else None
    loop.tick_hooks.append(observer)
    try:
        loop.run(until_us=until, stop=stop)
    finally:
        observer.close()
    return loop.stats.ticks


def live_line(t_s: float, loop: AgentLoop) -> str:
    """One line of `--live`: the answer and the probability that it is right (`unknown` with the
    probability of a new place, never a bare confidence), the map filter's consistency, and where
    an identified room differs from its stored map."""
    e = loop.estimate
    env = e.env_name if e.state == "identified" else "-"
    changed = f"  changed={len(e.changed_landmarks)} ({' '.join(e.changed_landmarks)})" if e.changed else ""
    c = loop.pipeline.mapper.consistency()
    return (f"t={t_s:7.1f}s  landmarks={len(loop.pipeline.mapper.landmark_ids):2d}  state={e.state:<10} "
            f"env={env:<16} {estimate_summary(e)}  filter={c.state}{changed}")


def finish(args: argparse.Namespace, loop: AgentLoop, ticks: int) -> int:
    if args.save_map:
        save_map_yaml(loop.pipeline.current_map("final"), args.save_map)
    status = {**loop.status(), "ticks": ticks, "learned": loop.events.learned,
              "loop": loop.stats.summary(), "pipeline": vars(loop.pipeline.counters),
              "link": vars(loop.link.health())}
    if isinstance(loop.link, RobotTimeLink):
        status["robot_time"] = {"silences": loop.link.silences, "stamp_jumps": loop.link.stamp_jumps,
                                "rebases": loop.link.rebases, "ended": loop.link.ended}
    if args.json:
        print(json_text(status, default=str))
    else:
        e = loop.estimate
        print(f"final: {e.state} {e.env_name or '-'} confidence {e.confidence:.3f}; "
              f"{len(loop.pipeline.mapper.landmark_ids)} landmarks; {ticks} ticks", file=sys.stderr)
    loop.close()
    loop.link.close()
    loop.db.close()
    return 0

