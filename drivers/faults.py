"""Byte-level fault injection for any byte stream: loss, corruption, latency with jitter,
outage windows. Seeded and driven by an injected clock, so a run repeats exactly.

`ByteFaults` is the pure part (bytes and a time in, delayed bytes out); `FaultyTransport`
wraps a transport with one injector per direction.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from agent.ports import Clock
from drivers.transport import Transport


@dataclass(frozen=True)
class FaultSpec:
    """loss_pct / corrupt_pct: share of bytes (0..100) dropped / replaced.

    burst_bytes: bytes are lost in runs of this length (a UART FIFO overrun drops a run, not
    single bytes); a run starts at a byte with chance loss_pct / burst_bytes, so the share of
    lost bytes stays loss_pct. 1 loses single bytes independently.

    latency_s + U(0, jitter_s) delays each write (order is kept, as on a serial line);
    outages_s: (start_s, end_s) windows, from the injector's creation, in which every byte is lost.
    """

    loss_pct: float = 0.0
    corrupt_pct: float = 0.0
    latency_s: float = 0.0
    jitter_s: float = 0.0
    outages_s: tuple[tuple[float, float], ...] = ()
    burst_bytes: int = 1

    def __post_init__(self) -> None:
        if self.burst_bytes < 1:
            raise ValueError("burst_bytes must be at least 1")
        if not (0 <= self.loss_pct <= 100 and 0 <= self.corrupt_pct <= 100):
            raise ValueError("loss_pct and corrupt_pct are percentages in 0..100")
        if self.latency_s < 0 or self.jitter_s < 0 or any(end < start for start, end in self.outages_s):
            raise ValueError("latency, jitter and outage windows must be non-negative and ordered")


@dataclass
class FaultCounters:
    bytes_in: int = 0
    bytes_lost: int = 0
    bytes_corrupted: int = 0


class ByteFaults:
    """One direction of a faulty stream. push() bytes at a time, pull() what is due by then."""

    def __init__(self, spec: FaultSpec, seed: int, start_us: int = 0):
        self.spec = spec
        self.counters = FaultCounters()
        self._rng = np.random.default_rng(seed)
        self._start_us = start_us
        self._queue: deque[tuple[int, bytes]] = deque()
        self._last_release_us = start_us

    def _in_outage(self, now_us: int) -> bool:
        t_s = (now_us - self._start_us) / 1e6
        return any(start <= t_s < end for start, end in self.spec.outages_s)

    def push(self, data: bytes, now_us: int) -> None:
        n = len(data)
        self.counters.bytes_in += n
        if n == 0:
            return
        if self._in_outage(now_us):
            self.counters.bytes_lost += n
            return
        buf = np.frombuffer(data, dtype=np.uint8).copy()
        if self.spec.corrupt_pct > 0:
            hit = self._rng.random(n) < self.spec.corrupt_pct / 100
            # XOR with a non-zero byte: a corrupted byte always differs from the original
            buf[hit] ^= self._rng.integers(1, 256, size=int(hit.sum()), dtype=np.uint8)
            self.counters.bytes_corrupted += int(hit.sum())
        if self.spec.loss_pct > 0:
            keep = ~self._lost_runs(n)
            self.counters.bytes_lost += n - int(keep.sum())
            buf = buf[keep]
        delay_us = int((self.spec.latency_s + self._rng.uniform(0, self.spec.jitter_s)) * 1e6)
        release_us = max(now_us + delay_us, self._last_release_us)
        self._last_release_us = release_us
        self._queue.append((release_us, buf.tobytes()))

    def _lost_runs(self, n: int) -> np.ndarray:
        """(n,) True for bytes inside a lost run (runs of burst_bytes, cut at the end of the data)."""
        burst = self.spec.burst_bytes
        starts = np.flatnonzero(self._rng.random(n) < self.spec.loss_pct / 100 / burst)
        edges = np.zeros(n + burst + 1, dtype=np.int32)
        np.add.at(edges, starts, 1)
        np.add.at(edges, starts + burst, -1)
        return np.cumsum(edges[:n]) > 0

    def pull(self, now_us: int) -> bytes:
        out = []
        while self._queue and self._queue[0][0] <= now_us:
            out.append(self._queue.popleft()[1])
        return b"".join(out)


class FaultyTransport:
    """A transport whose bytes, both ways, pass through ByteFaults (seeds `seed` and `seed+1`)."""

    def __init__(self, inner: Transport, spec: FaultSpec, clock: Clock, seed: int = 0):
        self.inner = inner
        self.clock = clock
        now_us = clock.now_us()
        self.outgoing = ByteFaults(spec, seed, now_us)
        self.incoming = ByteFaults(spec, seed + 1, now_us)
        self.description = f"{inner.description} (faulty)"

    @property
    def peer_path(self) -> str | None:
        return getattr(self.inner, "peer_path", None)

    @property
    def attached(self) -> bool | None:
        return getattr(self.inner, "attached", None)

    def read(self, timeout_s: float) -> bytes:
        self._flush()
        self.incoming.push(self.inner.read(timeout_s), self.clock.now_us())
        return self.incoming.pull(self.clock.now_us())

    def write(self, data: bytes) -> None:
        self.outgoing.push(data, self.clock.now_us())
        self._flush()

    def _flush(self) -> None:
        due = self.outgoing.pull(self.clock.now_us())
        if due:
            self.inner.write(due)

    def close(self) -> None:
        self.inner.close()
