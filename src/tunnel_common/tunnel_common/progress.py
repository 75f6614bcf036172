"""Progress lines and bars: what a command is doing during a wait the user would otherwise sit
through in silence (loading a world, loading or compiling the kernels, flying a simulation,
opening a bag).

They go to stderr, and only when stderr is a terminal, as tqdm's bars do (``disable=None``): a
pipe, a log file or a test's capture gets the results and the one-line errors only (a bad input
still prints exactly one line there).

A node logs its long steps (start-up: loading the kernels, building the world; shutdown: writing
the plots) on its child logger ``<node>.progress`` (:data:`PROGRESS_LOGGER`,
``tunnel_common.node_support.progress_logger``); the orchestrator relays those lines of the
nodes' logs to its console.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from typing import Any, TextIO

Say = Callable[[str], None]
#: The name of a node's child logger whose lines the orchestrator relays (``[<node>.progress]``).
PROGRESS_LOGGER = "progress"


def terminal_say(prefix: str, stream: TextIO | None = None) -> Say | None:
    """A printer of progress lines ``<prefix>: <text>`` on ``stream`` (default stderr), or None
    when it is not a terminal."""
    out = stream or sys.stderr
    isatty = getattr(out, "isatty", None)
    if not (callable(isatty) and isatty()):
        return None
    return lambda text: print(f"{prefix}: {text}", file=out, flush=True)


def quiet(_text: str) -> None:
    """A Say that says nothing."""


def bar(total: float | None, unit: str, desc: str, enabled: bool = True) -> Any:
    """A tqdm bar on stderr (off unless ``enabled`` and stderr is a terminal; it disappears when
    closed): ``.update(n)``, ``.close()``."""
    from tqdm import tqdm

    return tqdm(total=total, unit=unit, desc=desc, file=sys.stderr, disable=None if enabled else True,
                mininterval=0.5, leave=False, bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total:.1f} "
                "{unit} [{elapsed}<{remaining}]" if total else None)
