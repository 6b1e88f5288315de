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
    rates = link_bench.decode_rates(40)
    assert set(rates) == {"decode_msgs_per_s", "decode_cpu_msgs_per_s", "parse_buffer_cpu_msgs_per_s",
                          "decode_vs_parse_buffer"}
    assert all(v > 0 for v in rates.values())
