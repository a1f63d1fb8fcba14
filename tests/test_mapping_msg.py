"""foxglove.Grid encoding: generic layers (stack/msgs/grid.py), semantic grid (stack/msgs/layers.py)."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest
from foxglove_schemas_protobuf.Grid_pb2 import Grid
from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField

from stack.experiments import bench_mapping
from stack.mapping.config import GridConfig
from stack.mapping.grid import SemanticGrid
from stack.msgs.grid import grid_to_msg, msg_to_grid
from stack.msgs.layers import msg_to_semantic_grid, semantic_grid_to_msg

CLASSES = ("dirt", "grass", "bush")


def test_semantic_grid_round_trip_is_exact_and_has_the_documented_layout():
    grid = SemanticGrid(GridConfig(width=30, height=20, resolution=0.4, max_range=5.0), CLASSES)
    rng = np.random.default_rng(1)
    hits = rng.uniform(-5, 5, (500, 3)).astype(np.float32)
    grid.fuse(hits, rng.integers(0, 3, 500).astype(np.uint8), (2.1, -3.3, 0.2))
    labels, probs = grid.labels(), grid.probabilities()
    assert (labels == -1).any() and (labels >= 0).any()

    msg = semantic_grid_to_msg(labels, probs, grid.class_names, grid.origin, grid.resolution, stamp_ns=1_500_000_123)
    wire = Grid.FromString(msg.SerializeToString())
    assert wire.frame_id == "odom"
    assert (wire.timestamp.seconds, wire.timestamp.nanos) == (1, 500_000_123)
    assert (wire.pose.position.x, wire.pose.position.y) == grid.origin
    assert wire.column_count == 30 and wire.cell_size.x == wire.cell_size.y == 0.4
    assert wire.cell_stride == 1 + 4 * len(CLASSES) and wire.row_stride == 30 * wire.cell_stride
    assert len(wire.data) == 20 * wire.row_stride
    layout = [(f.name, f.offset, f.type) for f in wire.fields]
    T = PackedElementField.NumericType
    assert layout == [
        ("label", 0, T.INT8),
        ("p_dirt", 1, T.FLOAT32),
        ("p_grass", 5, T.FLOAT32),
        ("p_bush", 9, T.FLOAT32),
    ]

    out_labels, out_probs, names, origin, resolution = msg_to_semantic_grid(wire)
    np.testing.assert_array_equal(out_labels, labels)
    np.testing.assert_array_equal(out_probs, probs)
    assert out_labels.dtype == np.int8 and out_probs.dtype == np.float32
    assert names == list(CLASSES) and origin == grid.origin and resolution == 0.4


def test_generic_grid_round_trip_for_several_dtypes():
    rng = np.random.default_rng(2)
    fields = {
        "speed_0": rng.random((7, 5)).astype(np.float32),
        "count": rng.integers(0, 60000, (7, 5)).astype(np.uint16),
        "cost": rng.random((7, 5)),  # float64
        "flag": rng.integers(-128, 127, (7, 5)).astype(np.int8),
    }
    msg = grid_to_msg(fields, (-1.5, 2.0), 0.25, frame_id="odom", stamp_ns=42)
    out, origin, resolution = msg_to_grid(Grid.FromString(msg.SerializeToString()))
    assert list(out) == list(fields) and origin == (-1.5, 2.0) and resolution == 0.25
    for name, array in fields.items():
        np.testing.assert_array_equal(out[name], array)
        assert out[name].dtype == array.dtype


def test_decoder_honours_row_padding_and_rejects_bad_grids():
    fields = {"a": np.arange(6, dtype=np.float32).reshape(2, 3)}
    msg = grid_to_msg(fields, (0.0, 0.0), 1.0)
    padded = Grid()
    padded.CopyFrom(msg)
    padded.row_stride = msg.row_stride + 4
    rows = np.frombuffer(msg.data, np.uint8).reshape(2, msg.row_stride)
    padded.data = np.concatenate([rows, np.zeros((2, 4), np.uint8)], axis=1).tobytes()
    np.testing.assert_array_equal(msg_to_grid(padded)[0]["a"], fields["a"])

    rotated = Grid()
    rotated.CopyFrom(msg)
    rotated.pose.orientation.z = 0.7
    with pytest.raises(ValueError, match="axis-aligned"):
        msg_to_grid(rotated)
    truncated = Grid()
    truncated.CopyFrom(msg)
    truncated.data = msg.data[:-1]
    with pytest.raises(ValueError, match="multiple of row_stride"):
        msg_to_grid(truncated)
    with pytest.raises(ValueError, match="one shape"):
        grid_to_msg({"a": np.zeros((2, 3)), "b": np.zeros((3, 2))}, (0, 0), 1.0)
    with pytest.raises(ValueError, match="no foxglove numeric type"):
        grid_to_msg({"a": np.zeros((2, 3), dtype=bool)}, (0, 0), 1.0)


def test_bench_mapping_reports_figures_as_json(capsys):
    parser = argparse.ArgumentParser()
    bench_mapping.add_arguments(parser)
    args = parser.parse_args(["--iterations", "5", "--warmup", "1", "--hits", "256", "--json"])
    assert bench_mapping.run(args) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["hits_per_scan"] == 256 and report["iterations"] == 5
    assert set(report["stages"]) == {"fuse", "probabilities", "labels", "encode", "serialize", "total"}
    cell_bytes = 100 * 100 * (1 + 4 * 4)  # default grid, label + 4 class probabilities per cell
    assert report["median_ms"] > 0 and cell_bytes < report["payload_bytes"] < cell_bytes + 200
    assert report["counters"]["hits_fused"] > 0
