"""Robot time: the loop's clock follows the message stamps."""

from agent.types import OdometrySample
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
