"""The results of a long command's jobs, streamed to a JSONL file as they finish, so that a run
that is stopped (a cluster node lost, Ctrl-C, a reboot) loses nothing: `--resume` reads them
back and runs only the jobs the file lacks.

The file's first line names what it holds: `{"envid_results": 1, "command": ..., "setting": ...}`,
the setting being everything that decides the jobs' results (suite, seeds, the agent's
configuration, the stored maps' digest, the envid code's digest, ...). Each further line is one finished job:
`{"job": KEY, "result": ...}`, KEY naming the job (its part of the command and its world, seed,
...), written whole, flushed and synced before the next. A resumed run refuses a file whose
setting differs (its results would not be this run's), and a line that is not a job's result;
a last line cut short by the stop is dropped, and that job runs again.

Without `--resume` a new file replaces the old one.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import IO, Any

from agent.errors import EnvidError
from agent.runtime.json_text import json_text

FORMAT_VERSION = 1
#: A line longer than this is not one this module wrote (a job's result is kilobytes).
MAX_LINE_BYTES = 64 * 2**20


class Journal:
    """The results file of one run of `command` with `setting` (module docstring)."""

    def __init__(self, path: str | Path, command: str, setting: dict[str, Any], resume: bool):
        self.path = Path(path)
        # As the file gives it back (tuples as lists), so that a resumed run compares like with like.
        header = json.loads(json_text({"envid_results": FORMAT_VERSION, "command": command, "setting": setting}))
        self._done: dict[str, Any] = {}
        try:
            if resume and self.path.exists():
                end = self._read(header)
                self._file: IO[str] = open(self.path, "r+", encoding="utf-8")
                self._file.truncate(end)  # a line cut short by the stop goes; its job runs again
                self._file.seek(end)
            else:
                self.path.parent.mkdir(parents=True, exist_ok=True)
                self._file = open(self.path, "w", encoding="utf-8")
                self._append(header)
        except OSError as exc:
            raise EnvidError(f"{self.path}: cannot keep the results file ({exc.strerror or exc})") from exc

    @property
    def done(self) -> int:
        """Jobs whose results the file holds."""
        return len(self._done)

    def result(self, key: str) -> Any | None:
        """The stored result of job `key` (as written: plain data), or None."""
        return self._done.get(key)

    def record(self, key: str, result: Any) -> None:
        """Job `key` finished with `result` (plain data)."""
        self._append({"job": key, "result": result})
        self._done[key] = result

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> Journal:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _append(self, data: dict[str, Any]) -> None:
        try:
            self._file.write(json_text(data) + "\n")
            self._file.flush()
            os.fsync(self._file.fileno())
        except OSError as exc:  # a full disk, a lost mount: the results so far stay in the file
            raise EnvidError(f"{self.path}: cannot write the results file ({exc.strerror or exc}); the jobs "
                             "recorded so far are kept (--resume)") from exc

    def _read(self, header: dict[str, Any]) -> int:
        """Load the finished jobs; the byte offset after the last whole line."""
        end = 0
        with open(self.path, "rb") as f:
            for number, raw in enumerate(iter(lambda: f.readline(MAX_LINE_BYTES + 1), b""), start=1):
                if not raw.endswith(b"\n"):
                    if len(raw) > MAX_LINE_BYTES:
                        raise self._error(number, f"a line of over {MAX_LINE_BYTES} bytes")
                    print(f"{self.path}: line {number} was cut short by the stop; its job runs again",
                          file=sys.stderr)
                    break
                try:
                    data = json.loads(raw)
                except (ValueError, UnicodeDecodeError) as exc:
                    raise self._error(number, f"not JSON ({exc})") from exc
                if number == 1:
                    self._check_header(data, header)
                elif not (isinstance(data, dict) and set(data) == {"job", "result"} and isinstance(data["job"], str)):
                    raise self._error(number, 'expected {"job": KEY, "result": ...}')
                else:
                    self._done[data["job"]] = data["result"]
                end += len(raw)
        return end

    def _check_header(self, data: Any, header: dict[str, Any]) -> None:
        if not (isinstance(data, dict) and data.get("envid_results") == FORMAT_VERSION):
            raise self._error(1, "not an envid results file (no envid_results header)")
        if data.get("command") != header["command"] or data.get("setting") != header["setting"]:
            differ = sorted(k for k in set(header["setting"]) | set(data.get("setting") or {})
                            if (data.get("setting") or {}).get(k) != header["setting"].get(k))
            raise EnvidError(f"{self.path}: holds the results of another run ({data.get('command')!r}, setting "
                             f"differs in {', '.join(differ) or 'nothing'}): resume with the same arguments, "
                             "or leave out --resume to start again")

    def _error(self, number: int, text: str) -> EnvidError:
        return EnvidError(f"{self.path}: line {number}: {text}; not resumed (remove the file to start again)")
