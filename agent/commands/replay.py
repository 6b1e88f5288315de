"""`envid replay LOG.tlog`: play a recorded MAVLink telemetry log through the agent, as fast as possible.

The log's messages go through the same link codec and the same pipeline as live data, on the
robot's message time, so a replay reaches the decision the live run reached. A replay only
reads the database (which must exist) unless `--learn` is given: then a new place is stored
in it as in a live run, and a missing database is created.
"""

from __future__ import annotations

import argparse
import time

from agent.commands.progress import Progress
from agent.commands.run import RunObserver, add_agent_options, build_loop, finish, report_database
from drivers.link import open_link
from drivers.robot_time import RobotTimeLink, StampClock
from drivers.tlog import TlogTransport


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("replay", help="replay a recorded MAVLink log (tlog) through the agent",
                       description=__doc__)
    p.add_argument("log", metavar="LOG.tlog")
    add_agent_options(p)
    p.add_argument("--learn", action="store_true",
                   help="store a new place in the database when exploration ends, creating the database "
                        "if missing (default: only read it)")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    transport = TlogTransport(args.log)
    stamps = StampClock()
    link = RobotTimeLink(open_link(lambda: transport, stamps), stamps, time.monotonic, silence_s=0.0)
    loop = build_loop(args, link, link, learn=args.learn)
    report_database(loop)
    started = time.monotonic()
    progress = Progress("replay")
    loop.tick_hooks.append(
        lambda: progress.show(f"{transport.messages} messages, robot time {link.now_us() / 1e6:.1f} s"))
    observer = RunObserver(loop, link, args.trace, live=False)
    loop.tick_hooks.append(observer)
    try:
        loop.run(stop=lambda: transport.exhausted and not link.pending)
    finally:
        observer.close()
    progress.close(f"{transport.messages} messages in {time.monotonic() - started:.1f} s")
    return finish(args, loop, loop.stats.ticks)


