"""The emulator on an in-memory wire: valid MAVLink at the promised rates, deterministic for a
seed, exploration that finishes in every paper world, identification messages received."""

import time
from collections import Counter
from dataclasses import replace

import cv2
import numpy as np
import pytest

from agent.models.robot_profile import load_robot_profile
from agent.models.world import load_world
from agent.types import EnvEstimate, Observation, OdometrySample
from drivers import mavlink_codec as mc
from drivers.clock import MonotonicClock
from drivers.emulator.clock import SimClock
from drivers.emulator.runner import Emulator
from drivers.emulator.scenario import EmulatorConfig
from drivers.image_transfer import FrameReassembler
from drivers.link import open_link
from tests.conftest import REPO

WORLDS = sorted(p.stem for p in (REPO / "configs" / "worlds").glob("*.yaml"))
# Coarse ticks keep the exploration sweep fast; the robot's motion is the same.
FAST = EmulatorConfig(mode="observations", odometry_rate_hz=10.0, head_rate_hz=5.0)


def emulator(world_name: str, config: EmulatorConfig):
    world = load_world(REPO / "configs" / "worlds" / f"{world_name}.yaml")
    return Emulator.on_wire(world, load_robot_profile(world.robot), config, SimClock())


def stream(world_name: str, config: EmulatorConfig, seconds: float) -> bytes:
    emu, agent_end = emulator(world_name, config)
    emu.run(seconds)
    return agent_end.read()


def decode(data: bytes) -> tuple[list, mc.MavlinkCodec]:
    codec = mc.MavlinkCodec(255, 191)
    return codec.decode(data), codec


def test_frames_stream_is_valid_mavlink_at_the_promised_rates():
    msgs, codec = decode(stream("aibo_place_a", EmulatorConfig(seed=3), 4.0))
    assert codec.counters.bad_crc == 0 and codec.counters.unknown_ids == 0 and codec.counters.seq_gaps == 0
    kinds = Counter(m.get_type() for m in msgs)
    # t = 0 .. 4 s inclusive: ODOMETRY and head at 50 Hz, frames at 25 Hz, heartbeat and status at 1 Hz
    assert kinds["ODOMETRY"] == 201 and kinds["GIMBAL_DEVICE_ATTITUDE_STATUS"] == 201
    assert kinds["HEARTBEAT"] == 5 and kinds["ENV_EXPLORATION_STATUS"] == 5
    assert kinds["DATA_TRANSMISSION_HANDSHAKE"] == 101
    odometry = [mc.decode_odometry(m) for m in msgs if m.get_type() == "ODOMETRY"]
    assert np.all(np.diff([o.stamp_us for o in odometry]) == 20_000)
    # it starts by looking around: 4 s of turning at the AIBO's 0.6 rad/s, as commanded
    assert odometry[-1].theta_rad == pytest.approx(2.4, abs=0.05)
    profile = load_robot_profile("aibo")
    heads = [mc.decode_head(m) for m in msgs if m.get_type() == "GIMBAL_DEVICE_ATTITUDE_STATUS"]
    pans = np.array([h.pan_rad for h in heads])
    lo, hi = profile.head.pan_limits_rad
    assert pans.min() >= lo - 1e-6 and pans.max() <= hi + 1e-6 and np.ptp(pans) > 1.0
    reassembler = FrameReassembler()
    frames = [f for m in msgs if (f := reassembler.accept(m, 0)) is not None]
    assert len(frames) == 101
    assert [f.stamp_us for f in frames[:3]] == [0, 40_000, 80_000]
    image = cv2.imdecode(np.frombuffer(frames[50].encoded, np.uint8), cv2.IMREAD_COLOR)
    assert image.shape == (profile.camera.height_px, profile.camera.width_px, 3)


def test_same_seed_same_bytes_other_seed_other_bytes():
    config = replace(FAST, seed=5)
    first = stream("sdr4x_c", config, 20.0)
    assert first == stream("sdr4x_c", config, 20.0)
    assert first != stream("sdr4x_c", replace(config, seed=6), 20.0)
    frames = EmulatorConfig(seed=2, mode="frames")
    assert stream("aibo_place_b", frames, 1.0) == stream("aibo_place_b", frames, 1.0)


@pytest.mark.parametrize("world_name", WORLDS)
def test_exploration_sees_every_landmark_and_signals_finished(world_name):
    emu, agent_end = emulator(world_name, FAST)
    t_us = 0
    while emu.stats().finished_at_us is None and t_us < 300_000_000:
        t_us += 5_000_000
        emu.step(t_us)
    emu.step(t_us + 1_000_000)
    msgs, _ = decode(agent_end.read())
    status = [mc.decode_exploration(m) for m in msgs if m.get_type() == "ENV_EXPLORATION_STATUS"]
    n = len(emu.world.landmarks)
    assert not status[0].finished
    finished = [s for s in status if s.finished]
    assert finished and finished[0].landmarks_seen == n
    assert finished[0].stamp_us == emu.stats().finished_at_us
    assert 5_000_000 < finished[0].stamp_us < 150_000_000
    observed = {m.id_code for m in msgs if m.get_type() == "ENV_LANDMARK_OBSERVATION"}
    assert observed == set(emu.world.ids())
    assert emu.explorer.visited.all()


def test_waypoint_exploration_finishes_at_the_last_waypoint():
    emu, _ = emulator("aibo_place_a", replace(FAST, exploration="waypoints"))
    emu.step(120_000_000)
    finished_us = emu.stats().finished_at_us
    assert finished_us is not None
    x, y, _ = emu.body.true_pose
    assert np.hypot(x - emu.world.waypoints_m[-1][0], y - emu.world.waypoints_m[-1][1]) < 0.1


def test_identification_messages_from_the_agent_are_received():
    emu, agent_end = emulator("aibo_place_c", FAST)
    emu.step(1_000_000)
    codec = mc.MavlinkCodec(1, 191)
    estimate = EnvEstimate("identified", 2, "aibo-place-c", 0.9, 0.004, 1, "aibo-place-a", 0.03, 4, 4, "ok")
    agent_end.write(b"\x00garbage\xfd" + codec.encode(mc.encode_estimate(codec.mav, estimate, 900_000, 4, 7))
                    + codec.encode(mc.encode_status(codec.mav, 6, "hello robot")))
    emu.step(1_100_000)
    [report] = emu.agent_log.identifications
    assert (report.state, report.env_id, report.env_name, report.n_mapped, report.db_revision) == (
        "identified", 2, "aibo-place-c", 4, 7)
    assert report.confidence == pytest.approx(0.9)
    assert [s.text for s in emu.agent_log.status_texts] == ["hello robot"]
    assert emu.stats().identifications == 1


def test_realtime_clock_paces_the_run():
    world = load_world(REPO / "configs" / "worlds" / "sdr4x_a.yaml")
    clock = MonotonicClock(from_zero=True)
    emu, agent_end = Emulator.on_wire(world, load_robot_profile("sdr4x"), FAST, clock)
    start = time.monotonic()
    emu.run(0.5)
    elapsed_s = time.monotonic() - start
    assert 0.45 <= elapsed_s < 5.0
    odometry = [m for m in decode(agent_end.read())[0] if m.get_type() == "ODOMETRY"]
    # ticks of 100 ms from the clock's start: 0.0, 0.1, ... 0.5 s of emulator time
    assert len(odometry) == 6 and clock.now_us() >= odometry[-1].time_usec


def test_agent_link_on_the_wire_in_simulated_time():
    clock = SimClock()
    world = load_world(REPO / "configs" / "worlds" / "sdr4x_e.yaml")
    emu, agent_end = Emulator.on_wire(world, load_robot_profile("sdr4x"), FAST, clock)
    agent = open_link(lambda: agent_end, clock)
    inbound = []
    for k in range(1, 31):
        emu.step(k * 100_000)
        inbound += agent.receive(0.0)
    assert clock.now_us() == 3_000_000 and agent.health().peer_alive
    odometry = [m for m in inbound if isinstance(m, OdometrySample)]
    assert [o.stamp_us for o in odometry] == list(range(0, 3_000_001, 100_000))
    assert any(isinstance(m, Observation) for m in inbound)
    estimate = EnvEstimate("unknown", None, None, 0.2, 0.1, None, None, float("inf"), 3, 3, "poor")
    agent.send_estimate(estimate, clock.now_us(), 3, 0)
    emu.step(3_100_000)
    assert [r.state for r in emu.agent_log.identifications] == ["unknown"]
    assert emu.link.health().peer_alive


def test_unseeable_landmark_ends_exploration_at_the_timeout():
    world = load_world(REPO / "configs" / "worlds" / "aibo_place_a.yaml")
    hidden = replace(world.landmarks[0], facing_rad=0.0)  # on the +x wall, facing out of the room
    world = replace(world, landmarks=(hidden, *world.landmarks[1:]))
    emu, agent_end = Emulator.on_wire(world, load_robot_profile("aibo"),
                                      replace(FAST, exploration_timeout_s=40.0), SimClock())
    emu.step(45_000_000)
    assert emu.stats().finished_at_us == 40_000_000
    assert emu.explorer.sightings[0] == 0 and emu.explorer.visited[1:].all()
    status = [mc.decode_exploration(m) for m in decode(agent_end.read())[0]
              if m.get_type() == "ENV_EXPLORATION_STATUS"]
    assert [s.landmarks_seen for s in status if s.finished][:1] == [3]


def test_world_without_landmarks_finishes_at_once():
    world = replace(load_world(REPO / "configs" / "worlds" / "sdr4x_a.yaml"), landmarks=())
    emu, _ = Emulator.on_wire(world, load_robot_profile("sdr4x"), FAST, SimClock())
    emu.step(1_000_000)
    assert emu.stats().finished_at_us == 100_000 and emu.stats().observations_sent == 0


def test_wait_for_agent_starts_the_run_when_it_ends():
    world = load_world(REPO / "configs" / "worlds" / "aibo_place_b.yaml")
    clock = MonotonicClock(from_zero=True)
    emu, agent_end = Emulator.on_wire(world, load_robot_profile("aibo"), FAST, clock)
    assert not emu.wait_for_agent(0.2)  # nobody there: gives up after the limit
    begun_us = clock.now_us()
    emu.run(0.3)
    odometry = [m.time_usec for m in decode(agent_end.read())[0] if m.get_type() == "ODOMETRY"]
    assert odometry[0] >= 200_000 and odometry[0] <= begun_us
    assert len(odometry) == 4  # 0, 0.1, 0.2 and 0.3 s into the run, not a burst of the wait
    agent = open_link(lambda: agent_end, clock)
    agent.receive(0.0)  # its first heartbeat goes out
    assert emu.wait_for_agent(2.0)


def test_a_reboot_restarts_the_stamps_and_the_odometry():
    clock = SimClock()
    world = load_world(REPO / "configs" / "worlds" / "sdr4x_e.yaml")
    emu, agent_end = Emulator.on_wire(world, load_robot_profile("sdr4x"), replace(FAST, reboot_at_s=2.0), clock)
    agent = open_link(lambda: agent_end, clock)
    inbound = []
    for k in range(1, 41):
        emu.step(k * 100_000)
        inbound += agent.receive(0.0)
    odometry = [m for m in inbound if isinstance(m, OdometrySample)]
    stamps = [o.stamp_us for o in odometry]
    assert stamps == [*range(0, 2_000_000, 100_000), *range(0, 2_000_001, 100_000)]
    turn_per_tick_rad = load_robot_profile("sdr4x").locomotion.max_turn_rad_s * 0.1
    assert abs(odometry[19].theta_rad) > 10 * turn_per_tick_rad  # it turned on the spot ...
    assert abs(odometry[20].theta_rad) <= turn_per_tick_rad + 1e-9  # ... then odometry began again
    assert emu.reboots == 1 and agent.health().peer_alive
