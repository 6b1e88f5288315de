"""The EKF and link benchmark groups time the work they name, with CPU time beside wall time."""

from __future__ import annotations

from agent.bench import ekf as ekf_bench
from agent.bench import link as link_bench


def test_the_ekf_bench_reports_wall_and_cpu_per_size_up_to_400_landmarks() -> None:
    assert 400 in ekf_bench.SIZES and 10 in ekf_bench.DENSE_SIZES
    result = ekf_bench.report(sizes=(3, 5), repeats=5, dense_sizes=(3,))
    assert set(result) == {"3", "5", "cpu_ms", "dense_cpu_ms", "vs_dense"} and set(result["cpu_ms"]) == {"3", "5"}
    assert result["3"] > 0 and result["5"] > 0 and all(v >= 0 for v in result["cpu_ms"].values())
    assert set(result["dense_cpu_ms"]) == set(result["vs_dense"]) == {"3"} and result["dense_cpu_ms"]["3"] > 0


def test_the_ekf_bench_times_the_map_and_the_dense_filter_in_turns_on_the_same_sightings(monkeypatch) -> None:
    """Each filter steps TURN sightings in a row, the dense one replaying the map's: the yardstick
    does the same work on the same data, and a burst of load falls on both alike."""
    from agent.bench import dense_ekf
    from agent.method.stochastic_map import StochasticMap

    calls: list[tuple[str, float]] = []
    update, dense_update = StochasticMap.update, dense_ekf.DenseEkf.update

    def spy(self, observations):
        observations = list(observations)
        calls.append(("map", observations[0].range_m))
        return update(self, observations)

    def dense_spy(self, j, range_m, bearing_rad, R):
        calls.append(("dense", range_m))
        return dense_update(self, j, range_m, bearing_rad, R)

    monkeypatch.setattr(StochasticMap, "update", spy)
    monkeypatch.setattr(dense_ekf.DenseEkf, "update", dense_spy)
    wall, cpu, dense_ms = ekf_bench.measure(4, repeats=2 * ekf_bench.TURN, dense=True)
    timed = calls[4:]  # after the four landmarks are mapped
    turn = ekf_bench.TURN
    assert [who for who, _ in timed] == (["map"] * turn + ["dense"] * turn) * 2
    for block in (timed[:2 * turn], timed[2 * turn:]):
        assert [r for _, r in block[:turn]] == [r for _, r in block[turn:]]
    assert wall > 0 and cpu >= 0 and dense_ms is not None and dense_ms >= 0
    assert ekf_bench.measure(4, repeats=3)[2] is None


def test_the_dense_yardstick_computes_the_plain_ekf_step_of_the_map() -> None:
    """With one linearisation and fixed noise, the map's sparse step and the textbook dense step are
    the same filter: the same mean and covariance after a predict and an update."""
    import math

    import numpy as np

    from agent.bench.dense_ekf import DenseEkf
    from agent.method.stochastic_map import MappingParams, StochasticMap
    from agent.models.motion_model import increment_variances
    from agent.models.robot_profile import load_robot_profile
    from agent.types import Observation, OdometryDelta

    noise = load_robot_profile("rover").motion_noise
    smap = StochasticMap(noise, MappingParams(relinearisations=0, adapt_noise=False))
    R = np.diag([0.05**2, math.radians(2.0) ** 2])
    for i, (r, b) in enumerate([(2.0, 0.3), (3.0, -1.0), (1.5, 2.0)]):
        smap.update([Observation(f"L{i}", r, b, R, 0)])
    dense = DenseEkf(smap.x, smap.P)
    delta = OdometryDelta(0, 0.2, 0.0, 0.1, 0.2)  # along the robot's x: the map's axes of travel are the dense filter's
    smap.predict(delta)
    dense.predict(delta.dx_m, delta.dy_m, delta.dtheta_rad, increment_variances(delta, noise))
    np.testing.assert_allclose(dense.x, smap.x, atol=1e-12)
    np.testing.assert_allclose(dense.P, smap.P, atol=1e-12)
    smap.update([Observation("L1", 3.05, -1.08, R, 0)])
    dense.update(5, 3.05, -1.08, R)
    np.testing.assert_allclose(dense.x, smap.x, atol=1e-9)
    np.testing.assert_allclose(dense.P, smap.P, atol=1e-9)


def test_the_link_bench_puts_the_agent_receive_path_and_pymavlink_on_one_stream() -> None:
    stream = link_bench.robot_stream(40)
    assert link_bench.receive_all(stream) == 30  # every message but the ten heartbeats, typed
    assert link_bench.parse_buffer_all(stream) == 40
    frames, n_messages = link_bench.camera_stream(3)
    chunks = -(-link_bench.FRAME_BYTES // 253)
    assert n_messages == 3 * (2 + chunks)  # a stamp, a handshake and the chunks of each frame
    assert link_bench.receive_all(frames) == 3 and link_bench.parse_buffer_all(frames) == n_messages
    rates = link_bench.decode_rates(40, 3)
    assert set(rates) == {"decode_msgs_per_s", "decode_cpu_msgs_per_s", "parse_buffer_cpu_msgs_per_s",
                          "decode_vs_parse_buffer", "camera_decode_cpu_msgs_per_s",
                          "camera_parse_buffer_cpu_msgs_per_s", "camera_decode_vs_parse_buffer"}
    assert all(v > 0 for v in rates.values())


def test_the_link_bench_times_the_agent_and_pymavlink_in_turn(monkeypatch) -> None:
    """A burst of load falls on both parsers alike: the rounds alternate them, each a whole stream."""
    calls: list[str] = []
    receive_all, parse_buffer_all = link_bench.receive_all, link_bench.parse_buffer_all

    def receive(stream: bytes) -> int:
        calls.append("receive")
        return receive_all(stream)

    def parse(stream: bytes) -> int:
        calls.append("parse_buffer")
        return parse_buffer_all(stream)

    monkeypatch.setattr(link_bench, "receive_all", receive)
    monkeypatch.setattr(link_bench, "parse_buffer_all", parse)
    link_bench.decode_rates(40, 3)
    assert calls == ["receive", "parse_buffer"] * 2 * link_bench.REPEATS  # robot messages, then camera frames


def test_the_association_bench_times_one_frame_of_six_ambiguous_observations_among_thirty_landmarks(
        monkeypatch) -> None:
    import agent.bench.timing as timing
    from agent.bench import association as association_bench
    from agent.method.stochastic_map import StochasticMap

    smap = association_bench.mapped()
    assert len(smap.landmark_ids) == 30 and set(map(smap.class_of, smap.landmark_ids)) == {"Y", "B"}
    frame = association_bench.frame(smap, association_bench.HEADING_ERROR_RAD)
    assert len(frame) == 6 and sorted(obs.class_id for obs in frame) == ["B"] * 3 + ["Y"] * 3
    calls: list[tuple[str, int, int]] = []  # (timed run, landmarks mapped, observations)
    associate = StochasticMap.associate
    timed_run = [""]

    def recorded(self, observations):
        calls.append((timed_run[0], len(self.landmark_ids), len(observations)))
        return associate(self, observations)

    def each_once(runs, repeats, *args):
        for name, run in runs.items():
            timed_run[0] = name
            run()
        return {name: timing.Timing(1.0, 0.5) for name in runs}

    monkeypatch.setattr(StochasticMap, "associate", recorded)
    monkeypatch.setattr(timing, "interleaved_timings", each_once)
    result = association_bench.measure()
    assert [c for c in calls if c[0]] == [("joint", 30, 6), ("nearest", 30, 6)]  # each timed call: one frame
    assert result == {"cpu_ms": 0.5, "wall_ms": 1.0, "nodes": result["nodes"],
                      "nearest_neighbour": {"cpu_ms": 0.5, "wall_ms": 1.0}} and result["nodes"] > 0
