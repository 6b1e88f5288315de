"""Robot time: the loop's clock follows the message stamps."""

import pytest

from agent.types import HeadState, LinkHealth, OdometrySample
from drivers.robot_time import RobotTimeLink, StampClock
from tests.fake_link import FakeLink


class ScriptedLink(FakeLink):
    """Delivers one scripted batch per receive call."""

    def __init__(self, batches):
        super().__init__()
        self.batches = list(batches)

    def receive(self, timeout_s: float = 0.0) -> list:
        return self.batches.pop(0) if self.batches else []


class FakeWall:
    def __init__(self):
        self.t = 0.0

    def __call__(self) -> float:
        self.t += 0.01
        return self.t


def odo(t_us: int) -> OdometrySample:
    return OdometrySample(t_us, 0.0, 0.0, 0.0)


def test_time_follows_the_stamps_and_messages_wait_for_their_time():
    link = ScriptedLink([[odo(1_000)], [odo(20_000), odo(40_000)], [odo(70_000)], [odo(90_000)]])
    clock = RobotTimeLink(link, StampClock(), FakeWall())
    assert clock.now_us() == 1_000
    assert [m.stamp_us for m in clock.receive()] == [1_000]  # 20 and 40 ms are still in the future
    clock.sleep_until_us(34_000)
    assert clock.now_us() == 34_000
    assert [m.stamp_us for m in clock.receive()] == [20_000]
    clock.sleep_until_us(67_000)  # reads until a message at or after 67 ms arrived
    assert clock.now_us() == 67_000
    assert [m.stamp_us for m in clock.receive()] == [40_000]
    clock.sleep_until_us(100_000)
    assert [m.stamp_us for m in clock.receive()] == [70_000, 90_000]


def test_silence_advances_time_so_the_loop_goes_on():
    link = ScriptedLink([[odo(5_000)]])
    wall = FakeWall()
    stamps = StampClock()
    clock = RobotTimeLink(link, stamps, wall, silence_s=0.5)
    assert clock.now_us() == 5_000
    clock.sleep_until_us(1_000_000)
    assert clock.now_us() == 1_000_000 and clock.silences == 1 and stamps.now_us() == 1_000_000
    # While silent, robot time goes at wall pace: a 0.2 s step waits about 0.2 s of wall time.
    before = wall.t
    clock.sleep_until_us(1_200_000)
    assert 0.2 <= wall.t - before <= 0.25 and clock.silences == 1
    link.batches.append([odo(1_300_000)])
    clock.sleep_until_us(1_300_000)
    assert not clock._silent and [m.stamp_us for m in clock.receive()] == [5_000, 1_300_000]


class EndlessLink(ScriptedLink):
    """After its script, delivers `forever()` on every read; fails the test after `limit` reads
    (a wait that never ends would otherwise hang it)."""

    def __init__(self, batches, forever, limit=10_000):
        super().__init__(batches)
        self.forever = forever
        self.reads = 0
        self.limit = limit

    def receive(self, timeout_s: float = 0.0) -> list:
        self.reads += 1
        assert self.reads < self.limit, "robot time kept reading and never went on"
        return self.batches.pop(0) if self.batches else self.forever()


def test_one_far_future_stamp_does_not_move_robot_time():
    year_us = 365 * 86_400 * 1_000_000
    link = ScriptedLink([[odo(1_000)], [odo(year_us)], [odo(20_000)], [odo(40_000)]])
    clock = RobotTimeLink(link, StampClock(), FakeWall(), max_jump_s=3.0)
    assert clock.now_us() == 1_000
    clock.sleep_until_us(34_000)
    assert clock.now_us() == 34_000 and clock.stamp_jumps == 1 and clock.rebases == 0
    # the outlier is handed out at once (the pipeline judges it), in arrival order
    assert [m.stamp_us for m in clock.receive()] == [1_000, year_us, 20_000]


def test_a_robot_reboot_goes_on_from_the_current_robot_time():
    link = EndlessLink([[odo(50_000_000)], [odo(50_020_000)], [odo(0)], [odo(20_000)], [odo(40_000)]],
                       forever=list)
    clock = RobotTimeLink(link, StampClock(), FakeWall(), max_jump_s=3.0)
    assert clock.now_us() == 50_000_000
    clock.sleep_until_us(50_030_000)
    assert clock.now_us() == 50_030_000
    assert (clock.stamp_jumps, clock.rebases) == (1, 1)  # 0 jumped; 20 ms confirmed the new clock
    clock.sleep_until_us(50_050_000)  # the new stamps go on from there: 40 ms is robot time 50.06 s
    assert [m.stamp_us for m in clock.receive()] == [50_000_000, 50_020_000, 0, 20_000]


def test_a_gap_that_two_stamps_confirm_is_followed():
    """An outage in simulated time: nothing got through for 5 s of the robot's clock."""
    link = ScriptedLink([[odo(1_000_000)], [odo(6_000_000)], [odo(6_020_000)]])
    clock = RobotTimeLink(link, StampClock(), FakeWall(), max_jump_s=3.0)
    assert clock.now_us() == 1_000_000
    clock.sleep_until_us(6_010_000)
    assert clock.now_us() == 6_010_000 and (clock.stamp_jumps, clock.rebases) == (1, 0)
    assert [m.stamp_us for m in clock.receive()] == [1_000_000, 6_000_000]


def test_a_link_that_brings_no_new_time_is_silent_even_when_busy():
    """A robot that stamps every message with the same old time (a frozen clock) must not hold
    robot time: after silence_s it goes on at wall pace."""
    link = EndlessLink([[odo(5_000)]], forever=lambda: [odo(5_000)])
    clock = RobotTimeLink(link, StampClock(), FakeWall(), silence_s=0.5)
    assert clock.now_us() == 5_000
    clock.sleep_until_us(100_000)
    assert clock.now_us() == 100_000 and clock.silences == 1


class HangingUpLink(ScriptedLink):
    """Its transport hangs up (the robot is gone) after the script; then reads bring nothing."""

    def __init__(self, batches):
        super().__init__(batches)
        self.losses = 0
        self.reads = 0

    def receive(self, timeout_s: float = 0.0) -> list:
        self.reads += 1
        if not self.batches:
            self.losses = 1
        return super().receive(timeout_s)

    def health(self) -> LinkHealth:
        return LinkHealth(transport_losses=self.losses)


def test_a_hang_up_ends_robot_time_and_it_then_goes_at_wall_pace():
    link = HangingUpLink([[odo(60_000_000)], [odo(60_020_000)]])
    waits: list[float] = []
    stamps = StampClock(sleep_s=waits.append)
    clock = RobotTimeLink(link, stamps, FakeWall(), silence_s=0.5)
    assert clock.now_us() == 60_000_000 and clock.ended is None
    clock.sleep_until_us(60_100_000)  # reads the last message, then the hang-up
    assert clock.ended is not None and "hung up" in clock.ended
    reads = link.reads
    for k in range(1, 11):
        clock.sleep_until_us(60_100_000 + k * 100_000)
        clock.receive()
    assert clock.now_us() == 61_100_000
    assert waits == pytest.approx([0.1] * 10)  # each step waited for in wall time: no running away
    assert link.reads == reads  # a hung-up link is not read on


def head(t_us: int) -> HeadState:
    return HeadState(t_us, 0.0, 0.0)


def test_every_message_of_a_tick_is_handed_out_however_the_reads_cut_the_stream():
    """Odometry and head state stamped 40 ms arrive in separate reads: both come at the 40 ms tick
    (a tick waits for a message stamped after it, so the cut of the reads never shows)."""
    for batches in ([[odo(0)], [odo(40_000)], [head(40_000)], [odo(80_000)]],
                    [[odo(0), odo(40_000)], [head(40_000), odo(80_000)]]):
        clock = RobotTimeLink(EndlessLink(batches, forever=list), StampClock(), FakeWall(), silence_s=None)
        assert clock.now_us() == 0 and [m.stamp_us for m in clock.receive()] == [0]
        clock.sleep_until_us(40_000)
        assert [type(m).__name__ for m in clock.receive()] == ["OdometrySample", "HeadState"]


def test_in_simulated_time_silence_never_moves_robot_time():
    """silence_s=None: however much wall time a busy robot takes, robot time waits for its stamps."""
    silent_reads = 500  # 5 s of the fake wall clock with nothing to read
    batches = [[odo(5_000)], [odo(10_000)]] + [[]] * silent_reads + [[odo(1_100_000)], [odo(1_120_000)]]
    clock = RobotTimeLink(ScriptedLink(batches), StampClock(), FakeWall(), silence_s=None)
    assert clock.now_us() == 5_000
    clock.sleep_until_us(1_000_000)
    assert clock.now_us() == 1_000_000 and clock.silences == 0
    assert [m.stamp_us for m in clock.receive()] == [5_000, 10_000]  # 1.1 s is still ahead


class PoweringOffLink(ScriptedLink):
    """After its script the robot's last heartbeat says it powers off."""

    def health(self) -> LinkHealth:
        return LinkHealth(peer_power_offs=int(not self.batches))


def test_a_power_off_ends_robot_time_once_its_messages_are_handed_out():
    link = PoweringOffLink([[odo(0)], [odo(20_000)], [odo(40_000)]])
    clock = RobotTimeLink(link, StampClock(sleep_s=lambda s: None), FakeWall(), silence_s=None)
    assert clock.now_us() == 0
    clock.sleep_until_us(30_000)
    assert "powered off at robot time 0.0" in (clock.ended or "")
    assert not clock.finished  # 20 ms and 40 ms are still to be handed out, at their time
    assert [m.stamp_us for m in clock.receive()] == [0, 20_000]
    clock.sleep_until_us(60_000)
    assert [m.stamp_us for m in clock.receive()] == [40_000] and clock.finished
