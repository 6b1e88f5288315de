"""`envid emulator`: run the software robot on a link, as firmware would.

It starts at once and keeps sending (odometry, head state, frames or observations,
exploration status, heartbeats) whether or not an agent listens, and logs the agent's
identification results. With `--link pty` it opens a new pseudo-terminal and prints its
path (`pty: /dev/pts/N`) for the agent to open; `--pty-symlink PATH` also links that
path to a fixed name. Time is simulated (as fast as the link takes the bytes) unless
`--realtime` paces it to the wall clock. A simulated run first waits (up to
`--wait-for-agent` real seconds) for the agent's first heartbeat, so that it does not race
through the run before an agent in another process has opened the link; a real-time run
starts at once, as firmware does. In simulated time a write waits for an attached agent as
long as it takes to read (back-pressure: nothing is lost to a busy machine, so a seed fixes
every byte), and at the end the robot says it powers off and waits (again up to
`--wait-for-agent`) for the agent to let go of the link. In real time bytes nobody reads are
dropped, as on a serial line.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import os
import sys
from collections.abc import Callable
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any, TextIO

from agent.config_files import world_file
from agent.errors import ConfigError, EnvidError
from agent.models.robot_profile import load_robot_profile
from agent.models.world import load_world
from agent.runtime.json_text import json_text, versioned


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("emulator", help="run the software robot on a link",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--world", required=True, metavar="W",
                   help="world file, or the name of one in configs/worlds (e.g. aibo_place_a)")
    p.add_argument("--link", default="pty", metavar="ADDRESS",
                   help="link address: pty (default), /dev/DEVICE[:BAUD], udpin:/udpout:HOST:PORT, "
                        "tcp:/tcpin:HOST:PORT or a pyserial URL")
    p.add_argument("--robot", metavar="P",
                   help="robot profile name or file (default: the world's, else aibo)")
    p.add_argument("--config", metavar="FILE", help="emulator settings (YAML, see configs/README.md)")
    p.add_argument("--realtime", action="store_true", help="pace to the wall clock (default: simulated)")
    p.add_argument("--seed", type=int, metavar="N", help="seed of every random source")
    p.add_argument("--mode", choices=("frames", "observations"),
                   help="send camera frames (default) or smart-camera landmark observations")
    p.add_argument("--exploration", choices=("landmarks", "waypoints"),
                   help="visit each landmark until all are seen (default), or walk the world's waypoints")
    p.add_argument("--duration-s", type=float, metavar="S", help="stop after S seconds of emulator time")
    p.add_argument("--wait-for-agent", type=float, metavar="S",
                   help="wait up to S real seconds for the agent's first heartbeat before the clock "
                        "starts, then run anyway (default: 30 when simulated, 0 with --realtime)")
    p.add_argument("--pty-symlink", metavar="PATH", help="with --link pty: symlink PATH to the pty")
    p.add_argument("--json", action="store_true", help="print one JSON object of run statistics at the end")
    p.add_argument("--true-path", metavar="FILE.csv",
                   help="write the robot's true pose at every odometry tick (CSV: stamp_s,x_m,y_m,theta_rad; "
                        "the world's frame, stamps as on the wire)")
    p.add_argument("-v", "--verbose", action="store_true", help="log every identification result")
    faults = p.add_argument_group("fault injection")
    faults.add_argument("--byte-loss", type=float, metavar="PCT", help="percent of bytes lost")
    faults.add_argument("--loss-burst", type=int, metavar="BYTES",
                        help="bytes are lost in runs of this length (default 1: single bytes)")
    faults.add_argument("--corrupt-bytes", type=float, metavar="PCT", help="percent of bytes corrupted")
    faults.add_argument("--latency-ms", type=float, metavar="MS", help="link latency")
    faults.add_argument("--jitter-ms", type=float, metavar="MS", help="extra latency, uniform in [0, MS]")
    faults.add_argument("--outage", action="append", metavar="START:END",
                        help="link outage from START to END seconds (repeatable)")
    faults.add_argument("--drop-frames", type=float, metavar="PCT", help="percent of camera frames dropped")
    faults.add_argument("--corrupt-frames", type=float, metavar="PCT",
                        help="percent of camera frames corrupted")
    faults.add_argument("--reboot-at", type=float, metavar="S",
                        help="reboot the firmware S seconds into the run (its clock and odometry restart at 0)")
    lies = p.add_argument_group("odometry that lies (true error unlike the profile's model; "
                                "more keys under odometry_faults in --config)")
    lies.add_argument("--odometry-noise-scale", type=float, metavar="K",
                      help="every sigma of the profile's odometry error times K (e.g. 0.5 to 4)")
    lies.add_argument("--scale-drift", type=float, metavar="F",
                      help="odometry scale error as a random walk: sigma F (a fraction) per sqrt(minute)")
    lies.add_argument("--heading-drift-deg-s", type=float, metavar="D",
                      help="heading-rate bias as a random walk: sigma D deg/s per sqrt(minute)")
    lies.add_argument("--slips-per-min", type=float, metavar="R",
                      help="slip bursts per minute of motion (translation cut, yaw added)")
    p.set_defaults(run=run)


def _outage(text: str) -> tuple[float, float]:
    start, sep, end = text.partition(":")
    try:
        window = (float(start), float(end))
    except ValueError:
        window = (-1.0, -1.0)
    if not sep or not 0.0 <= window[0] < window[1]:
        raise ConfigError("--outage", text, "expected START:END seconds with 0 <= START < END")
    return window


def _percent(flag: str, value: float | None) -> float | None:
    if value is not None and not 0.0 <= value <= 100.0:
        raise ConfigError(flag, str(value), "expected a percentage in [0, 100]")
    return value


def _seconds(flag: str, value_ms: float | None) -> float | None:
    if value_ms is not None and not 0.0 <= value_ms < 1e9:
        raise ConfigError(flag, str(value_ms), "expected a non-negative number of milliseconds")
    return None if value_ms is None else value_ms / 1e3


def _non_negative(flag: str, value: float | None) -> float | None:
    if value is not None and not 0.0 <= value < 1e9:
        raise ConfigError(flag, str(value), "expected a number >= 0")
    return value


def _pose_writer(out: TextIO) -> Callable[[int, tuple[float, float, float]], None]:
    """The emulator's true_pose_sink for --true-path: a CSV header, then one line per tick."""
    out.write("stamp_s,x_m,y_m,theta_rad\n")

    def write(stamp_us: int, pose: tuple[float, float, float]) -> None:
        out.write(f"{stamp_us / 1e6:.3f},{pose[0]:.4f},{pose[1]:.4f},{pose[2]:.4f}\n")

    return write


def build_config(args: argparse.Namespace):
    """The emulator config: the --config file (or defaults), then the flags given."""
    from drivers.emulator.scenario import EmulatorConfig, load_emulator_config

    config = load_emulator_config(args.config) if args.config else EmulatorConfig()
    if args.seed is not None and args.seed < 0:
        raise ConfigError("--seed", str(args.seed), "expected a whole number >= 0")
    if args.reboot_at is not None and not 0 < args.reboot_at < 1e9:
        raise ConfigError("--reboot-at", str(args.reboot_at), "expected a positive number of seconds")
    top = {k: v for k, v in (("seed", args.seed), ("mode", args.mode), ("exploration", args.exploration),
                             ("reboot_at_s", args.reboot_at)) if v is not None}
    link: dict[str, Any] = {k: v for k, v in (
        ("loss_pct", _percent("--byte-loss", args.byte_loss)),
        ("burst_bytes", None if args.loss_burst is None else max(1, args.loss_burst)),
        ("corrupt_pct", _percent("--corrupt-bytes", args.corrupt_bytes)),
        ("latency_s", _seconds("--latency-ms", args.latency_ms)),
        ("jitter_s", _seconds("--jitter-ms", args.jitter_ms)),
        ("outages_s", None if not args.outage else tuple(_outage(o) for o in args.outage)),
    ) if v is not None}
    frames: dict[str, Any] = {k: v for k, v in (("drop_pct", _percent("--drop-frames", args.drop_frames)),
                                ("corrupt_pct", _percent("--corrupt-frames", args.corrupt_frames)))
              if v is not None}
    heading_drift = _non_negative("--heading-drift-deg-s", args.heading_drift_deg_s)
    lies: dict[str, Any] = {k: v for k, v in (
        ("noise_scale", _non_negative("--odometry-noise-scale", args.odometry_noise_scale)),
        ("scale_drift_per_sqrt_min", _non_negative("--scale-drift", args.scale_drift)),
        ("heading_drift_rad_s_per_sqrt_min", None if heading_drift is None else math.radians(heading_drift)),
        ("slips_per_min", _non_negative("--slips-per-min", args.slips_per_min)),
    ) if v is not None}
    return replace(config, **top, link_faults=replace(config.link_faults, **link),
                   frame_faults=replace(config.frame_faults, **frames),
                   odometry_faults=replace(config.odometry_faults, **lies))


def run(args: argparse.Namespace) -> int:
    from drivers.clock import MonotonicClock
    from drivers.emulator.clock import SimClock
    from drivers.emulator.firmware import open_robot_link
    from drivers.emulator.runner import Emulator

    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, stream=sys.stderr,
                        format="%(asctime)s %(name)s: %(message)s")
    if args.duration_s is not None and not 0 < args.duration_s < 1e9:
        raise ConfigError("--duration-s", str(args.duration_s), "expected a positive number of seconds")
    world = load_world(world_file(args.world))
    profile = load_robot_profile(args.robot or world.robot or "aibo")
    config = build_config(args)
    clock = MonotonicClock(from_zero=True) if args.realtime else SimClock()
    try:
        true_path = Path(args.true_path).open("w", encoding="utf-8") if args.true_path else None
    except OSError as exc:
        raise EnvidError(f"cannot write --true-path {args.true_path}: {exc.strerror or exc}") from exc
    link = open_robot_link(args.link, clock, config, simulated=not args.realtime)
    symlink = None
    try:
        peer = getattr(link, "peer_path", None)
        if peer:
            print(f"pty: {peer}", flush=True)
            if args.pty_symlink:
                symlink = Path(args.pty_symlink)
                with contextlib.suppress(FileNotFoundError):
                    symlink.unlink()
                try:
                    os.symlink(peer, symlink)
                except OSError as exc:
                    raise EnvidError(f"cannot create symlink {symlink}: {exc.strerror or exc}") from exc
        emulator = Emulator(world, profile, config, link, clock)
        if true_path is not None:
            emulator.true_pose_sink = _pose_writer(true_path)
        wait_s = args.wait_for_agent if args.wait_for_agent is not None else (0.0 if args.realtime else 30.0)
        if wait_s > 0 and not emulator.wait_for_agent(wait_s, quiet=not args.realtime):
            logging.getLogger("envid.emulator").warning(
                "no agent heartbeat on %s within %g s; running anyway", args.link, wait_s)
        try:
            emulator.run(args.duration_s)
            emulator.power_off(0.0 if args.realtime else wait_s)
        finally:
            if args.json:
                print(json_text(versioned({"world": world.name, "robot": profile.name, "mode": config.mode,
                                           "seed": config.seed, **asdict(emulator.stats())})), flush=True)
    finally:
        link.close()
        if true_path is not None:
            true_path.close()
        if symlink is not None:
            with contextlib.suppress(OSError):
                symlink.unlink()
    return 0
