"""`envid emulator` as a separate process: help, bad input, and a short run over a real pty."""

import json
import os
import select
import subprocess
import sys
import time
import tty

import numpy as np
import pytest

from agent.types import EnvEstimate
from drivers import mavlink_codec as mc
from tests.conftest import REPO


def envid(*args: str, **kw) -> subprocess.CompletedProcess:
    kw.setdefault("timeout", 60)
    return subprocess.run([sys.executable, "-m", "agent", *args], cwd=REPO, capture_output=True,
                          text=True, **kw)


def test_help_names_the_options():
    out = envid("emulator", "--help")
    assert out.returncode == 0
    for flag in ("--world", "--link", "--robot", "--realtime", "--seed", "--mode", "--duration-s",
                 "--byte-loss", "--outage", "--drop-frames"):
        assert flag in out.stdout


@pytest.mark.parametrize("args,message", [
    (["--world", "no_such_world"], "no_such_world"),
    (["--world", "aibo_place_a", "--robot", "hexapod"], "no such robot profile"),
    (["--world", "aibo_place_a", "--link", "bogus"], "unknown link address"),
    (["--world", "aibo_place_a", "--byte-loss", "150"], "percentage"),
    (["--world", "aibo_place_a", "--outage", "5:3"], "START:END"),
    (["--world", "aibo_place_a", "--seed", "-4"], ">= 0"),
    (["--world", "aibo_place_a", "--latency-ms", "-1"], "milliseconds"),
    (["--world", "aibo_place_a", "--config", "/nonexistent/emu.yaml"], "cannot read"),
])
def test_bad_input_is_one_line_and_exit_2(args, message):
    out = envid("emulator", *args, "--duration-s", "1")
    assert out.returncode == 2
    assert message in out.stderr and len(out.stderr.strip().splitlines()) == 1


def test_short_run_over_a_pty_talks_both_ways():
    # Real time, so that this reader keeps up even on a loaded machine; the emulator waits for its
    # heartbeat, so the whole run is heard.
    proc = subprocess.Popen([sys.executable, "-m", "agent", "emulator", "--world", "aibo_place_a",
                             "--mode", "observations", "--duration-s", "3", "--realtime", "--json", "-v",
                             "--wait-for-agent", "20"],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        first = proc.stdout.readline()
        assert first.startswith("pty: "), first
        fd = os.open(first.split(":", 1)[1].strip(), os.O_RDWR | os.O_NOCTTY)
        tty.setraw(fd)
        codec = mc.MavlinkCodec(1, 191)  # the agent's ids (PROTOCOL.md): the emulator hears only those
        estimate = EnvEstimate("unknown", None, None, 0.1, 0.2, None, None, float("inf"), 2, 3, "poor")
        d = codec.dialect
        os.write(fd, codec.encode(mc.encode_heartbeat(codec.mav, d.MAV_TYPE_ONBOARD_CONTROLLER,
                                                      d.MAV_AUTOPILOT_INVALID))
                 + codec.encode(mc.encode_estimate(codec.mav, estimate, 1, 3, 1)))
        msgs, deadline = [], time.monotonic() + 30
        while time.monotonic() < deadline:
            ready, _, _ = select.select([fd], [], [], 0.2)
            try:
                data = os.read(fd, 65536) if ready else b""
            except OSError:  # a hangup: the emulator closed the pty
                data = b""
            msgs += codec.decode(data)
            if not data and proc.poll() is not None:
                break
            if ready and not data:
                time.sleep(0.05)
        os.close(fd)
        out, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    stats = json.loads(out.strip().splitlines()[-1])
    assert stats["world"] == "aibo-place-a" and stats["now_us"] >= 3_000_000
    kinds = {m.get_type() for m in msgs}
    assert {"HEARTBEAT", "ODOMETRY", "GIMBAL_DEVICE_ATTITUDE_STATUS", "ENV_EXPLORATION_STATUS"} <= kinds, (
        len(msgs), kinds, codec.counters, err[-300:])
    stamps = [m.time_usec for m in msgs if m.get_type() == "ODOMETRY"]
    # 50 Hz from the start of the run, none lost (bytes still in the pty when it closes may be)
    assert len(stamps) >= 120 and set(np.diff(stamps)) == {20_000}
    assert stats["identifications"] == 1 and "identification: state=unknown" in err


def test_runs_to_the_end_with_nobody_listening():
    out = envid("emulator", "--world", "sdr4x_b", "--mode", "observations", "--duration-s", "60", "--json",
                "--wait-for-agent", "0.3", timeout=30)
    assert out.returncode == 0, out.stderr
    assert "no agent heartbeat" in out.stderr and "running anyway" in out.stderr
    assert json.loads(out.stdout.strip().splitlines()[-1])["now_us"] >= 60_000_000
