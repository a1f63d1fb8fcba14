"""Progress bars for long-running commands (collect, train, export, the benchmark), from tqdm.

A bar is drawn on stderr only when stderr is a terminal; in CI, in a pipe or under `--json` it stays
quiet (the command's own result lines are unchanged). One helper so every command looks the same.
"""

from __future__ import annotations

import sys
from typing import Any


def bar(total: float | None, desc: str, unit: str = "it", enabled: bool | None = None, **kwargs: Any) -> Any:
    """A tqdm bar on stderr; `enabled=None`: drawn when stderr is a terminal. Use as a context manager and
    call `.update(n)`; a disabled bar accepts the same calls and draws nothing."""
    from tqdm import tqdm

    show = sys.stderr.isatty() if enabled is None else enabled
    return tqdm(
        total=total, desc=desc, unit=unit, disable=not show, file=sys.stderr, leave=False, dynamic_ncols=True, **kwargs
    )
