"""The EKF and link benchmark groups time the work they name, with CPU time beside wall time."""

from __future__ import annotations

from agent.bench import ekf as ekf_bench
from agent.bench import link as link_bench


def test_the_ekf_bench_reports_wall_and_cpu_per_size_up_to_400_landmarks() -> None:
    assert 400 in ekf_bench.SIZES
    result = ekf_bench.report(sizes=(3, 5), repeats=5)
    assert set(result) == {"3", "5", "cpu_ms"} and set(result["cpu_ms"]) == {"3", "5"}
    assert result["3"] > 0 and result["5"] > 0 and all(v >= 0 for v in result["cpu_ms"].values())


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
