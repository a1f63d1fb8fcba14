"""Map-layer contracts: which named fields each map topic's foxglove.Grid carries, and their encode/decode.

Producers and consumers both import from here, so neither depends on the other's node.

- Semantic grid (mapping/semantic_map, sim/truth_map): field "label" (INT8, −1 unknown), then one
  "p_<class>" (FLOAT32) per class, in class order. Cell layout (packed, little-endian): offset 0
  label:int8, offset 1 + 4k p_<class_names[k]>:float32; cell_stride = 1 + 4C.
- Speed map (speedmap/speed_map): one FLOAT32 field per commanded-speed layer, named by its range
  "speed@LO-HI" (m/s, two decimals) so the map describes itself and s_max is the last HI; optionally
  a UINT8 "ood" annotation field (values in stack/speedmap/ood.py) and, when the model carries a stall
  hazard, one FLOAT32 "hazard@LO-HI" field per layer (stalls per metre, −1 unknown; the stall_hazard
  critic's input).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from foxglove_schemas_protobuf.Grid_pb2 import Grid

from stack.msgs.grid import grid_from_cell_records, grid_to_msg, msg_to_cells, msg_to_grid, pack_cell_records

LABEL_FIELD = "label"
PROB_PREFIX = "p_"
LAYER_PREFIX = "speed@"
OOD_FIELD = "ood"
HAZARD_PREFIX = "hazard@"
STALL_MEMORY_FIELD = "stall_memory"  # optional semantic-grid field: 0..1 per cell, 1 = a fresh stall mark


# ----- semantic grid ---------------------------------------------------------------------------------
def class_names_of(field_names: Sequence[str]) -> list[str]:
    """The class names of a semantic grid's "p_<class>" fields, in field order."""
    return [name[len(PROB_PREFIX) :] for name in field_names if name.startswith(PROB_PREFIX)]


def semantic_grid_to_msg(
    labels: np.ndarray,
    probs: np.ndarray,
    class_names: Sequence[str],
    origin: tuple[float, float],
    resolution: float,
    stamp_ns: int = 0,
    frame_id: str = "odom",
    extra_fields: dict[str, np.ndarray] | None = None,
) -> Grid:
    """H×W int8 labels + C×H×W probabilities (+ optional H×W float32 fields, e.g. stall_memory) → foxglove.Grid."""
    if probs.shape[0] != len(class_names) or probs.shape[1:] != labels.shape:
        raise ValueError(
            f"probabilities {probs.shape} do not match labels {labels.shape} and {len(class_names)} classes"
        )
    fields: dict[str, np.ndarray] = {LABEL_FIELD: labels.astype(np.int8, copy=False)}
    for k, name in enumerate(class_names):
        fields[PROB_PREFIX + name] = probs[k].astype(np.float32, copy=False)
    for name, values in (extra_fields or {}).items():
        fields[name] = values.astype(np.float32, copy=False)
    return grid_to_msg(fields, origin, resolution, frame_id=frame_id, stamp_ns=stamp_ns)


def msg_to_semantic_grid(msg: Grid) -> tuple[np.ndarray, np.ndarray, list[str], tuple[float, float], float]:
    """foxglove.Grid → (labels H×W int8, probs C×H×W float32, class_names, origin, resolution)."""
    return msg_to_semantic_grid_and_extras(msg)[:5]


def msg_to_semantic_grid_and_extras(
    msg: Grid,
) -> tuple[np.ndarray, np.ndarray, list[str], tuple[float, float], float, dict[str, np.ndarray]]:
    """msg_to_semantic_grid plus the grid's other fields by name (e.g. stall_memory), from one decode."""
    fields, origin, resolution = msg_to_grid(msg)
    if LABEL_FIELD not in fields:
        raise ValueError(f"semantic grid has no '{LABEL_FIELD}' field (fields: {', '.join(fields)})")
    class_names = class_names_of(list(fields))
    labels = fields.pop(LABEL_FIELD).astype(np.int8, copy=False)
    if class_names:
        probs = np.stack([fields.pop(PROB_PREFIX + name).astype(np.float32, copy=False) for name in class_names])
    else:
        probs = np.zeros((0, *labels.shape), dtype=np.float32)
    return labels, probs, class_names, origin, resolution, fields


def label_grid_to_msg(
    labels: np.ndarray, origin: tuple[float, float], resolution: float, frame_id: str = "world", stamp_ns: int = 0
) -> Grid:
    """H×W class indices alone (sim/truth_map: the world's ground truth, no probabilities) → foxglove.Grid."""
    return grid_to_msg(
        {LABEL_FIELD: np.asarray(labels, dtype=np.int8)}, origin, resolution, frame_id=frame_id, stamp_ns=stamp_ns
    )


def msg_to_label_grid(msg: Grid) -> tuple[np.ndarray, tuple[float, float], float]:
    """foxglove.Grid with a "label" field → (labels H×W int8, origin, resolution); ValueError without one."""
    fields, origin, resolution = msg_to_grid(msg)
    if LABEL_FIELD not in fields:
        raise ValueError(f"grid has no '{LABEL_FIELD}' field (fields: {', '.join(fields)})")
    return fields[LABEL_FIELD].astype(np.int8, copy=False), origin, resolution


# ----- speed map -------------------------------------------------------------------------------------
def layer_field_names(num_layers: int, s_max: float) -> list[str]:
    """'speed@0.00-0.50' …: each layer's commanded-speed range, so the map describes itself."""
    edges = np.linspace(0.0, s_max, num_layers + 1)
    return [f"{LAYER_PREFIX}{lo:.2f}-{hi:.2f}" for lo, hi in zip(edges[:-1], edges[1:])]


def speed_layer_names(names: Sequence[str]) -> list[str]:
    """The layer fields among a speed map's fields (others, e.g. 'ood', are annotations)."""
    return [n for n in names if n.startswith(LAYER_PREFIX)]


def hazard_field_names(num_layers: int, s_max: float) -> list[str]:
    """'hazard@0.00-0.50' …: the stall hazard of each speed layer (same ranges as the speed fields)."""
    return [HAZARD_PREFIX + name[len(LAYER_PREFIX) :] for name in layer_field_names(num_layers, s_max)]


def hazard_layer_names(names: Sequence[str]) -> list[str]:
    """The stall-hazard fields among a speed map's fields (empty when the model has no hazard)."""
    return [n for n in names if n.startswith(HAZARD_PREFIX)]


def parse_layer_fields(names: Sequence[str]) -> float:
    """s_max from the layer field names written by layer_field_names (ValueError if there are none)."""
    layers = speed_layer_names(names)
    if not layers:
        raise ValueError(f"fields {list(names)} have no speed-map layers 'speed@LO-HI'")
    return float(layers[-1].split("-")[-1])


def speed_map_to_msg(
    layers: np.ndarray,
    s_max: float,
    origin: tuple[float, float],
    resolution: float,
    ood: np.ndarray | None = None,
    stamp_ns: int = 0,
    frame_id: str = "odom",
    hazard: np.ndarray | None = None,
) -> Grid:
    """K×H×W risk-adjusted speeds (m/s) [+ H×W uint8 OOD annotation] [+ K×H×W stall hazard] → foxglove.Grid."""
    fields: dict[str, np.ndarray] = {
        name: np.asarray(layers[k], dtype=np.float32) for k, name in enumerate(layer_field_names(len(layers), s_max))
    }
    if hazard is not None:
        fields.update(
            (name, np.asarray(hazard[k], dtype=np.float32))
            for k, name in enumerate(hazard_field_names(len(layers), s_max))
        )
    if ood is not None:
        fields[OOD_FIELD] = np.asarray(ood, dtype=np.uint8)
    return grid_to_msg(fields, origin, resolution, frame_id=frame_id, stamp_ns=stamp_ns)


def speed_map_from_table(
    table: np.ndarray,
    index: np.ndarray,
    s_max: float,
    origin: tuple[float, float],
    resolution: float,
    ood_codes: np.ndarray | None = None,
    stamp_ns: int = 0,
    frame_id: str = "odom",
    hazard_table: np.ndarray | None = None,
) -> Grid:
    """The speed map of a per-cell lookup: cell (r, c) takes column index[r, c] of the K×N tables (speeds,
    stall hazard) and ood_codes[index[r, c]]. The same message as speed_map_to_msg(table[:, index], …,
    ood_codes[index], hazard=hazard_table[:, index]), packed once per column instead of once per cell."""
    k = len(table)
    fields: dict[str, np.ndarray] = {
        name: np.asarray(table[j], dtype=np.float32) for j, name in enumerate(layer_field_names(k, s_max))
    }
    if hazard_table is not None:
        fields.update(
            (name, np.asarray(hazard_table[j], dtype=np.float32)) for j, name in enumerate(hazard_field_names(k, s_max))
        )
    if ood_codes is not None:
        fields[OOD_FIELD] = np.asarray(ood_codes, dtype=np.uint8)
    types, records = pack_cell_records(fields)
    return grid_from_cell_records(types, records, index, origin, resolution, frame_id=frame_id, stamp_ns=stamp_ns)


def msg_to_speed_map(msg: Grid) -> tuple[np.ndarray, float, tuple[float, float], float, np.ndarray | None]:
    """foxglove.Grid → (layers K×H×W float32, s_max, origin, resolution, ood H×W or None).

    ValueError when the grid has no 'speed@LO-HI' layers (or is malformed, see msg_to_grid)."""
    layers, s_max, origin, resolution, ood, _hazard = msg_to_speed_map_with_hazard(msg, hazard=False)
    return layers, s_max, origin, resolution, ood


def msg_to_speed_map_with_hazard(
    msg: Grid, hazard: bool = True
) -> tuple[np.ndarray, float, tuple[float, float], float, np.ndarray | None, np.ndarray | None]:
    """msg_to_speed_map plus the K×H×W stall-hazard layers (None when the map has none, or `hazard` is
    False: a reader without a use for them skips their decoding and their check).

    ValueError when hazard layers are present but do not match the speed layers or are not finite."""
    cells, origin, resolution = msg_to_cells(msg)
    names = list(cells.dtype.names or ())
    s_max = parse_layer_fields(names)
    layers = _stacked_fields(cells, speed_layer_names(names))
    hazard_names = hazard_layer_names(names)
    hazard_layers = None
    if hazard_names and len(hazard_names) != len(layers):
        raise ValueError(
            f"speed map hazard fields: {len(hazard_names)} finite layers like the "
            f"{layers.shape[0]} speed layers expected"
        )
    if hazard_names and hazard:
        hazard_layers = _stacked_fields(cells, hazard_names)
        if not np.isfinite(hazard_layers).all():
            raise ValueError(
                f"speed map hazard fields: {len(hazard_names)} finite layers like the "
                f"{layers.shape[0]} speed layers expected"
            )
    ood = np.ascontiguousarray(cells[OOD_FIELD]) if OOD_FIELD in names else None
    return layers, s_max, origin, resolution, ood, hazard_layers


def _stacked_fields(cells: np.ndarray, names: Sequence[str]) -> np.ndarray:
    """The named fields of a structured H×W cell view as one K×H×W float32 array, in one copy.

    speed_map_to_msg packs a map's K layers side by side in each cell (float32 at offsets o, o+4, ...):
    those are read as one (H, W, K) sub-array and transposed while copying, instead of K field copies
    and a stack. Any other layout (other types or order) goes field by field, cast to float32."""
    fields = cells.dtype.fields
    assert fields is not None
    start = fields[names[0]][1]
    side_by_side = all(
        fields[name][0] == np.dtype("<f4") and fields[name][1] == start + 4 * k for k, name in enumerate(names)
    )
    if not side_by_side:
        return np.stack([cells[name] for name in names]).astype(np.float32, copy=False)
    block = np.dtype(
        {"names": ["block"], "formats": [("<f4", (len(names),))], "offsets": [start], "itemsize": cells.dtype.itemsize}
    )
    return np.ascontiguousarray(cells.view(block)["block"].transpose(2, 0, 1))
