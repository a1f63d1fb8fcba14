"""foxglove.Grid ⇄ named H×W numpy layers (pure protobuf + numpy).

Every map layer in Bushwhack travels as a foxglove.Grid so that it opens in Foxglove as it is.
Layers are packed per cell, in the order given, without padding (cell_stride = sum of the layer
item sizes, row_stride = W · cell_stride), little-endian. Grid conventions (docs/concepts/design.md): row-major,
rows = H along y, cols = W along x, `pose` = position of the corner of cell (0, 0), axis-aligned.
"""

from __future__ import annotations

import numpy as np
from foxglove_schemas_protobuf.Grid_pb2 import Grid
from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField

from stack.msgs.checks import check_grid_geometry

NumericType = PackedElementField.NumericType

_DTYPE_TO_TYPE: dict[np.dtype, int] = {
    np.dtype("u1"): NumericType.UINT8,
    np.dtype("i1"): NumericType.INT8,
    np.dtype("<u2"): NumericType.UINT16,
    np.dtype("<i2"): NumericType.INT16,
    np.dtype("<u4"): NumericType.UINT32,
    np.dtype("<i4"): NumericType.INT32,
    np.dtype("<f4"): NumericType.FLOAT32,
    np.dtype("<f8"): NumericType.FLOAT64,
}
_TYPE_TO_DTYPE: dict[int, np.dtype] = {v: k for k, v in _DTYPE_TO_TYPE.items()}


def _wire_dtype(array: np.ndarray, name: str) -> np.dtype:
    dtype = array.dtype.newbyteorder("<") if array.dtype.byteorder == ">" else array.dtype
    if dtype not in _DTYPE_TO_TYPE:
        raise ValueError(
            f"grid field '{name}': dtype {array.dtype} has no foxglove numeric type "
            f"(use one of {', '.join(str(d) for d in _DTYPE_TO_TYPE)})"
        )
    return np.dtype(dtype).newbyteorder("<")


def _grid_without_data(
    cell_dtype: np.dtype, width: int, origin: tuple[float, float], resolution: float, frame_id: str, stamp_ns: int
) -> Grid:
    """A foxglove.Grid's header, geometry and field table for cells of `cell_dtype` (structured); no data."""
    msg = Grid()
    msg.timestamp.seconds, msg.timestamp.nanos = divmod(int(stamp_ns), 1_000_000_000)
    msg.frame_id = frame_id
    msg.pose.position.x, msg.pose.position.y = float(origin[0]), float(origin[1])
    msg.pose.orientation.w = 1.0
    msg.column_count = width
    msg.cell_size.x = msg.cell_size.y = float(resolution)
    msg.cell_stride = cell_dtype.itemsize
    msg.row_stride = cell_dtype.itemsize * width
    assert cell_dtype.fields is not None
    for name, (dtype, offset, *_) in cell_dtype.fields.items():
        msg.fields.add(name=name, offset=offset, type=_DTYPE_TO_TYPE[dtype])
    return msg


def grid_to_msg(
    fields: dict[str, np.ndarray],
    origin: tuple[float, float],
    resolution: float,
    frame_id: str = "odom",
    stamp_ns: int = 0,
) -> Grid:
    """Pack H×W layers (one per field, same shape, any foxglove numeric dtype) into a foxglove.Grid."""
    if not fields:
        raise ValueError("grid_to_msg needs at least one field")
    shapes = {np.shape(a) for a in fields.values()}
    if len(shapes) != 1 or len(next(iter(shapes))) != 2:
        raise ValueError(f"grid fields must all be H×W arrays of one shape, got {sorted(shapes)}")
    height, width = next(iter(shapes))
    cell_dtype = np.dtype([(name, _wire_dtype(np.asarray(a), name)) for name, a in fields.items()])
    cells = np.empty((height, width), dtype=cell_dtype)
    for name, array in fields.items():
        cells[name] = array

    msg = _grid_without_data(cell_dtype, width, origin, resolution, frame_id, stamp_ns)
    msg.data = cells.tobytes()
    return msg


def grid_from_cell_records(
    field_types: list[tuple[str, np.dtype]],
    records: np.ndarray,
    index: np.ndarray,
    origin: tuple[float, float],
    resolution: float,
    frame_id: str = "odom",
    stamp_ns: int = 0,
) -> Grid:
    """A foxglove.Grid whose cell (r, c) is the packed record `records[index[r, c]]`.

    For maps that are a lookup per cell (a speed map is a function of the cell's class): the packing of
    grid_to_msg done once per distinct record, then one gather of whole records — the same bytes as
    grid_to_msg on the gathered fields, without a strided write per field and cell.
    `field_types`: (name, dtype) in cell order; `records`: (N, cell size) uint8 packed as grid_to_msg
    packs a cell (pack_cell_records); `index`: H×W integers in [0, N)."""
    cell_dtype = np.dtype([(name, _wire_dtype(np.empty(0, dtype), name)) for name, dtype in field_types])
    if records.dtype != np.uint8 or records.ndim != 2 or records.shape[1] != cell_dtype.itemsize:
        raise ValueError(f"cell records must be (N, {cell_dtype.itemsize}) uint8, got {records.dtype} {records.shape}")
    if index.ndim != 2:
        raise ValueError(f"cell index must be H×W, got shape {index.shape}")
    height, width = index.shape
    msg = _grid_without_data(cell_dtype, width, origin, resolution, frame_id, stamp_ns)
    msg.data = records[index].tobytes()  # (H, W, cell size): row-major cells, as grid_to_msg writes them
    return msg


def pack_cell_records(fields: dict[str, np.ndarray]) -> tuple[list[tuple[str, np.dtype]], np.ndarray]:
    """N packed cell records from per-field (N,) arrays: ((name, wire dtype) list, (N, cell size) uint8)."""
    cell_dtype = np.dtype([(name, _wire_dtype(np.asarray(a), name)) for name, a in fields.items()])
    count = {np.shape(a) for a in fields.values()}
    if len(count) != 1 or len(next(iter(count))) != 1:
        raise ValueError(f"cell record fields must all be (N,) arrays of one length, got {sorted(count)}")
    cells = np.empty(next(iter(count)), dtype=cell_dtype)
    for name, array in fields.items():
        cells[name] = array
    assert cell_dtype.fields is not None
    types = [(name, cell_dtype.fields[name][0]) for name in fields]
    return types, cells.view(np.uint8).reshape(len(cells), cell_dtype.itemsize)


def msg_to_grid(msg: Grid) -> tuple[dict[str, np.ndarray], tuple[float, float], float]:
    """Unpack a foxglove.Grid into ({field: H×W array}, origin (x, y), resolution).

    Raises ValueError on a grid this stack cannot interpret (rotated pose, non-square cells,
    sizes that do not add up), so a malformed message is reported instead of misread.
    """
    cells, origin, resolution = msg_to_cells(msg)
    assert cells.dtype.names is not None  # a structured dtype, one name per field
    fields = {name: np.ascontiguousarray(cells[name]) for name in cells.dtype.names}
    return fields, origin, resolution


def msg_to_cells(msg: Grid) -> tuple[np.ndarray, tuple[float, float], float]:
    """A foxglove.Grid as (H×W structured read-only view of its data, one named field per grid field,
    origin (x, y), resolution), checked as msg_to_grid does: for readers that want only some fields
    (nothing is copied when rows are not padded)."""
    # plain floats, not np.allclose/np.isclose (the same tests, NaN failing them, at a tenth of the cost)
    q = msg.pose.orientation
    if not all(abs(c) <= 1e-9 for c in (q.x, q.y, q.z)):  # w = 0 (unset) or ±1 both mean identity
        raise ValueError("grid pose must be axis-aligned (identity orientation)")
    size_x, size_y = msg.cell_size.x, msg.cell_size.y
    if not size_x > 0 or not (size_x == size_y or abs(size_x - size_y) <= 1e-8 + 1e-5 * abs(size_y)):
        raise ValueError(f"grid cells must be square and positive, got {msg.cell_size.x}×{msg.cell_size.y}")
    width, cell_stride, row_stride = msg.column_count, msg.cell_stride, msg.row_stride
    if width <= 0 or cell_stride <= 0 or row_stride < width * cell_stride:
        raise ValueError(
            f"inconsistent grid layout: column_count={width}, cell_stride={cell_stride}, row_stride={row_stride}"
        )
    data = msg.data  # (each read of the field makes a new bytes object)
    if len(data) % row_stride:
        raise ValueError(f"grid data length {len(data)} is not a multiple of row_stride {row_stride}")
    height = len(data) // row_stride
    check_grid_geometry(width, height, float(msg.cell_size.x), (msg.pose.position.x, msg.pose.position.y))
    names, formats, offsets = [], [], []
    for field in msg.fields:
        if field.type not in _TYPE_TO_DTYPE:
            raise ValueError(f"grid field '{field.name}' has unsupported numeric type {field.type}")
        dtype = _TYPE_TO_DTYPE[field.type]
        if field.offset + dtype.itemsize > cell_stride:
            raise ValueError(f"grid field '{field.name}' overruns the cell stride {cell_stride}")
        names.append(field.name)
        formats.append(dtype)
        offsets.append(field.offset)
    cell_dtype = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": cell_stride})
    rows = np.frombuffer(data, dtype=np.uint8).reshape(height, row_stride)[:, : width * cell_stride]
    cells = np.ascontiguousarray(rows).view(cell_dtype).reshape(height, width)
    return cells, (msg.pose.position.x, msg.pose.position.y), float(msg.cell_size.x)
