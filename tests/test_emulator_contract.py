"""The emulator as the robot in the link contract suite: the same joins (a real pty, loop://,
UDP on loopback) and the same agent end as tests/test_link_contract.py, with the emulator
driving the robot's end instead of hand-sent messages."""

from collections import Counter

import cv2
import numpy as np

from agent.models.robot_profile import load_robot_profile
from agent.models.world import load_world
from agent.types import CameraFrame, EnvEstimate, ExplorationStatus, HeadState, Observation, OdometrySample
from drivers.emulator.runner import Emulator
from drivers.emulator.scenario import EmulatorConfig
from tests.conftest import REPO
from tests.test_link_contract import collect, pair  # noqa: F401  (the joins, one fixture)

WORLD = load_world(REPO / "configs" / "worlds" / "aibo_place_a.yaml")
AIBO = load_robot_profile("aibo")


def drive(p, config: EmulatorConfig, seconds: float):
    """Run an emulator on the pair's robot end for `seconds`, collecting at the agent's end."""
    emu = Emulator(WORLD, AIBO, config, p.robot, p.clock)
    got = []
    start_us = p.clock.now_us()
    for k in range(1, int(seconds * 10) + 1):
        emu.step(start_us + k * 100_000)
        got += p.agent.receive(0.0)
    ticks = emu.stats().ticks

    def all_odometry_in(more: list) -> bool:
        return sum(isinstance(m, OdometrySample) for m in got + more) >= ticks

    got += collect(p.agent, all_odometry_in)
    return emu, got


def test_emulator_observation_stream_arrives_typed(pair):  # noqa: F811
    emu, got = drive(pair, EmulatorConfig(seed=1, mode="observations"), 2.0)
    kinds = Counter(type(m) for m in got)
    ticks = emu.stats().ticks
    assert ticks == 101 and kinds[OdometrySample] == ticks and kinds[HeadState] == ticks
    assert kinds[ExplorationStatus] >= 2
    stamps = [m.stamp_us for m in got if isinstance(m, OdometrySample)]
    assert np.all(np.diff(stamps) == 20_000)
    observations = [m for m in got if isinstance(m, Observation)]
    assert len(observations) == emu.stats().observations_sent > 0
    assert {o.landmark_id for o in observations} <= set(WORLD.ids())
    assert pair.agent.health().bad_crc == 0


def test_emulator_frames_arrive_decodable(pair):  # noqa: F811
    emu, got = drive(pair, EmulatorConfig(seed=2, mode="frames"), 1.0)
    frames = [m for m in got if isinstance(m, CameraFrame)]
    assert len(frames) == emu.stats().frames_rendered == 26
    image = cv2.imdecode(np.frombuffer(frames[-1].encoded, np.uint8), cv2.IMREAD_COLOR)
    assert image.shape == (AIBO.camera.height_px, AIBO.camera.width_px, 3)
    assert [f.stamp_us for f in frames[:2]] == [frames[0].stamp_us, frames[0].stamp_us + 40_000]


def test_agent_estimates_reach_the_emulator(pair):  # noqa: F811
    emu = Emulator(WORLD, AIBO, EmulatorConfig(mode="observations"), pair.robot, pair.clock)
    estimate = EnvEstimate("identified", 1, "aibo-place-a", 0.8, 0.01, 2, "aibo-place-b", 0.05, 4, 4, "ok")
    pair.agent.send_estimate(estimate, stamp_us=pair.clock.now_us(), n_mapped=4, db_revision=3)
    for _ in range(30):
        emu.step(pair.clock.now_us() + 20_000)
        if emu.agent_log.identifications:
            break
        collect(pair.agent, lambda g: False, limit_s=0.02)
    [report] = emu.agent_log.identifications
    assert (report.env_id, report.env_name, report.n_matched, report.db_revision) == (1, "aibo-place-a", 4, 3)
