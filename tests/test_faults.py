"""Byte-level fault injection: rates, determinism, latency order, outages."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.faults import ByteFaults, FaultSpec, FaultyTransport
from tests.link_fakes import ManualClock, Replay

DATA = np.random.default_rng(3).integers(0, 256, 200_000, dtype=np.uint8).tobytes()


def run(spec: FaultSpec, seed: int = 0, now_us: int = 0) -> tuple[bytes, ByteFaults]:
    f = ByteFaults(spec, seed)
    f.push(DATA, now_us)
    return f.pull(10**12), f


def test_no_faults_passes_bytes_through():
    out, _ = run(FaultSpec())
    assert out == DATA


def test_loss_rate_matches_within_binomial_bounds():
    out, f = run(FaultSpec(loss_pct=5.0))
    n = len(DATA)
    sigma = np.sqrt(n * 0.05 * 0.95)
    assert abs(f.counters.bytes_lost - 0.05 * n) < 5 * sigma
    assert len(out) == n - f.counters.bytes_lost


def test_corruption_changes_the_counted_bytes_only():
    out, f = run(FaultSpec(corrupt_pct=2.0))
    diff = np.frombuffer(out, np.uint8) != np.frombuffer(DATA, np.uint8)
    assert int(diff.sum()) == f.counters.bytes_corrupted
    n = len(DATA)
    assert abs(f.counters.bytes_corrupted - 0.02 * n) < 5 * np.sqrt(n * 0.02 * 0.98)


def test_same_seed_same_faults_other_seed_other_faults():
    spec = FaultSpec(loss_pct=1.0, corrupt_pct=1.0)
    assert run(spec, seed=4)[0] == run(spec, seed=4)[0]
    assert run(spec, seed=4)[0] != run(spec, seed=5)[0]


def test_latency_and_jitter_delay_but_keep_order():
    f = ByteFaults(FaultSpec(latency_s=0.1, jitter_s=0.05), seed=1)
    released: list[tuple[int, bytes]] = []
    for i in range(50):
        f.push(bytes([i]), now_us=i * 1000)
        released.append((i * 1000, f.pull(i * 1000)))
    assert all(chunk == b"" for _, chunk in released)  # nothing before 100 ms
    assert f.pull(99_999) == b""
    tail = f.pull(10**9)
    assert tail == bytes(range(50))


def test_latency_release_times_lie_in_the_window():
    spec = FaultSpec(latency_s=0.02, jitter_s=0.01)
    f = ByteFaults(spec, seed=2)
    f.push(b"x", now_us=0)
    assert f.pull(19_999) == b""
    assert f.pull(30_000) == b"x"


def test_outage_window_drops_everything_inside_only():
    f = ByteFaults(FaultSpec(outages_s=((1.0, 2.0),)), seed=0, start_us=0)
    f.push(b"a", 999_999)
    f.push(b"b", 1_000_000)
    f.push(b"c", 1_999_999)
    f.push(b"d", 2_000_000)
    assert f.pull(3_000_000) == b"ad"
    assert f.counters.bytes_lost == 2


@pytest.mark.parametrize("bad", [dict(loss_pct=101), dict(corrupt_pct=-1), dict(latency_s=-0.1),
                                 dict(outages_s=((2.0, 1.0),))])
def test_bad_specs_are_refused(bad):
    with pytest.raises(ValueError):
        FaultSpec(**bad)


def test_faulty_transport_delays_writes_until_the_clock_passes():
    inner, clock = Replay(), ManualClock()
    t = FaultyTransport(inner, FaultSpec(latency_s=0.5), clock, seed=0)
    t.write(b"hello")
    assert inner.written == b""
    clock.t_us = 500_000
    inner.feed(b"in")
    assert t.read(0) == b""  # incoming bytes are delayed too
    assert inner.written == b"hello"
    clock.t_us = 1_000_000
    assert t.read(0) == b"in"



def test_burst_loss_keeps_the_lost_share_and_loses_runs():
    faults = ByteFaults(FaultSpec(loss_pct=5.0, burst_bytes=64), seed=3)
    lost = faults._lost_runs(400_000)
    assert 0.04 < lost.mean() < 0.06
    steps = np.diff(np.concatenate([[0], lost.astype(np.int8), [0]]))
    runs = np.flatnonzero(steps == -1) - np.flatnonzero(steps == 1)
    assert runs.min() >= 64 or runs.argmin() == len(runs) - 1  # runs merge, only the last may be cut
    assert np.median(runs) >= 64
