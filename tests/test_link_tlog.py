"""The tlog `--record` writes holds both directions, as a ground station's does, and a replay of
it takes only the robot's messages as input."""

from __future__ import annotations

from collections import Counter

from agent.types import EnvEstimate, OdometrySample
from drivers import mavlink_codec as mc
from drivers.link import open_firmware_link, open_link
from drivers.tlog import TlogRecorder, TlogTransport, read_tlog
from tests.link_fakes import LoopCable, ManualClock

ESTIMATE = EnvEstimate("unknown", None, None, 0.1, 2.0, None, None, float("inf"), 2, 3, "poor-fit")


def record_a_session(path) -> None:
    cable, clock = LoopCable(), ManualClock()
    recorder = TlogRecorder(path)
    agent = open_link(cable.agent_end, clock, recorder=recorder)
    robot = open_firmware_link(cable.robot_end, clock)
    for i in range(3):
        robot.send_odometry(OdometrySample(i * 20_000, 0.1 * i, 0.0, 0.0))
    agent.receive(0.05)  # the robot's heartbeat and odometry in; the agent's heartbeat out
    agent.send_estimate(ESTIMATE, 40_000, 3, 1)
    agent.send_status(6, "envid: hello")
    robot.receive(0.05)
    recorder.close()


def test_the_tlog_holds_what_the_agent_sent_and_what_it_received(tmp_path):
    record_a_session(tmp_path / "run.tlog")
    listener = mc.MavlinkCodec(255, 190)  # a ground station reading the log hears everybody
    kinds = Counter((m.get_srcComponent(), m.get_type())
                    for _, raw in read_tlog(tmp_path / "run.tlog") for m in listener.decode(raw))
    assert kinds == {(1, "HEARTBEAT"): 1, (1, "ODOMETRY"): 3,
                     (191, "HEARTBEAT"): 1, (191, "ENV_IDENTIFICATION"): 1, (191, "STATUSTEXT"): 1}


def test_a_replay_of_both_directions_takes_only_the_robots_messages(tmp_path):
    record_a_session(tmp_path / "run.tlog")
    link = open_link(lambda: TlogTransport(tmp_path / "run.tlog"), ManualClock())
    got = link.receive(0.0)
    assert [m.stamp_us for m in got] == [0, 20_000, 40_000]
    health = link.health()
    assert health.foreign_messages == 3  # the recorded agent's own heartbeat, estimate and status
    assert health.peer_alive and health.seq_gaps == 0
