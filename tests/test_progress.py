"""The one progress mechanism: whole lines off a terminal, a redrawn line on one, rate and time left."""

from __future__ import annotations

import io
import subprocess
import sys

import pytest

from agent.commands.progress import Progress, duration_text
from tests.conftest import REPO


class Stream(io.StringIO):
    def __init__(self, tty: bool):
        super().__init__()
        self.tty = tty

    def isatty(self) -> bool:
        return self.tty


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_counted_lines_off_a_terminal_every_tenth_with_rate_and_time_left() -> None:
    stream, clock = Stream(tty=False), Clock()
    progress = Progress("eval", 100, stream=stream, clock=clock)
    for _ in range(100):
        clock.t += 0.5  # two jobs a second
        progress.advance()
    lines = stream.getvalue().splitlines()
    assert "\r" not in stream.getvalue() and stream.getvalue().endswith("\n")
    assert len(lines) == 11  # the first job, then one line a tenth
    assert lines[0] == "eval: 1/100, 2/s, 50 s left"
    assert lines[5] == "eval: 51/100, 2/s, 24 s left"  # 24.5 s, rounded half to even
    assert lines[-1] == "eval: 100/100, 2/s, in 50 s"


def test_open_ended_lines_off_a_terminal_are_rate_limited_and_the_last_is_always_written() -> None:
    stream, clock = Stream(tty=False), Clock()
    progress = Progress("Dataset1 robot 1", stream=stream, clock=clock, line_s=10.0)
    for i in range(100):
        clock.t = float(i)
        progress.show(f"{i} s of data")
    progress.close("done")
    lines = stream.getvalue().splitlines()
    assert lines == [f"Dataset1 robot 1: {i} s of data" for i in range(0, 100, 10)] + ["Dataset1 robot 1: done"]


def test_on_a_terminal_one_line_is_redrawn_in_place_and_ends_with_a_newline() -> None:
    stream, clock = Stream(tty=True), Clock()
    progress = Progress("eval", 4, stream=stream, clock=clock, width=4)
    for _ in range(4):
        clock.t += 1.0
        progress.advance()
    text = stream.getvalue()
    assert text.count("\n") == 1 and text.endswith("\n")
    assert text.split("\r")[-1] == "\x1b[Keval: [####] 4/4, 1/s, in 4 s\n"
    assert "eval: [#...] 1/4, 1/s, 3 s left" in text


@pytest.mark.parametrize("seconds, text", [(0.4, "0 s"), (42, "42 s"), (185, "3 min 05 s"), (7620, "2 h 07 min")])
def test_durations_read_as_people_write_them(seconds, text) -> None:
    assert duration_text(seconds) == text


def test_dataset_progress_off_a_terminal_is_whole_lines_on_stderr(tmp_path, shared_data) -> None:
    done = subprocess.run([sys.executable, "-m", "agent", "dataset", "mrclam", str(shared_data / "mrclam" / "Dataset1"),
                           "--robot", "1", "--minutes", "1", "--export", str(tmp_path / "m.yaml")],
                          cwd=REPO, capture_output=True, timeout=300)  # bytes: text mode would turn \r into \n
    stderr = done.stderr.decode()
    assert done.returncode == 0, stderr
    assert b"s of data" not in done.stdout
    progress = [line for line in stderr.split("\n") if line.startswith("Dataset1 robot 1: ")]
    assert progress and "\r" not in stderr
    assert all(line.count("s of data") == 1 for line in progress)  # never two reports run together


def _double(job: range, context: int) -> int:
    return len(job) * context


def test_jobs_of_several_visits_count_visits_in_order_whatever_the_processes(capsys) -> None:
    from agent.commands.executors import InProcess, LocalProcesses
    from agent.commands.parallel import JobRunner

    jobs = [range(0, 3), range(3, 5), range(5, 10)]
    for executor in (InProcess(), LocalProcesses(2)):
        assert JobRunner(executor).map(_double, jobs, 2, "visits", units=len) == [6, 4, 10]
        assert capsys.readouterr().err.splitlines()[-1].startswith("visits: 10/10, ")
