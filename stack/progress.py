"""Progress bars for long-running commands (collect, train, export, the benchmark), from tqdm.

A bar is drawn on stderr only when stderr is a terminal; in CI, in a pipe or under `--json` it stays
quiet (the command's own result lines are unchanged). One helper so every command looks the same.
"""

from __future__ import annotations

import sys
from typing import Any


def bar(
    total: float | None, desc: str, unit: str = "it", enabled: bool | None = None, file: Any = None, **kwargs: Any
) -> Any:
    """A tqdm bar on `file` (stderr); `enabled=None`: drawn when that stream is a terminal. Use as a context
    manager or close it; call `.update(n)`; a disabled bar accepts the same calls and draws nothing."""
    from tqdm import tqdm

    stream = sys.stderr if file is None else file
    show = bool(getattr(stream, "isatty", lambda: False)()) if enabled is None else enabled
    return tqdm(
        total=total, desc=desc, unit=unit, disable=not show, file=stream, leave=False, dynamic_ncols=True, **kwargs
    )
