"""The console command set: one text line in, reply lines out, the last one `OK` or `ERR <reason>`.

The port (serial, pty, TCP) lives in drivers/console.py; this module only interprets lines and
acts on the agent loop. A malformed or unknown command changes nothing. When a console token is
configured, state-changing commands need `auth TOKEN` first on that connection.
"""

from __future__ import annotations

import json
import shlex
from collections.abc import Callable
from dataclasses import dataclass

from agent import __version__
from agent.errors import EnvidError
from agent.ports import MAX_LINE_CHARS, ConsoleSession
from agent.runtime.loop import AgentLoop
from agent.runtime.map_yaml import save_map_yaml
from agent.runtime.settings import get_setting, with_setting


@dataclass(frozen=True)
class _Command:
    usage: str
    help: str
    changes_state: bool
    run: Callable[[AgentLoop, list[str]], list[str]]
    arity: tuple[int, int]


class ConsoleCommands:
    """Interprets console lines for one agent loop."""

    def __init__(self, loop: AgentLoop):
        self.loop = loop
        self.commands: dict[str, _Command] = {
            "help": _Command("help", "list the commands", False, self._help, (0, 0)),
            "status": _Command("status", "the current decision, as JSON", False, _status, (0, 0)),
            "envs": _Command("envs", "the stored environments", False, _envs, (0, 0)),
            "env": _Command("env show ID|NAME", "one stored environment's landmarks", False, _env, (2, 2)),
            "learn": _Command("learn [NAME]", "store the current map as a new environment", True, _learn,
                              (0, 1)),
            "forget": _Command("forget ID|NAME", "delete a stored environment", True, _forget, (1, 1)),
            "reset": _Command("reset", "start a new map (the robot was carried elsewhere)", True, _reset,
                              (0, 0)),
            "get": _Command("get SECTION.KEY", "a setting's value", False, _get, (1, 1)),
            "set": _Command("set SECTION.KEY VALUE", "change a setting (validated)", True, _set, (2, 2)),
            "stats": _Command("stats", "loop timing, link and pipeline counters, as JSON", False, _stats,
                              (0, 0)),
            "save-map": _Command("save-map FILE", "write the current map as YAML", True, _save_map, (1, 1)),
            "version": _Command("version", "envid's version", False, _version, (0, 0)),
            "auth": _Command("auth TOKEN", "unlock state-changing commands on this connection", False,
                             _no_op, (1, 1)),
        }

    def handle(self, line: str, session: ConsoleSession) -> list[str]:
        """Reply lines for one command line; never raises."""
        if len(line) > MAX_LINE_CHARS:
            return [f"ERR line longer than {MAX_LINE_CHARS} characters"]
        if any(not ch.isprintable() for ch in line):
            return ["ERR not a text command"]
        try:
            words = shlex.split(line)
        except ValueError as exc:
            return [f"ERR {exc}"]
        if not words:
            return ["OK"]
        name, args = words[0].lower(), words[1:]
        command = self.commands.get(name)
        if command is None:
            return [f"ERR unknown command {name!r}; try help"]
        lo, hi = command.arity
        if not lo <= len(args) <= hi or (name == "env" and args[0] != "show"):
            return [f"ERR usage: {command.usage}"]
        token = self.loop.config.console.token
        if name == "auth":
            session.authenticated = token is None or args[0] == token
            return ["OK"] if session.authenticated else ["ERR wrong token"]
        if command.changes_state and token is not None and not session.authenticated:
            return ["ERR authentication needed: auth TOKEN"]
        try:
            return [*command.run(self.loop, args), "OK"]
        except EnvidError as exc:
            return [f"ERR {_one_line(str(exc))}"]
        except (KeyError, ValueError, OSError) as exc:
            return [f"ERR {_one_line(str(exc))}"]

    def _help(self, loop: AgentLoop, args: list[str]) -> list[str]:
        return [f"{c.usage:<24} {c.help}" for c in self.commands.values()]


def _one_line(text: str) -> str:
    return " ".join(text.split())


def _key(text: str) -> int | str:
    return int(text) if text.isdigit() else text


def _status(loop: AgentLoop, args: list[str]) -> list[str]:
    return [json.dumps(loop.status())]


def _envs(loop: AgentLoop, args: list[str]) -> list[str]:
    return [f"{r.env_id} {r.name} {r.n_landmarks} {r.source}" for r in loop.db.records()]


def _env(loop: AgentLoop, args: list[str]) -> list[str]:
    m = loop.db.get(_key(args[1]))
    return [f"{lid} {x:.3f} {y:.3f}" for lid, (x, y) in zip(m.ids, m.means_m, strict=True)]


def _learn(loop: AgentLoop, args: list[str]) -> list[str]:
    env_id, name = loop.learn(args[0] if args else None)
    return [f"learned {env_id} {name}"]


def _forget(loop: AgentLoop, args: list[str]) -> list[str]:
    loop.forget(_key(args[0]))
    return []


def _reset(loop: AgentLoop, args: list[str]) -> list[str]:
    loop.reset()
    return []


def _get(loop: AgentLoop, args: list[str]) -> list[str]:
    return [json.dumps(get_setting(loop.config, args[0]))]


def _set(loop: AgentLoop, args: list[str]) -> list[str]:
    loop.set_config(with_setting(loop.config, args[0], args[1]))
    return [json.dumps(get_setting(loop.config, args[0]))]


def _stats(loop: AgentLoop, args: list[str]) -> list[str]:
    health = loop.link.health()
    counters = vars(loop.pipeline.counters)
    events = {"link_outages": loop.events.link_outages, "link_restored": loop.events.link_restored,
              "learned": len(loop.events.learned), "published": loop.events.published,
              "database_errors": loop.events.database_errors, "step_errors": loop.events.step_errors,
              "last_step_error": loop.events.last_step_error}
    admission = {"tentative": loop.pipeline.admission.tentative, **vars(loop.pipeline.admission.counters)}
    return [json.dumps({"loop": loop.stats.summary(), "link": vars(health), "pipeline": counters,
                        "events": events, "map": vars(loop.pipeline.mapper.health()), "admission": admission},
                       default=str)]


def _save_map(loop: AgentLoop, args: list[str]) -> list[str]:
    current = loop.pipeline.current_map("current")
    save_map_yaml(current, args[0])
    return [f"wrote {len(current)} landmarks to {args[0]}"]


def _version(loop: AgentLoop, args: list[str]) -> list[str]:
    return [f"envid {__version__}"]


def _no_op(loop: AgentLoop, args: list[str]) -> list[str]:
    return []
