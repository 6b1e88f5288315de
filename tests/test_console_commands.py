"""The console command set: every reply ends with OK or ERR, bad input changes nothing."""

import json

import pytest

from agent.ports import ConsoleSession
from agent.runtime.console_commands import ConsoleCommands
from agent.runtime.settings import with_setting
from tests.test_loop import WORLDS, drive, make_loop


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
    status = json.loads(ask(commands, "status")[0])
    assert status["state"] == "identified" and status["env"] == "sdr4x-e" and status["landmarks"] == 6
    assert len(ask(commands, "envs")) == 11
    assert ask(commands, "env show sdr4x-a")[0].startswith("RGB ")
    assert ask(commands, "get identify.max_score") == ["null", "OK"]
    assert ask(commands, "get identify.accept_posterior") == ["0.95", "OK"]
    assert ask(commands, "version")[0].startswith("envid ")
    assert json.loads(ask(commands, "stats")[0])["loop"]["ticks"] > 0
    assert any(line.startswith("learn [NAME]") for line in ask(commands, "help"))
    assert ask(commands, "") == ["OK"]


def test_state_changing_commands(console):
    commands, loop, tmp_path = console
    assert ask(commands, "set identify.min_ratio 3") == ["3.0", "OK"]
    assert loop.config.identify.min_ratio == 3.0
    assert ask(commands, f"save-map {tmp_path / 'now.yaml'}")[-1] == "OK"
    assert (tmp_path / "now.yaml").exists()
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
    loop.set_config(with_setting(loop.config, "console.token", "s3cret"))
    session = ConsoleSession()
    assert ask(commands, "reset", session) == ["ERR authentication needed: auth TOKEN"]
    assert ask(commands, "status", session)[-1] == "OK"
    assert ask(commands, "auth wrong", session) == ["ERR wrong token"]
    assert ask(commands, "auth s3cret", session) == ["OK"]
    assert ask(commands, "reset", session) == ["OK"]
    assert ask(commands, "reset", ConsoleSession())[0].startswith("ERR")
