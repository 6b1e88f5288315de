"""Whether the commands that draw figures can: matplotlib is an optional extra.

Without it (`pip install '.[plots]'` adds it) a command still does its work and says, in one
line on stderr, which figures it left out and how to get them.
"""

from __future__ import annotations

import sys

INSTALL_HINT = "python3 -m pip install '.[plots]'"


def plots_available(skipped: str) -> bool:
    """True when `agent.offline.plots` imports; else False after one line naming the `skipped`
    figures (any other import error is raised: a fault, not a missing extra)."""
    try:
        import agent.offline.plots  # noqa: F401
    except ModuleNotFoundError as exc:
        if exc.name is None or exc.name.split(".")[0] != "matplotlib":
            raise
        print(f"envid: figures skipped ({skipped}): matplotlib is not installed; {INSTALL_HINT} draws them",
              file=sys.stderr)
        return False
    return True
