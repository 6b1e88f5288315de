"""Signing end to end: a signed pair talks; an unsigned or wrongly keyed robot is not heard,
and a forger's far-future frame does not silence the genuine robot."""

from __future__ import annotations

import drivers.link as link_module
from agent.types import OdometrySample
from drivers import mavlink_codec as mc
from drivers.link import open_firmware_link, open_link
from tests.link_fakes import LoopCable, ManualClock


def key_file(tmp_path, name, key: bytes):
    path = tmp_path / name
    path.write_text(key.hex())
    return path


def test_signed_pair_talks_and_strangers_are_rejected(tmp_path):
    key = key_file(tmp_path, "good.key", bytes(range(32)))
    wrong = key_file(tmp_path, "wrong.key", bytes(32))
    for robot_key, heard, hears_agent in ((key, True, True), (None, False, True), (wrong, False, False)):
        cable, clock = LoopCable(), ManualClock()
        agent = open_link(cable.agent_end, clock, signing_key=key)
        robot = open_firmware_link(cable.robot_end, clock, signing_key=robot_key)
        robot.send_odometry(OdometrySample(5, 1.0, 2.0, 0.0))
        got = agent.receive(0.05)
        assert bool(got) == heard and agent.health().peer_alive == heard
        if not heard:
            assert agent.health().rejected_signature == 2  # heartbeat and odometry
        # a robot that does not sign reads signed frames (as MAVLink 2 specifies); a wrong key does not
        agent.send_status(6, "hello")
        assert bool(robot.receive(0.05)) == hears_agent


def test_far_future_forgery_on_the_wire_does_not_lock_out_the_robot(tmp_path):
    key = key_file(tmp_path, "good.key", bytes(range(32)))
    cable, clock = LoopCable(), ManualClock()
    agent = open_link(cable.agent_end, clock, signing_key=key)
    robot = open_firmware_link(cable.robot_end, clock, signing_key=key)
    robot.send_odometry(OdometrySample(1, 0.0, 0.0, 0.0))
    assert [m.stamp_us for m in agent.receive(0.05)] == [1]
    forger = mc.MavlinkCodec(1, 1, mc.SigningConfig(bytes(32), initial_timestamp=2**47))
    cable.to_agent.write(forger.encode(mc.encode_odometry(forger.mav, OdometrySample(666, 0.0, 0.0, 0.0))))
    assert agent.receive(0.05) == []
    robot.send_odometry(OdometrySample(2, 0.0, 0.0, 0.0))
    assert [m.stamp_us for m in agent.receive(0.05)] == [2]
    assert agent.health().rejected_signature == 1


def test_a_clock_before_2015_still_signs(tmp_path, monkeypatch):
    """A computer without a real-time clock boots in 1970: signing starts from timestamp 0."""
    monkeypatch.setattr(link_module.time, "time", lambda: 86_400.0)  # 1970-01-02
    key = key_file(tmp_path, "good.key", bytes(range(32)))
    cable, clock = LoopCable(), ManualClock()
    agent = open_link(cable.agent_end, clock, signing_key=key)
    robot = open_firmware_link(cable.robot_end, clock, signing_key=key)
    robot.send_odometry(OdometrySample(5, 1.0, 2.0, 0.0))
    assert [m.stamp_us for m in agent.receive(0.05)] == [5]  # and the agent's first heartbeat went out
    agent.send_status(6, "hello")
    assert [r.text for r in robot.receive(0.05)] == ["hello"]
    assert agent.health().peer_alive and robot.health().peer_alive
