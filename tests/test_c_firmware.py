"""A C firmware compiled from headers generated from envid.xml talks to the Python link over a
pty: its odometry stream and frame arrive typed, and it decodes our ENV_IDENTIFICATION (with its
MAVLink 2 extension fields)."""

from __future__ import annotations

import shutil
import subprocess
import time
from pathlib import Path

import pytest

import firmware_proto
from agent.types import CameraFrame, EnvEstimate, OdometrySample
from drivers.link import open_link

SOURCE = Path(firmware_proto.__file__).parent / "c_firmware" / "firmware.c"
N_ODOMETRY = 50


@pytest.fixture(scope="module")
def firmware(tmp_path_factory) -> Path:
    gcc = shutil.which("gcc")
    if gcc is None:
        pytest.skip("gcc is not installed: the C firmware cannot be compiled")
    build = tmp_path_factory.mktemp("c_build")
    include = firmware_proto.generate_c(build / "include")
    binary = build / "firmware"
    # the generated common headers take addresses of packed members, a known MAVLink warning
    cmd = [gcc, "-std=c11", "-D_DEFAULT_SOURCE", "-Wall", "-Wextra", "-Werror",
           "-Wno-address-of-packed-member", f"-I{include}", "-o", str(binary), str(SOURCE), "-lm"]
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    return binary


def test_c_firmware_round_trip(firmware):
    link = open_link("pty")
    proc = subprocess.Popen([str(firmware), link.peer_path, str(N_ODOMETRY)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        got, end = [], time.monotonic() + 5.0
        while not any(isinstance(m, CameraFrame) for m in got) and time.monotonic() < end:
            got += link.receive(0.05)
        odometry = [m for m in got if isinstance(m, OdometrySample)]
        assert [m.stamp_us for m in odometry] == [20_000 * i for i in range(N_ODOMETRY)]
        for i, m in enumerate(odometry):
            assert m.x_m == pytest.approx(0.01 * i, abs=1e-6)
            assert m.theta_rad == pytest.approx(0.01 * i, abs=1e-5)
        (frame,) = [m for m in got if isinstance(m, CameraFrame)]
        assert frame.stamp_us == 20_000 * N_ODOMETRY
        assert frame.encoded == bytes((i * 7) % 256 for i in range(600))
        assert link.health().peer_alive and link.health().bad_crc == 0

        estimate = EnvEstimate("identified", 5, "kitchen", 0.75, 0.5, 2, "hall", 1.5, 4, 6, "ok",
                               changed_landmarks=("L2",), map_time_us=987_654_321_000)
        link.send_estimate(estimate, stamp_us=1_000_000, n_mapped=6, db_revision=9)
        out, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        link.close()
    assert proc.returncode == 0, err
    assert out.strip() == ("IDENT state=2 env=5 name=kitchen confidence=0.750 matched=4 mapped=6 revision=9 "
                           "changed=1 n_changed=1 map_time=987654321000")
