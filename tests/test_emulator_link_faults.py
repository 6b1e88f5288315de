"""Fault injection through the emulator's link: the effects have the configured sizes."""

from dataclasses import replace
from functools import cache

import numpy as np
import pytest

from agent.models.robot_profile import load_robot_profile
from agent.models.world import load_world
from agent.types import OdometrySample
from drivers import mavlink_codec as mc
from drivers.emulator.clock import SimClock
from drivers.emulator.frame_faults import FrameFaults
from drivers.emulator.runner import Emulator
from drivers.emulator.scenario import EmulatorConfig
from drivers.faults import FaultSpec
from drivers.image_transfer import FrameReassembler
from tests.conftest import REPO

CLEAN = EmulatorConfig(seed=9, mode="observations")


def run(config: EmulatorConfig, seconds: float, world_name: str = "sdr4x_a"):
    world = load_world(REPO / "configs" / "worlds" / f"{world_name}.yaml")
    emu, agent_end = Emulator.on_wire(world, load_robot_profile(world.robot), config, SimClock())
    codec = mc.MavlinkCodec(255, 191)
    msgs = []
    for k in range(1, int(seconds * 10) + 1):
        emu.step(k * 100_000)
        msgs += [(k * 100_000, m) for m in codec.decode(agent_end.read())]
    return msgs, codec


@cache
def clean_run(seconds: float):
    return run(CLEAN, seconds)[0]


def odometry_frame_len() -> int:
    codec = mc.MavlinkCodec(1, 1)
    return len(codec.encode(mc.encode_odometry(codec.mav, OdometrySample(0, 0.0, 0.0, 0.0))))


def count(msgs, kind: str) -> int:
    return sum(m.get_type() == kind for _, m in msgs)


@pytest.mark.parametrize("spec", [FaultSpec(loss_pct=0.2), FaultSpec(corrupt_pct=0.2)])
def test_byte_faults_lose_messages_at_the_expected_rate(spec):
    clean = clean_run(20.0)
    faulty, codec = run(replace(CLEAN, link_faults=spec), 20.0)
    sent = count(clean, "ODOMETRY")
    got = count(faulty, "ODOMETRY")
    p = (1 - (spec.loss_pct + spec.corrupt_pct) / 100) ** odometry_frame_len()
    assert abs(got / sent - p) <= 3 * np.sqrt(p * (1 - p) / sent)
    if spec.corrupt_pct:
        assert codec.counters.bad_crc > 0
    # every message that did arrive is one the robot sent: nothing garbled got through
    stamps = {m.time_usec for _, m in clean if m.get_type() == "ODOMETRY"}
    assert {m.time_usec for _, m in faulty if m.get_type() == "ODOMETRY"} <= stamps


def test_latency_and_jitter_delay_delivery():
    spec = FaultSpec(latency_s=0.3, jitter_s=0.1)
    msgs, _ = run(replace(CLEAN, link_faults=spec), 5.0)
    lag_s = np.array([(t - m.time_usec) / 1e6 for t, m in msgs if m.get_type() == "ODOMETRY"])
    # delivered at the first 0.1 s step after stamp + latency + U(0, jitter)
    assert lag_s.min() >= 0.3 - 1e-9 and lag_s.max() <= 0.3 + 0.1 + 0.1 + 1e-9
    assert lag_s.mean() == pytest.approx(0.3 + 0.05 + 0.05, abs=0.03)


def test_outage_window_loses_everything_inside_it():
    msgs, _ = run(replace(CLEAN, link_faults=FaultSpec(outages_s=((2.0, 3.0),))), 5.0)
    stamps_s = np.array([m.time_usec for _, m in msgs if m.get_type() == "ODOMETRY"]) / 1e6
    assert not np.any((stamps_s >= 2.0) & (stamps_s < 3.0))
    assert np.sum(stamps_s < 2.0) == 100 and np.sum(stamps_s >= 3.0) == 101


def test_dropped_frames_do_not_arrive():
    config = EmulatorConfig(seed=4, frame_faults=FrameFaults(drop_pct=30.0))
    msgs, _ = run(config, 4.0, "aibo_place_a")
    reassembler = FrameReassembler()
    frames = [f for _, m in msgs if (f := reassembler.accept(m, 0)) is not None]
    captured = 101  # 25 Hz over 0 .. 4 s
    p = 0.7
    assert abs(len(frames) / captured - p) <= 3 * np.sqrt(p * (1 - p) / captured)
    indices = [m.frame_index for _, m in msgs if m.get_type() == "ENV_FRAME_STAMP"]
    assert indices == sorted(indices) and len(indices) == len(frames) and indices[-1] >= 90


def test_dropped_captures_lose_their_observations():
    clean = clean_run(20.0)
    dropped, _ = run(replace(CLEAN, frame_faults=FrameFaults(drop_pct=50.0)), 20.0)

    def captures(msgs):
        return {m.time_usec for _, m in msgs if m.get_type() == "ENV_LANDMARK_OBSERVATION"}

    sent, got = captures(clean), captures(dropped)
    assert got <= sent and len(sent) > 100
    assert abs(len(got) / len(sent) - 0.5) <= 3 * np.sqrt(0.25 / len(sent))
