"""Progress of a long command, on stderr: the one mechanism every command uses.

On a terminal the line is redrawn in place (at most `redraw_s` apart); otherwise — a log file,
CI, a pipe — it is written as plain lines, a line when a tenth of the jobs more is done or
`line_s` of wall time has passed, so logs stay readable and never hold carriage returns.
The last line always ends with a newline. Progress never goes to stdout, which `--json` keeps
for its one object.

Two kinds: counted work (`advance`: jobs done of a known total, with the rate and the time
left) and open-ended work (`show`: a text such as the data time replayed so far).

Our own module, not a progress library: the agent's robots run without one, the behaviour
off a terminal (whole lines, rate-limited) is what logs need, and counted lines with rate and
ETA take a few lines here.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import TextIO


def duration_text(seconds: float) -> str:
    """`42 s`, `3 min 05 s`, `2 h 07 min`."""
    s = max(round(seconds), 0)
    if s < 60:
        return f"{s} s"
    if s < 3600:
        return f"{s // 60} min {s % 60:02d} s"
    return f"{s // 3600} h {s % 3600 // 60:02d} min"


class Progress:
    """What is done so far of `what` (module docstring). total: jobs in all (None: open-ended)."""

    def __init__(self, what: str, total: int | None = None, *, stream: TextIO | None = None,
                 clock: Callable[[], float] = time.monotonic, redraw_s: float = 0.5, line_s: float = 10.0,
                 width: int = 30):
        self.what, self.total, self.width = what, total, width
        self.stream = stream or sys.stderr
        self.clock = clock
        self.redraw_s, self.line_s = redraw_s, line_s
        self.done = 0
        self._resumed = 0  # done before this run: not in the rate
        self._tty = self.stream.isatty()
        self._started = clock()
        self._shown_at = -float("inf")
        self._next_count = 0

    def resumed(self, n: int) -> None:
        """n jobs were done by an earlier run: counted as done, not in the rate (a line says so)."""
        self.done += n
        self._resumed += n
        if n:
            self._write(f"{self.what}: {n}/{self.total} done by an earlier run", final=True)
            self._next_count = self.done

    def advance(self, n: int = 1) -> None:
        """n more jobs done."""
        self.done += n
        finished = self.total is not None and self.done >= self.total
        due_count = self.done >= self._next_count
        if self._emit(self._counted_text(), final=finished, due=due_count) and not self._tty:
            self._next_count = self.done + max(1, -(-(self.total or 0) // 10))  # a tenth, rounded up

    def show(self, text: str) -> None:
        """Open-ended progress: `what: text`, rate-limited."""
        self._emit(f"{self.what}: {text}", final=False, due=False)

    def close(self, text: str | None = None) -> None:
        """The last line (the counted state, or `what: text`), always written, with its newline."""
        line = f"{self.what}: {text}" if text is not None else self._counted_text()
        self._write(line, final=True)

    def _counted_text(self) -> str:
        elapsed = self.clock() - self._started
        rate = (self.done - self._resumed) / elapsed if elapsed > 0 else 0.0
        parts = [f"{self.done}/{self.total}" if self.total is not None else str(self.done)]
        if rate > 0:
            parts.append(f"{rate:.3g}/s")
            if self.total is not None and self.done < self.total:
                parts.append(f"{duration_text((self.total - self.done) / rate)} left")
            else:
                parts.append(f"in {duration_text(elapsed)}")
        bar = ""
        if self._tty and self.total:
            filled = self.width * min(self.done, self.total) // self.total
            bar = f"[{'#' * filled}{'.' * (self.width - filled)}] "
        return f"{self.what}: {bar}{', '.join(parts)}"

    def _emit(self, line: str, final: bool, due: bool) -> bool:
        """Write the line if it is final, due, or its interval has passed; True if written."""
        now = self.clock()
        interval = self.redraw_s if self._tty else self.line_s
        if not (final or due or now - self._shown_at >= interval):
            return False
        self._write(line, final)
        return True

    def _write(self, line: str, final: bool) -> None:
        self._shown_at = self.clock()
        if self._tty:
            end = "\n" if final else ""
            print(f"\r\x1b[K{line}", end=end, file=self.stream, flush=True)
        else:
            print(line, file=self.stream, flush=True)
