"""JSON as envid prints and writes it: strict JSON, never `NaN` or `Infinity`.

Python's json module writes a non-finite float as `NaN`/`Infinity`, which is not JSON and which a
reader takes as a number. Results carry no such values (absent scores are null and inputs are
bounded, agent.models.bounds); should one slip through, the output is refused with an error
instead of being printed.

Every JSON object a command prints (or writes a line of, `--trace`) and the console's `status`
reply carry `schema_version` at their top level: the version of the documented key set
(docs/schema/). It changes only when a key is renamed or removed or changes meaning; a key
added within a version is not a change a reader must prepare for beyond ignoring it.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

from agent.errors import EnvidError

#: The version of the JSON key set of every output (docs/schema/README.md).
SCHEMA_VERSION = 1


def json_text(data: Any, default: Callable[[Any], Any] | None = None) -> str:
    """`data` as one line of strict JSON; EnvidError when it holds NaN or an infinity."""
    try:
        return json.dumps(data, allow_nan=False, default=default)
    except ValueError as exc:
        raise EnvidError(f"a result holds a number that is not finite; nothing was printed ({exc})") from exc


def versioned(data: dict[str, Any]) -> dict[str, Any]:
    """`data` as a top-level output object: `schema_version` first, then its keys."""
    return {"schema_version": SCHEMA_VERSION, **data}
