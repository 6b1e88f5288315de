"""Emulator clocks: simulated time jumps and never runs back; real time paces to the wall."""

import time

from drivers.clock import MonotonicClock
from drivers.emulator.clock import SimClock


def test_sim_clock_jumps_forward_only():
    clock = SimClock(5)
    assert clock.now_us() == 5
    clock.sleep_until_us(1_000_000)
    assert clock.now_us() == 1_000_000
    clock.sleep_until_us(10)
    assert clock.now_us() == 1_000_000
    start = time.monotonic()
    clock.sleep_until_us(3_600_000_000)  # an hour of simulated time costs nothing
    assert clock.now_us() == 3_600_000_000 and time.monotonic() - start < 0.5


def test_real_clock_sleeps_until_the_stamp():
    clock = MonotonicClock(from_zero=True)
    t0 = clock.now_us()
    assert 0 <= t0 < 1_000_000
    clock.sleep_until_us(t0 + 20_000)
    elapsed = clock.now_us() - t0
    assert 20_000 <= elapsed < 500_000
    before = clock.now_us()
    clock.sleep_until_us(0)  # a stamp in the past returns at once
    assert clock.now_us() - before < 100_000
