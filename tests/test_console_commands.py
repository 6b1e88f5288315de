"""The console command set: every reply ends with OK or ERR, bad input changes nothing."""

import json
import re
import shutil
from dataclasses import replace

import pytest

from agent.commands.run import live_line
from agent.errors import ConfigError, DatabaseError
from agent.ports import ConsoleSession
from agent.runtime import console_commands
from agent.runtime.console_commands import ConsoleCommands
from agent.runtime.envdb import EnvDatabase, name_problem
from agent.runtime.loop import AgentLoop
from agent.runtime.settings import ConsoleParams, config_from_data, load_agent_config, with_setting
from tests.fake_link import FakeLink, SteppedClock
from tests.schemas import check
from tests.test_loop import PROFILE, WORLDS, Stopwatch, drive, make_loop


@pytest.fixture
def console(tmp_path):
    loop, link, clock, _ = make_loop(tmp_path, WORLDS.values())
    drive(loop, link, clock, WORLDS["e"], 9, 15.0)
    return ConsoleCommands(loop), loop, tmp_path


def ask(commands, line, session=None):
    reply = commands.handle(line, session or ConsoleSession())
    assert reply[-1] == "OK" or reply[-1].startswith("ERR ")
    return reply


def test_read_only_commands(console):
    commands, _, _ = console
    status = check("status", json.loads(ask(commands, "status")[0]))
    assert status["state"] == "identified" and status["env"] == "sdr4x-e" and status["n_mapped"] == 6
    assert len(ask(commands, "envs")) == 11
    assert ask(commands, "env show sdr4x-a")[0].startswith("RGB ")
    assert ask(commands, "get identify.max_score") == ["null", "OK"]
    assert ask(commands, "get identify.accept_posterior") == ["0.95", "OK"]
    assert ask(commands, "version")[0].startswith("envid ")
    assert json.loads(ask(commands, "stats")[0])["loop"]["ticks"] > 0
    assert any(line.startswith("learn [NAME]") for line in ask(commands, "help"))
    assert ask(commands, "") == ["OK"]


def configure(loop, key, value):
    loop.set_config(with_setting(loop.config, key, value))


def test_state_changing_commands(console):
    commands, loop, tmp_path = console
    assert ask(commands, "set identify.min_ratio 3") == ["3.0", "OK"]
    assert loop.config.identify.min_ratio == 3.0
    configure(loop, "console.map_folder", str(tmp_path / "maps"))
    assert ask(commands, "save-map now.yaml")[-1] == "OK"
    assert (tmp_path / "maps" / "now.yaml").exists()
    assert ask(commands, "learn kitchen")[0].startswith("learned 11 kitchen")
    assert ask(commands, "forget kitchen") == ["OK"]
    assert ask(commands, "reset") == ["OK"]
    assert loop.pipeline.current_map().ids == ()


@pytest.mark.parametrize("line", [
    "fly", "env show", "env list 3", "get", "get identify", "get nope.key", "set identify.max_score -1",
    "set identify.max_score [", "forget no-such-env", "learn a b", "status extra", "x" * 300,
    "\x00\x01\x02garbage", "learn 'unterminated", "save-map /proc/forbidden/x.yaml",
])
def test_malformed_input_is_an_error_and_changes_nothing(console, line):
    commands, loop, _ = console
    before = (loop.config, loop.db.revision, loop.pipeline.current_map().ids)
    reply = ask(commands, line)
    assert reply[-1].startswith("ERR ") and len(reply) == 1
    assert (loop.config, loop.db.revision, loop.pipeline.current_map().ids) == before


def test_a_token_guards_state_changes(console):
    commands, loop, _ = console
    configure(loop, "console.token", "s3cret")
    session = ConsoleSession()
    assert ask(commands, "reset", session) == ["ERR authentication needed: auth TOKEN"]
    assert ask(commands, "status", session)[-1] == "OK"
    assert ask(commands, "auth wrong", session) == ["ERR wrong token"]
    assert ask(commands, "auth s3cret", session) == ["OK"]
    assert ask(commands, "reset", session) == ["OK"]
    assert ask(commands, "reset", ConsoleSession())[0].startswith("ERR")


@pytest.mark.parametrize("line", ["get console.token", "get console.__dict__", "get console.__class__",
                                  "get identify.__dict__"])
def test_secrets_are_never_shown(console, line):
    commands, loop, _ = console
    configure(loop, "console.token", "s3cret")
    session = ConsoleSession()
    assert ask(commands, "auth s3cret", session) == ["OK"]
    reply = ask(commands, line, session)
    assert len(reply) == 1 and reply[0].startswith("ERR ") and "s3cret" not in reply[0]


@pytest.mark.parametrize("token", [None, "s3cret"])
@pytest.mark.parametrize("line", ["set console.token mine", "set console.token null",
                                  "set console.auth_free_tries 1000", "set console.map_folder /"])
def test_the_console_never_changes_its_own_guards(console, token, line):
    """Neither an unauthenticated client (no token yet) nor anyone else can set the token or lift a limit."""
    commands, loop, _ = console
    if token:
        configure(loop, "console.token", token)
    session = ConsoleSession()
    ask(commands, f"auth {token}", session)
    before = loop.config.console
    assert ask(commands, line, session)[0].startswith("ERR ")
    assert loop.config.console == before


def test_the_token_is_compared_in_constant_time(console, monkeypatch):
    commands, loop, _ = console
    configure(loop, "console.token", "s3cret")
    seen = []
    monkeypatch.setattr(console_commands.hmac, "compare_digest", lambda a, b: seen.append((a, b)) or a == b)
    assert ask(commands, "auth s3cret") == ["OK"] and ask(commands, "auth s3") == ["ERR wrong token"]
    assert len(seen) == 2 and {len(x) for pair in seen for x in pair} == {32}  # lengths tell nothing


def test_failed_tries_back_off_per_connection_doubling(console):
    commands, loop, _ = console
    configure(loop, "console.token", "s3cret")
    clock, params = loop.clock, loop.config.console
    session = ConsoleSession()
    for _ in range(params.auth_free_tries):
        assert ask(commands, "auth wrong", session) == ["ERR wrong token"]
    assert ask(commands, "auth s3cret", session)[0].startswith("ERR too many failed tries")
    assert commands.counters.auth_locked == 1 and not session.authenticated
    assert ask(commands, "reset", ConsoleSession()) == ["ERR authentication needed: auth TOKEN"]
    clock.t_us += int(params.auth_lockout_s * 1e6)
    assert ask(commands, "auth wrong", session) == ["ERR wrong token"]  # one more: twice as long
    clock.t_us += int(params.auth_lockout_s * 1e6)
    assert ask(commands, "auth s3cret", session)[0].startswith("ERR too many failed tries")
    clock.t_us += int(params.auth_lockout_s * 1e6)
    assert ask(commands, "auth s3cret", session) == ["OK"]
    assert ask(commands, "auth wrong", session) == ["ERR wrong token"]  # success started afresh
    assert ask(commands, "auth s3cret", session) == ["OK"]
    counters = json.loads(ask(commands, "stats")[0])["console"]
    assert counters["auth_failed"] == params.auth_free_tries + 2 and counters["auth_ok"] == 2
    assert counters["auth_locked"] == 2 and counters["unauthorised"] == 1


def test_failed_tries_back_off_for_all_connections_together(console):
    """A new connection per try does not escape the back-off."""
    commands, loop, _ = console
    configure(loop, "console.token", "s3cret")
    params = loop.config.console
    allowed = params.auth_free_tries * params.max_clients
    per_connection = params.auth_free_tries - 1  # never enough to lock one connection
    for _ in range(-(-allowed // per_connection)):
        session = ConsoleSession()
        for _ in range(per_connection):
            ask(commands, "auth wrong", session)
    assert ask(commands, "auth s3cret", ConsoleSession())[0].startswith("ERR too many failed tries")
    loop.clock.t_us += int(params.auth_lockout_max_s * 1e6)
    assert ask(commands, "auth s3cret", ConsoleSession()) == ["OK"]


def test_save_map_writes_only_into_the_map_folder(console):
    commands, loop, tmp_path = console
    assert ask(commands, "save-map now.yaml")[0] == "ERR save-map is off: set console.map_folder in the config"
    folder = tmp_path / "maps"
    configure(loop, "console.map_folder", str(folder))
    (folder / "sub").mkdir(parents=True)
    outside = tmp_path / "outside"
    outside.mkdir()
    (folder / "escape").symlink_to(outside)
    (folder / "link.yaml").symlink_to(outside / "target.yaml")
    shutil.copy(loop.db.path, folder / "copy.yaml")  # any SQLite file, whatever its name
    (folder / "live.yaml").hardlink_to(loop.db.path)
    for bad in ["../x.yaml", str(tmp_path / "abs.yaml"), "escape/x.yaml", "link.yaml", "copy.yaml",
                "live.yaml", "sub", "notes.txt", str(loop.db.path), "sub/../../x.yaml"]:
        reply = ask(commands, f"save-map {bad}")
        assert len(reply) == 1 and reply[0].startswith("ERR "), bad
    assert sorted(p.name for p in outside.iterdir()) == [] and not (tmp_path / "abs.yaml").exists()
    assert (folder / "copy.yaml").read_bytes().startswith(console_commands.SQLITE_HEADER)
    assert ask(commands, "save-map sub/now.yml")[-1] == "OK" and (folder / "sub" / "now.yml").exists()
    assert loop.db.records()  # the live database still opens and reads


def test_a_name_is_one_printable_line_everywhere_it_enters(console):
    commands, loop, _ = console
    for bad in ["kit\nchen", "kit\rchen", "tab\there", "esc\x1b[2J", "nel\x85", "ls\u2028"]:
        assert name_problem(bad) is not None
        with pytest.raises(DatabaseError, match="printable"):
            loop.db.store(loop.pipeline.current_map(), name=bad)
        with pytest.raises(DatabaseError, match="printable"):
            loop.db.rename(1, bad)
    assert name_problem("kitchen 2") is None and name_problem("küche") is None
    assert ask(commands, "learn 'kit\\nchen'")[0].startswith("learned ")  # shlex keeps the backslash


def test_the_shipped_console_section_holds_the_defaults():
    assert load_agent_config().console == ConsoleParams()


@pytest.mark.parametrize(("section", "key"), [
    ({"token": ""}, "console.token"), ({"max_clients": 0}, "console.max_clients"),
    ({"idle_timeout_s": 0}, "console.idle_timeout_s"), ({"auth_free_tries": 0}, "console.auth_free_tries"),
    ({"auth_lockout_s": 10, "auth_lockout_max_s": 5}, "console.auth_lockout_max_s"),
    ({"map_folder": 3}, "console.map_folder"), ({"tokn": "x"}, "console.tokn"),
])
def test_console_settings_are_validated(section, key):
    with pytest.raises(ConfigError, match=re.escape(key)):
        config_from_data({"console": section}, "agent.yaml")


def test_status_and_live_line_name_the_landmarks_of_a_changed_room(tmp_path):
    """The stored map of sdr4x-e has GBY 1 m from where the robot finds it. With six landmarks one
    changed one is only told from a twin room where twins are rare (a calibrated database of
    rooms that are not alike: a small identify.twin_prior)."""
    room = WORLDS["e"]
    moved = tuple(replace(lm, y_m=lm.y_m - 1.0) if lm.landmark_id == "GBY" else lm for lm in room.landmarks)
    db = EnvDatabase(tmp_path / "envs.db")
    db.store(replace(room, landmarks=moved).as_map(0.05))
    db.store(WORLDS["a"].as_map(0.05))
    config = with_setting(load_agent_config(), "identify.twin_prior", "0.001")
    link, clock = FakeLink(), SteppedClock()
    loop = AgentLoop(config, PROFILE, link, clock, db, stopwatch=Stopwatch())
    drive(loop, link, clock, room, 9, 15.0)
    status = check("status", json.loads(ask(ConsoleCommands(loop), "status")[0]))
    assert status["state"] == "identified" and status["env"] == "sdr4x-e"
    assert (status["changed"], status["n_changed"], status["changed_landmarks"]) == (True, 1, ["GBY"])
    assert live_line(15.0, loop).endswith("changed=1 (GBY)")
    assert link.estimates[-1][1].changed_landmarks == ("GBY",)  # what the ENV message is built from
