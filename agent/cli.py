"""The `envid` command line: the one composition root that builds drivers and hands them on.

Each subcommand lives in its own module under agent/commands/ and exposes
`register(subparsers)`; add a module to COMMANDS to add a subcommand.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from agent import __version__
from agent.errors import EnvidError

COMMANDS = (
    "agent.commands.bench",
    "agent.commands.db",
    "agent.commands.identify",
    "agent.commands.dataset",
    "agent.commands.emulator",
    "agent.commands.run",
    "agent.commands.replay",
    "agent.commands.demo",
    "agent.commands.detect",
    "agent.commands.eval",
    "agent.commands.calibrate",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="envid",
        description="Tell which previously mapped environment a robot is in, and how sure it is.",
    )
    parser.add_argument("--version", action="version", version=f"envid {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMANDS:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.run(args) or 0)
    except EnvidError as exc:
        print(f"envid: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        # The reader went away (`envid ... | head`): stop quietly, as command-line tools do.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
