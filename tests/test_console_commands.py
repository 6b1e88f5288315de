"""The console command set: every reply ends with OK or ERR, bad input changes nothing."""

import json
from dataclasses import replace

import pytest

from agent.commands.run import live_line
from agent.ports import ConsoleSession
from agent.runtime.console_commands import ConsoleCommands
from agent.runtime.envdb import EnvDatabase
from agent.runtime.loop import AgentLoop
from agent.runtime.settings import load_agent_config, with_setting
from tests.fake_link import FakeLink, SteppedClock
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
    status = json.loads(ask(commands, "status")[0])
    assert status["state"] == "identified" and status["env"] == "sdr4x-e" and status["landmarks"] == 6
    assert len(ask(commands, "envs")) == 11
    assert ask(commands, "env show sdr4x-a")[0].startswith("RGB ")
    assert ask(commands, "get identify.max_score") == ["6.0", "OK"]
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


def test_status_and_live_line_name_the_landmarks_of_a_changed_room(tmp_path):
    """The stored map of sdr4x-e has GBY 1 m from where the robot finds it. Six landmarks are too
    few for the default trimming (outlier_min_inliers), so this room's agent allows it."""
    room = WORLDS["e"]
    moved = tuple(replace(lm, y_m=lm.y_m - 1.0) if lm.landmark_id == "GBY" else lm for lm in room.landmarks)
    db = EnvDatabase(tmp_path / "envs.db")
    db.store(replace(room, landmarks=moved).as_map(0.05))
    db.store(WORLDS["a"].as_map(0.05))
    config = with_setting(load_agent_config(), "identify.outlier_min_inliers", "3")
    link, clock = FakeLink(), SteppedClock()
    loop = AgentLoop(config, PROFILE, link, clock, db, stopwatch=Stopwatch())
    drive(loop, link, clock, room, 9, 15.0)
    status = json.loads(ask(ConsoleCommands(loop), "status")[0])
    assert status["state"] == "identified" and status["env"] == "sdr4x-e"
    assert (status["changed"], status["n_changed"], status["changed_landmarks"]) == (True, 1, ["GBY"])
    assert live_line(15.0, loop).endswith("changed=1 (GBY)")
    assert link.estimates[-1][1].changed_landmarks == ("GBY",)  # what the ENV message is built from
