"""JSON as envid prints and writes it: strict JSON, never `NaN` or `Infinity`.

Python's json module writes a non-finite float as `NaN`/`Infinity`, which is not JSON and which a
reader takes as a number. Results carry no such values (absent scores are null and inputs are
bounded, agent.models.bounds); should one slip through, the output is refused with an error
instead of being printed.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

from agent.errors import EnvidError


def json_text(data: Any, default: Callable[[Any], Any] | None = None) -> str:
    """`data` as one line of strict JSON; EnvidError when it holds NaN or an infinity."""
    try:
        return json.dumps(data, allow_nan=False, default=default)
    except ValueError as exc:
        raise EnvidError(f"a result holds a number that is not finite; nothing was printed ({exc})") from exc
