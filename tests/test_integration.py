"""Agent and emulator over a real pty, in simulated time (the paper's experiments, faults, console, replay)."""

from __future__ import annotations

import itertools
import json
import multiprocessing
import os
import select
import shutil
import subprocess
import sys
import tty

import pytest

from agent.models.world import load_world
from agent.runtime.envdb import EnvDatabase
from drivers.link import FIRMWARE_COMPONENT_ID
from drivers.tlog import TlogRecorder
from tests.calibrated import calibrate_database
from tests.conftest import REPO
from tests.pair import run_pair, world_path
from tests.schemas import check

AIBO = ("aibo_place_a", "aibo_place_b", "aibo_place_c")
SDR4X = tuple(f"sdr4x_{c}" for c in "abcdefghij")


def truth_db(path, worlds) -> None:
    """The worlds' true layouts, calibrated for their robot as a user would (`envid calibrate`)."""
    loaded = [load_world(world_path(w)) for w in worlds]
    with EnvDatabase(path) as db:
        for w in loaded:
            db.store(w.as_map(0.05))
        if len(loaded) >= 2:
            calibrate_database(db, loaded[0].robot)


@pytest.mark.parametrize("world", AIBO)
def test_aibo_places_are_identified_from_the_third_landmark(tmp_path, world):
    """(a) Camera frames at 176×144 from a slipping quadruped: undefined before two landmarks,
    right once three are mapped, and right to the end."""
    truth_db(tmp_path / "envs.db", AIBO)
    run = run_pair(world, tmp_path / "envs.db", seed=AIBO.index(world) + 1, duration_s=30.0)
    name = load_world(world_path(world)).name
    entries = run.timeline.entries
    assert all(e.state == "undefined" for _, n, e in entries if n < 2)
    third = next(t for t, n, _ in entries if n >= 3)
    lasting = run.timeline.first_lasting(name)
    assert lasting is not None, run.emulator_output[-500:]
    assert lasting[0] <= third + 1.0  # within one identification after the third landmark
    assert run.loop.estimate.confidence > 0.9
    assert run.loop.pipeline.counters.frames_detected > 500


def test_all_ten_sdr4x_maps_are_identified(tmp_path):
    """(b) The paper's second experiment with the smart-camera (observation) stream."""
    truth_db(tmp_path / "envs.db", SDR4X)
    for i, world in enumerate(SDR4X):
        run = run_pair(world, tmp_path / "envs.db", seed=20 + i, duration_s=30.0, mode="observations")
        e = run.loop.estimate
        assert e.state == "identified" and e.env_name == load_world(world_path(world)).name, (world, e)
        assert e.second_score >= 3 * e.score


def test_a_new_world_is_unknown_then_learned_then_found_again(tmp_path):
    """(c) sdr4x-a is not stored (its near twin e is): the site's operating point was fitted when
    all ten rooms were mapped, then a's map was removed."""
    truth_db(tmp_path / "envs.db", SDR4X)
    with EnvDatabase(tmp_path / "envs.db") as db:
        db.delete("sdr4x-a")
    first = run_pair("sdr4x_a", tmp_path / "envs.db", seed=5, duration_s=90.0, mode="observations",
                     learn_name="new-room")
    states = [e.state for _, n, e in first.timeline.entries if n >= 3]
    assert "unknown" in states and first.loop.pipeline.exploration_finished
    assert [name for _, name in first.loop.events.learned] == ["new-room"]
    second = run_pair("sdr4x_a", tmp_path / "envs.db", seed=6, duration_s=40.0, mode="observations")
    assert second.loop.estimate.state == "identified" and second.loop.estimate.env_name == "new-room"
    assert not second.loop.events.learned


def test_faults_are_survived_and_reported(tmp_path):
    """(d) 5% of bytes lost (in 256-byte runs, as a UART overrun loses them), a 5 s outage mid-run
    and 10% corrupt frames: the answer is still right, the loop never stops, the outage is reported."""
    truth_db(tmp_path / "envs.db", AIBO)
    run = run_pair("aibo_place_b", tmp_path / "envs.db", seed=3, duration_s=45.0,
                   emulator_args=("--byte-loss", "5", "--loss-burst", "256", "--corrupt-frames", "10",
                                  "--outage", "20:25"))
    loop = run.loop
    assert loop.estimate.state == "identified" and loop.estimate.env_name == "aibo-place-b"
    assert loop.events.link_outages >= 1 and loop.events.link_restored >= 1
    assert loop.pipeline.counters.frames_bad > 0
    times = [t for t, _, _ in run.timeline.entries]
    assert times[-1] >= 44.0 and max(b - a for a, b in itertools.pairwise(times)) < 1.5
    assert loop.link.health().bad_crc > 0


def test_console_session_over_a_pty(tmp_path):
    """(e) A scripted console session, garbage included, while the agent runs."""
    from agent.runtime.console_commands import ConsoleCommands
    from drivers.console import ConsolePort

    truth_db(tmp_path / "envs.db", SDR4X)
    script = [b"help\n", b"\xff\xfe\x00garbage\n", b"fly away\n", b"x" * 400 + b"\n", b"status\n",
              b"set identify.min_ratio 2.5\n", b"get identify.min_ratio\n", b"learn\n", b"version\n"]
    replies: list[str] = []
    state = {"fd": None, "port": None, "buffer": b""}

    def console(loop, t_s):
        if state["port"] is None:
            state["port"] = ConsolePort("pty", ConsoleCommands(loop).handle, loop.clock, max_clients=1,
                                        idle_timeout_s=60.0, guarded=False)
            loop.tick_hooks.insert(0, state["port"].poll)
            state["fd"] = os.open(state["port"].peer_path, os.O_RDWR | os.O_NOCTTY)
            tty.setraw(state["fd"])
        fd = state["fd"]
        while select.select([fd], [], [], 0)[0]:
            state["buffer"] += os.read(fd, 4096)
        # The script starts once the place is identified, then one line every half second.
        if loop.estimate.state == "identified" and "start" not in state:
            state["start"] = t_s
        if script and "start" in state and t_s - state["start"] > 0.5 * (9 - len(script)):
            os.write(fd, script.pop(0))

    run = run_pair("sdr4x_d", tmp_path / "envs.db", seed=8, duration_s=40.0, mode="observations",
                   before_tick=console)
    assert not script, "the place was not identified in time to run the whole script"
    replies = state["buffer"].decode().split("\r\n")
    state["port"].close()
    os.close(state["fd"])
    verdicts = [r for r in replies if r == "OK" or r.startswith("ERR")]
    assert verdicts[:4] == ["OK", "ERR not a text command", "ERR unknown command 'fly'; try help",
                            "ERR line longer than 256 characters"]
    assert verdicts[4:] == ["OK", "OK", "OK", "OK", "OK"]
    status = check("status", json.loads(next(r for r in replies if r.startswith("{"))))
    assert status["state"] == "identified" and status["env"] == "sdr4x-d"
    assert "2.5" in replies and any(r.startswith("learned 11 ") for r in replies)
    assert run.loop.config.identify.min_ratio == 2.5


def test_record_and_replay_reach_the_same_decision(tmp_path):
    """(f) A run recorded to a tlog, replayed through `envid replay`: the same final decision."""
    truth_db(tmp_path / "envs.db", AIBO)
    shutil.copy(tmp_path / "envs.db", tmp_path / "replay.db")
    recorder = TlogRecorder(tmp_path / "run.tlog")
    live = run_pair("aibo_place_c", tmp_path / "envs.db", seed=9, duration_s=20.0, record=recorder)
    recorder.close()
    out = subprocess.run([sys.executable, "-m", "agent", "replay", str(tmp_path / "run.tlog"), "--db",
                          str(tmp_path / "replay.db"), "--robot", "aibo", "--json"],
                         cwd=REPO, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    replayed = check("replay", json.loads(out.stdout))
    assert (replayed["state"], replayed["env"]) == (live.loop.estimate.state, live.loop.estimate.env_name)
    assert replayed["state"] == "identified" and replayed["env"] == "aibo-place-c"
    assert replayed["n_mapped"] == len(live.loop.pipeline.mapper.landmark_ids)
    assert "replay:" in out.stderr


def test_a_firmware_reboot_mid_run_starts_a_new_map_and_finds_the_place_again(tmp_path):
    """(g) In simulated time, in one process: the emulated firmware reboots 20 s into the run
    (its clock and odometry restart at 0). The agent notices within 1 s, says so, starts a new
    map session and identifies the place again from the new map."""
    from agent.models.robot_profile import load_robot_profile
    from agent.runtime.loop import AgentLoop
    from agent.runtime.settings import load_agent_config
    from drivers.emulator.clock import SimClock
    from drivers.emulator.runner import Emulator
    from drivers.emulator.scenario import EmulatorConfig
    from drivers.link import open_link

    truth_db(tmp_path / "envs.db", SDR4X)
    world = load_world(world_path("sdr4x_e"))
    profile = load_robot_profile(world.robot)
    clock = SimClock()
    emulator, agent_end = Emulator.on_wire(world, profile, EmulatorConfig(seed=4, mode="observations",
                                                                          reboot_at_s=20.0), clock)
    link = open_link(lambda: agent_end, clock)
    loop = AgentLoop(load_agent_config(), profile, link, clock, EnvDatabase(tmp_path / "envs.db"),
                     stopwatch=lambda: 0.0)
    period_us = int(1e6 / loop.config.loop.rate_hz)
    identified_before = noticed_at_s = None
    for t_us in range(0, 45_000_000, period_us):
        emulator.step(t_us)
        loop.tick()
        if t_us < 20_000_000 and loop.estimate.state == "identified":
            identified_before = loop.estimate.env_name
        if noticed_at_s is None and loop.status()["session"] == 2:
            noticed_at_s = t_us / 1e6
    link.close()
    assert identified_before == world.name
    assert emulator.reboots == 1 and noticed_at_s is not None and 20.0 <= noticed_at_s <= 21.0
    status = loop.status()
    assert (status["session"], status["reboots"]) == (2, 1)
    assert status["state"] == "identified" and status["env"] == world.name
    assert any("robot rebooted" in report.text for report in emulator.agent_log.status_texts)
    assert loop.pipeline.counters.observations_late < 10  # the new stream is not taken as late


def _burn_cpu() -> None:
    while True:
        pass


def _visit_bytes_and_timeline(tmp_path, name: str) -> tuple[bytes, str]:
    """One simulated visit of sdr4x_d on its own copy of the database: the robot's bytes as the
    agent received them, and the text of every tick's estimate."""
    shutil.copy(tmp_path / "envs.db", tmp_path / f"{name}.db")
    robot_bytes = bytearray()

    def record(msgbuf: bytes) -> None:
        component = msgbuf[6] if msgbuf[0] == 0xFD else msgbuf[4]  # MAVLink 2 / 1 header
        if component == FIRMWARE_COMPONENT_ID:
            robot_bytes.extend(msgbuf)

    run = run_pair("sdr4x_d", tmp_path / f"{name}.db", seed=23, duration_s=30.0, mode="observations",
                   record=record)
    return bytes(robot_bytes), repr(run.timeline.entries)


def test_a_simulated_run_gives_the_same_bytes_and_answers_on_a_busy_machine(tmp_path):
    """(h) Same seed, once alone and once beside a process that burns a core: the robot's bytes,
    and every tick's estimate, are the same byte for byte (back-pressure instead of drops, and
    robot time that waits for the robot instead of the wall clock)."""
    truth_db(tmp_path / "envs.db", SDR4X)
    quiet = _visit_bytes_and_timeline(tmp_path, "quiet")
    burner = multiprocessing.get_context("spawn").Process(target=_burn_cpu, daemon=True)
    burner.start()
    try:
        busy = _visit_bytes_and_timeline(tmp_path, "busy")
    finally:
        burner.terminate()
        burner.join()
    assert len(quiet[0]) > 100_000 and "identified" in quiet[1]
    assert busy[0] == quiet[0]
    assert busy[1] == quiet[1]
