"""Semantic grid ⇄ foxglove.Grid: field "label" (INT8, −1 unknown) then "p_<class>" (FLOAT32) per cell.

Cell layout (packed, little-endian): offset 0 label:int8, offset 1 + 4k p_<class_names[k]>:float32;
cell_stride = 1 + 4C, row_stride = W · cell_stride, pose = grid origin (corner of cell (0, 0)).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from foxglove_schemas_protobuf.Grid_pb2 import Grid

from stack.msgs.grid import grid_to_msg, msg_to_grid

LABEL_FIELD = "label"
PROB_PREFIX = "p_"


def semantic_grid_to_msg(labels: np.ndarray, probs: np.ndarray, class_names: Sequence[str],
                         origin: tuple[float, float], resolution: float, stamp_ns: int = 0,
                         frame_id: str = "odom", extra_fields: dict[str, np.ndarray] | None = None) -> Grid:
    """H×W int8 labels + C×H×W probabilities (+ optional H×W float32 fields, e.g. stall_memory) → foxglove.Grid."""
    if probs.shape[0] != len(class_names) or probs.shape[1:] != labels.shape:
        raise ValueError(f"probabilities {probs.shape} do not match labels {labels.shape} "
                         f"and {len(class_names)} classes")
    fields: dict[str, np.ndarray] = {LABEL_FIELD: labels.astype(np.int8, copy=False)}
    for k, name in enumerate(class_names):
        fields[PROB_PREFIX + name] = probs[k].astype(np.float32, copy=False)
    for name, values in (extra_fields or {}).items():
        fields[name] = values.astype(np.float32, copy=False)
    return grid_to_msg(fields, origin, resolution, frame_id=frame_id, stamp_ns=stamp_ns)


def msg_to_semantic_grid(msg: Grid) -> tuple[np.ndarray, np.ndarray, list[str], tuple[float, float], float]:
    """foxglove.Grid → (labels H×W int8, probs C×H×W float32, class_names, origin, resolution)."""
    fields, origin, resolution = msg_to_grid(msg)
    if LABEL_FIELD not in fields:
        raise ValueError(f"semantic grid has no '{LABEL_FIELD}' field (fields: {', '.join(fields)})")
    class_names = [name[len(PROB_PREFIX):] for name in fields if name.startswith(PROB_PREFIX)]
    labels = fields[LABEL_FIELD].astype(np.int8, copy=False)
    if class_names:
        probs = np.stack([fields[PROB_PREFIX + name].astype(np.float32, copy=False) for name in class_names])
    else:
        probs = np.zeros((0, *labels.shape), dtype=np.float32)
    return labels, probs, class_names, origin, resolution
