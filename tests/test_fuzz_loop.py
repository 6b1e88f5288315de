"""Fuzzing a running agent loop: mutated frames of every inbound message type, byte-level and
valid-CRC nonsense fields, interleaved with an emulator's genuine stream of a known world on a
real transport, in simulated time (tests/fuzzed_visit.py). 10⁴ frames by default, 10⁶ under
`-m slow`, which also measures memory and the console's `status` time and prints a report.

What must hold afterwards: the loop never raised nor caught a fault, every mapped landmark is
one of the world's, genuine odometry is accepted again within 1 s (robot time) of the fuzz's
end, the map session never restarted, a map is learned only after the robot really finished
exploring and only of genuine landmarks, the robot is still alive, and every `status` answered
with strict JSON.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from agent.models.world import load_world
from agent.types import ExplorationStatus, HeadState, Observation, OdometrySample
from drivers import mavlink_codec as mc
from tests.frame_fuzzer import INBOUND_TYPES, FrameFuzzer
from tests.fuzzed_visit import WORLD, camera_transfer, fuzzed_visit, strict_json

# (mutated frames, of them per genuine frame, robot time of exploration at most)
SIZES = [pytest.param(10_000, 4.0, 20.0, id="1e4"),
         pytest.param(1_000_000, 40.0, 120.0, id="1e6", marks=pytest.mark.slow)]
RSS_GROWTH_MAX_MB = 10.0


@pytest.mark.parametrize(("n", "per_genuine", "exploration_s"), SIZES)
def test_a_running_loop_survives_fuzz_unpoisoned(n, per_genuine, exploration_s, tmp_path):
    slow = n > 10_000
    visit = fuzzed_visit(tmp_path / "envs.db", n, per_genuine, seed=7, exploration_s=exploration_s,
                         measure_rss=slow)
    report = visit.report()
    print(json.dumps(report))
    loop = visit.loop
    assert visit.counts.mutated == n
    assert set(visit.counts.by_type) == set(INBOUND_TYPES)
    assert visit.counts.byte_level > 0.4 * n and visit.counts.field_level > 0.4 * n
    assert loop.events.step_errors == 0, loop.events.last_step_error
    assert visit.junk_landmarks() == set()
    assert len(loop.pipeline.mapper.landmark_ids) >= loop.config.identify.min_landmarks
    assert visit.recovery_s is not None and visit.recovery_s <= 1.0
    assert loop.pipeline.session == 1 and loop.link.health().peer_alive
    # the robot finished exploring during the fuzz; the one map learned came after that, genuine
    assert visit.finished_at_s is not None and visit.fuzz_start_s < visit.finished_at_s < visit.fuzz_end_s
    assert len(visit.learned_at_s) == 1 and visit.learned_at_s[0] > visit.finished_at_s
    assert visit.learned_junk() == set()
    assert all(reply.endswith("\nOK") for reply in visit.status_replies)
    assert all(isinstance(strict_json(reply.split("\n")[0]), dict) for reply in visit.status_replies)
    if slow:
        assert visit.rss_after - visit.rss_before <= RSS_GROWTH_MAX_MB * 2**20


def _fuzzer(seed: int) -> FrameFuzzer:
    """A fuzzer that learned one genuine frame of every inbound type."""
    fuzzer = FrameFuzzer(np.random.default_rng(seed), burst_every=50)
    fuzzer.learn_camera_transfer(camera_transfer(load_world(WORLD), 0))
    codec = mc.MavlinkCodec(1, 1)
    cov = np.diag([0.01, 0.001])
    for msg in (mc.encode_odometry(codec.mav, OdometrySample(10**6, 1.0, 2.0, 0.3)),
                mc.encode_head(codec.mav, HeadState(10**6, 0.1, 0.2)),
                mc.encode_observation(codec.mav, Observation("RGB", 1.5, 0.2, cov, 10**6)),
                mc.encode_exploration(codec.mav, ExplorationStatus(10**6, False, 3)),
                mc.encode_heartbeat(codec.mav, 10, 0)):
        fuzzer.learn(codec.encode(msg))
    return fuzzer


def test_the_fuzzer_is_deterministic_and_its_field_level_frames_pass_the_crc():
    assert _fuzzer(3).frames(2000) == _fuzzer(3).frames(2000)
    fuzzer = _fuzzer(4)
    fuzzer.field_share = 1.0
    frames = [fuzzer.mutate() for _ in range(2000)]
    listener = mc.MavlinkCodec(255, 190)  # no peer: every valid frame is returned
    decoded = listener.decode(b"".join(frames))
    assert len(decoded) == len(frames) and listener.counters.bad_crc == 0
    genuine = {bytes(msg.get_payload()) for _, msg in fuzzer.templates.values()}
    changed = sum(bytes(d.get_payload()) not in genuine for d in decoded)
    assert changed > 0.9 * len(frames)  # nonsense now and then equals the genuine value
