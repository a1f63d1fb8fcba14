"""Sanity bounds for messages that decode but may not be sane (docs/concepts/design.md, principle 8).

Every consumer checks what it reads with these, and raises `InsaneMessage` (a ValueError) with the
field and the reason; the runtime counts it as a rejection on that topic and logs one line per topic
per period. The bounds are generous for a ground robot and tight enough that nothing downstream
overflows (a 10^9-cell grid, a timestamp the protobuf library cannot convert, a NaN in a map).
"""

from __future__ import annotations

import math

import numpy as np

MAX_GRID_SIDE = 4096  # cells per side
MAX_GRID_CELLS = 1 << 22  # 4 Mi cells (2048 × 2048)
MIN_RESOLUTION_M = 1e-3
MAX_RESOLUTION_M = 1e3
MAX_COORD_M = 1e7  # |x|, |y| of any position, origin or goal (10 000 km)
MAX_SPEED = 100.0  # m/s: s_max of a speed map, speeds of a sample
MAX_STAMP_S = 1e10  # |stamp| in seconds (year 2286): beyond it protobuf Timestamps overflow


class InsaneMessage(ValueError):
    """A decoded message whose content is out of bounds; the text names the field and the reason."""


def finite_coord(value: float, field: str) -> float:
    if not math.isfinite(value) or abs(value) > MAX_COORD_M:
        raise InsaneMessage(f"{field} = {value!r}: must be finite and within ±{MAX_COORD_M:g} m")
    return float(value)


def stamp_ns(timestamp, field: str = "timestamp") -> int:
    """A google.protobuf.Timestamp → int ns, refusing values the library cannot convert or no robot sees."""
    s, n = timestamp.seconds, timestamp.nanos
    if abs(s) > MAX_STAMP_S or not 0 <= n < 1_000_000_000:
        raise InsaneMessage(f"{field} = {s} s + {n} ns: out of range (|seconds| <= {MAX_STAMP_S:g}, 0 <= nanos < 1e9)")
    return s * 1_000_000_000 + n


def check_int_stamp(value: int, field: str = "stamp_ns") -> int:
    if abs(value) > MAX_STAMP_S * 1e9:
        raise InsaneMessage(f"{field} = {value}: out of range (|stamp| <= {MAX_STAMP_S:g} s)")
    return value


def check_grid_geometry(width: int, height: int, resolution: float, origin: tuple[float, float]) -> None:
    """Grid size, cell size and origin bounds (called by msgs.grid.msg_to_grid for every grid read)."""
    if not (0 < width <= MAX_GRID_SIDE and 0 < height <= MAX_GRID_SIDE and width * height <= MAX_GRID_CELLS):
        raise InsaneMessage(
            f"grid of {height}×{width} cells: each side must be 1..{MAX_GRID_SIDE} and at most {MAX_GRID_CELLS} cells"
        )
    if not (math.isfinite(resolution) and MIN_RESOLUTION_M <= resolution <= MAX_RESOLUTION_M):
        raise InsaneMessage(
            f"grid cell_size = {resolution!r}: must be in [{MIN_RESOLUTION_M:g}, {MAX_RESOLUTION_M:g}] m"
        )
    finite_coord(origin[0], "grid origin x")
    finite_coord(origin[1], "grid origin y")


def check_speed_layers(layers: np.ndarray, s_max: float) -> None:
    """Risk-adjusted speed layers: finite, unknown cells negative, known ones at most s_max."""
    if not (math.isfinite(s_max) and 0 < s_max <= MAX_SPEED):
        raise InsaneMessage(f"speed map s_max {s_max!r} m/s: must be in (0, {MAX_SPEED:g}]")
    if not np.isfinite(layers).all():
        bad = int((~np.isfinite(layers)).sum())
        raise InsaneMessage(f"speed map has {bad} non-finite cells (NaN or inf)")
    top = float(layers.max()) if layers.size else 0.0
    if top > s_max * (1 + 1e-6) + 1e-6:
        raise InsaneMessage(f"speed map value {top:g} m/s exceeds the layers' s_max {s_max:g} m/s")
