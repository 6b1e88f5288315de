"""The console command set: one text line in, reply lines out, the last one `OK` or `ERR <reason>`.

The port (serial, pty, TCP) lives in drivers/console.py; this module only interprets lines and
acts on the agent loop. A malformed or unknown command changes nothing. When a console token is
configured, state-changing commands need `auth TOKEN` first on that connection; the token is
compared in constant time, and failed tries earn a back-off, per connection and for all
connections together (see ConsoleParams). Secrets are never shown, the console's own settings
are never changed from the console, and `save-map` writes only into `console.map_folder`.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import shlex
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path, PurePath

from agent import __version__
from agent.errors import EnvidError
from agent.ports import MAX_LINE_CHARS, AuthBackoff, Clock, ConsoleCounters, ConsoleSession
from agent.runtime.json_text import json_text
from agent.runtime.loop import AgentLoop
from agent.runtime.map_yaml import save_map_yaml
from agent.runtime.settings import SECRET_SETTINGS, ConsoleParams, get_setting, with_setting

#: The first bytes of every SQLite database file: `save-map` never writes over one.
SQLITE_HEADER = b"SQLite format 3\x00"
MAP_SUFFIXES = (".yaml", ".yml")


@dataclass(frozen=True)
class _Command:
    usage: str
    help: str
    changes_state: bool
    run: Callable[[AgentLoop, list[str]], list[str]]
    arity: tuple[int, int]


class ConsoleCommands:
    """Interprets console lines for one agent loop.

    clock: times the auth back-off (default the loop's clock); counters: shared with the port.
    """

    def __init__(self, loop: AgentLoop, clock: Clock | None = None,
                 counters: ConsoleCounters | None = None):
        self.loop = loop
        self.clock = clock if clock is not None else loop.clock
        self.counters = counters if counters is not None else ConsoleCounters()
        self.backoff = AuthBackoff()  # all connections' failures together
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
            "stats": _Command("stats", "loop timing, link, pipeline and console counters, as JSON", False,
                              self._stats, (0, 0)),
            "save-map": _Command("save-map FILE", "write the current map as YAML into the map folder", True,
                                 _save_map, (1, 1)),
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
            return self._auth(args[0], token, session)
        if command.changes_state and token is not None and not session.authenticated:
            self.counters.unauthorised += 1
            return ["ERR authentication needed: auth TOKEN"]
        try:
            return [*command.run(self.loop, args), "OK"]
        except EnvidError as exc:
            return [f"ERR {_one_line(str(exc))}"]
        except (KeyError, ValueError, OSError) as exc:
            return [f"ERR {_one_line(str(exc))}"]

    def _auth(self, offered: str, token: str | None, session: ConsoleSession) -> list[str]:
        if token is None:
            session.authenticated = True
            return ["OK"]
        now_us = self.clock.now_us()
        wait_us = max(session.backoff.locked_until_us, self.backoff.locked_until_us) - now_us
        if wait_us > 0:
            self.counters.auth_locked += 1
            return [f"ERR too many failed tries; try again in {wait_us / 1e6:.1f} s"]
        if hmac.compare_digest(_digest(offered), _digest(token)):
            session.authenticated = True
            session.backoff = AuthBackoff()
            self.backoff = AuthBackoff()
            self.counters.auth_ok += 1
            return ["OK"]
        session.authenticated = False
        self.counters.auth_failed += 1
        params = self.loop.config.console
        _fail(session.backoff, now_us, params.auth_free_tries, params)
        _fail(self.backoff, now_us, params.auth_free_tries * params.max_clients, params)
        return ["ERR wrong token"]

    def _help(self, loop: AgentLoop, args: list[str]) -> list[str]:
        return [f"{c.usage:<24} {c.help}" for c in self.commands.values()]

    def _stats(self, loop: AgentLoop, args: list[str]) -> list[str]:
        health = loop.link.health()
        counters = vars(loop.pipeline.counters)
        events = {"link_outages": loop.events.link_outages, "link_restored": loop.events.link_restored,
                  "learned": len(loop.events.learned), "published": loop.events.published,
                  "database_errors": loop.events.database_errors,
                  "last_database_error": loop.events.last_database_error,
                  "step_errors": loop.events.step_errors, "last_step_error": loop.events.last_step_error,
                  "camera_skipped": loop.frames.skipped if loop.frames is not None else 0}
        admission = {"tentative": loop.pipeline.admission.tentative, **vars(loop.pipeline.admission.counters)}
        return [json.dumps({"loop": loop.stats.summary(), "link": vars(health), "pipeline": counters,
                            "events": events, "map": loop.pipeline.mapper.health().as_dict(),
                            "admission": admission, "console": vars(self.counters)}, default=str)]


def _digest(text: str) -> bytes:
    """Equal-length stand-ins for the compare, so that its time tells not even the token's length."""
    return hashlib.sha256(text.encode("utf-8")).digest()


def _fail(backoff: AuthBackoff, now_us: int, free_tries: int, params: ConsoleParams) -> None:
    """Count one failed try; from the `free_tries`-th on, lock for a time doubling with each."""
    backoff.failures += 1
    beyond = backoff.failures - free_tries
    if beyond >= 0:
        lock_s = min(params.auth_lockout_s * 2.0 ** min(beyond, 64), params.auth_lockout_max_s)
        backoff.locked_until_us = now_us + int(lock_s * 1e6)


def _one_line(text: str) -> str:
    return " ".join(text.split())


def _key(text: str) -> int | str:
    return int(text) if text.isdigit() else text


def _status(loop: AgentLoop, args: list[str]) -> list[str]:
    return [json_text(loop.status())]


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
    value = get_setting(loop.config, args[0])
    if args[0] in SECRET_SETTINGS:
        raise EnvidError(f"{args[0]} is a secret and is never shown")
    return [json.dumps(value)]


def _set(loop: AgentLoop, args: list[str]) -> list[str]:
    if args[0].partition(".")[0] == "console":
        # The token and the limits that guard the console itself: an attacker must not lift them.
        raise EnvidError(f"{args[0]} is read at start only; change it in the config file")
    loop.set_config(with_setting(loop.config, args[0], args[1]))
    return [json.dumps(get_setting(loop.config, args[0]))]


def _save_map(loop: AgentLoop, args: list[str]) -> list[str]:
    target = map_file_in(loop.config.console.map_folder, args[0], loop.db.path)
    current = loop.pipeline.current_map("current")
    save_map_yaml(current, target)
    return [f"wrote {len(current)} landmarks to {args[0]}"]


def map_file_in(folder: str | None, requested: str, db_path: Path) -> Path:
    """Where `save-map REQUESTED` may write: a .yaml file inside `folder`, reached without a
    symbolic link, that is neither the live database nor any SQLite file. Raises EnvidError."""
    if folder is None:
        raise EnvidError("save-map is off: set console.map_folder in the config")
    relative = PurePath(requested)
    if relative.anchor or ".." in relative.parts:
        raise EnvidError(f"{requested!r}: expected a path inside the map folder (not absolute, no ..)")
    if relative.suffix.lower() not in MAP_SUFFIXES:
        raise EnvidError(f"{requested!r}: expected a {' or '.join(MAP_SUFFIXES)} file name")
    root = Path(folder)
    root.mkdir(parents=True, exist_ok=True)
    root = root.resolve()
    target = root
    for part in relative.parts:
        target = target / part
        if target.is_symlink():
            raise EnvidError(f"{requested!r}: {part!r} is a symbolic link; save-map never follows one")
    if target == db_path.resolve() or (target.exists() and _is_sqlite(target)):
        raise EnvidError(f"{requested!r} is a database; save-map never writes over one")
    if target.exists() and not target.is_file():
        raise EnvidError(f"{requested!r}: exists and is not a regular file")
    return target


def _is_sqlite(path: Path) -> bool:
    if not path.is_file():
        return False  # a folder or a device: refused as not a regular file, never opened
    with path.open("rb") as f:
        return f.read(len(SQLITE_HEADER)) == SQLITE_HEADER


def _version(loop: AgentLoop, args: list[str]) -> list[str]:
    return [f"envid {__version__}"]


def _no_op(loop: AgentLoop, args: list[str]) -> list[str]:
    return []
