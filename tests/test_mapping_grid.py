"""Behaviour of the pure rolling semantic grid (stack/mapping/grid.py)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from stack.config import ConfigError
from stack.mapping.config import GridConfig, load_mapping_config
from stack.mapping.grid import SemanticGrid

CLASSES = ("dirt", "grass", "bush", "tree")
RES = 0.4


def small_config(**changes) -> GridConfig:
    """A 40×30 grid (16 m × 12 m) at 0.4 m with a range that fits inside it."""
    return dataclasses.replace(GridConfig(width=40, height=30, resolution=RES, max_range=5.5), **changes)


def world_class(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """A static scene: blocks of classes over the world (1.2 m × 2.0 m blocks)."""
    return ((np.floor(x / 1.2) + 2 * np.floor(y / 2.0)) % len(CLASSES)).astype(np.uint8)


def cell_centres_around(x: float, y: float, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """World cell centres (on the 0.4 m lattice) within `radius` of (x, y)."""
    offsets = np.arange(-math.ceil(radius / RES) - 1, math.ceil(radius / RES) + 2)
    cols = np.floor(x / RES) + offsets
    rows = np.floor(y / RES) + offsets
    cx, cy = np.meshgrid((cols + 0.5) * RES, (rows + 0.5) * RES)
    cx, cy = cx.ravel(), cy.ravel()
    near = np.hypot(cx - x, cy - y) <= radius
    return cx[near], cy[near]


def to_base_link(x: np.ndarray, y: np.ndarray, pose: tuple[float, float, float]) -> np.ndarray:
    """World points → N×3 hits in the robot's frame at `pose`."""
    px, py, yaw = pose
    dx, dy = x - px, y - py
    c, s = math.cos(yaw), math.sin(yaw)
    return np.stack([c * dx + s * dy, -s * dx + c * dy, np.zeros_like(dx)], axis=1).astype(np.float32)


def scan_of_scene(pose: tuple[float, float, float], radius: float = 5.0):
    x, y = cell_centres_around(pose[0], pose[1], radius)
    return to_base_link(x, y, pose), world_class(x, y), (x, y)


def grid_values_at(grid: SemanticGrid, array: np.ndarray, x: np.ndarray, y: np.ndarray):
    """array[..., row, col] at odom points (x, y), plus an 'inside the grid' mask."""
    row, col = grid.cell_of(x, y)
    height, width = grid.shape
    inside = (row >= 0) & (row < height) & (col >= 0) & (col < width)
    return array[..., row[inside], col[inside]], inside


def test_static_scene_from_several_poses_labels_observed_cells_and_leaves_the_rest_unknown():
    grid = SemanticGrid(small_config(follow_robot=False, width=60, height=60), CLASSES)  # 24 m × 24 m
    grid.recenter(1.0, 0.5)
    poses = [(0.0, 0.0, 0.0), (2.3, 1.1, 0.7), (-1.7, 2.4, -2.0), (1.5, -1.9, 3.0)]
    seen_x, seen_y = [], []
    for pose in poses:
        hits, labels, (x, y) = scan_of_scene(pose)
        stats = grid.fuse(hits, labels, pose)
        assert stats.fused == len(labels) and stats.ignored == 0
        seen_x.append(x)
        seen_y.append(y)
    seen_x, seen_y = np.concatenate(seen_x), np.concatenate(seen_y)

    labels = grid.labels()
    values, inside = grid_values_at(grid, labels, seen_x, seen_y)
    assert inside.all()
    np.testing.assert_array_equal(values, world_class(seen_x, seen_y))

    seen_mask = np.zeros(grid.shape, dtype=bool)
    rows, cols = grid.cell_of(seen_x, seen_y)
    seen_mask[rows, cols] = True
    np.testing.assert_array_equal(grid.observed(), seen_mask)
    assert (labels[~seen_mask] == -1).all()
    assert 0 < seen_mask.sum() < seen_mask.size

    probs = grid.probabilities()
    assert probs.shape == (len(CLASSES), *grid.shape) and probs.dtype == np.float32
    np.testing.assert_allclose(probs.sum(axis=0)[seen_mask], 1.0, rtol=1e-6)
    assert (probs[:, ~seen_mask] == 0).all()


def test_hits_are_placed_by_the_estimated_pose():
    """A drifted pose estimate shifts the map: the grid trusts the pose it is given."""
    grid = SemanticGrid(small_config(follow_robot=False), CLASSES)
    hit = np.array([[2.0, 0.0, 0.3]], dtype=np.float32)  # 2 m straight ahead
    grid.fuse(hit, np.array([3], dtype=np.uint8), (1.0, 1.0, math.pi / 2))  # facing +y
    row, col = grid.cell_of(1.0, 3.0)
    assert grid.labels()[row, col] == 3
    assert grid.observed().sum() == 1


def test_grid_follows_the_robot_by_whole_cells():
    grid = SemanticGrid(small_config(), CLASSES)
    for x, y in [(0.0, 0.0), (0.37, -0.05), (13.31, -7.77), (-101.9, 55.55)]:
        grid.fuse(np.zeros((0, 3), np.float32), np.zeros(0, np.uint8), (x, y, 0.0))
        ox, oy = grid.origin
        assert ox / RES == pytest.approx(round(ox / RES), abs=1e-9)
        assert oy / RES == pytest.approx(round(oy / RES), abs=1e-9)
        row, col = grid.cell_of(x, y)
        assert (row, col) == (grid.shape[0] // 2, grid.shape[1] // 2)


def test_scrolling_keeps_the_overlap_and_drops_cells_that_leave():
    grid = SemanticGrid(small_config(), CLASSES)
    start = (0.0, 0.0, 0.0)
    hits, labels, (x, y) = scan_of_scene(start)
    grid.fuse(hits, labels, start)
    evidence_before, _ = grid_values_at(grid, grid.evidence, x, y)

    move = (4.3, -3.1)
    assert grid.recenter(*move)
    assert grid.origin == pytest.approx(
        (math.floor(move[0] / RES) * RES - 20 * RES, math.floor(move[1] / RES) * RES - 15 * RES)
    )
    evidence_after, still_inside = grid_values_at(grid, grid.evidence, x, y)
    assert 0 < still_inside.sum() < still_inside.size  # some cells stayed, some left
    np.testing.assert_array_equal(evidence_after, evidence_before[:, still_inside])
    assert grid.evidence.sum() == pytest.approx(evidence_before[:, still_inside].sum())
    np.testing.assert_array_equal(grid_values_at(grid, grid.labels(), x, y)[0], world_class(x, y)[still_inside])

    grid.recenter(0.0, 0.0)  # back: the cells that left do not come back
    back, _ = grid_values_at(grid, grid.evidence, x, y)
    assert back.sum(axis=0)[~still_inside].max() == 0
    np.testing.assert_array_equal(back[:, still_inside], evidence_before[:, still_inside])

    grid.recenter(500.0, 500.0)  # a jump beyond the grid clears it
    assert not grid.observed().any()


def test_majority_class_wins_over_noisy_labels():
    flip_rate = 0.3  # 30% of the hits get a uniformly drawn wrong class
    rng = np.random.default_rng(7)
    grid = SemanticGrid(small_config(follow_robot=False), CLASSES)
    pose = (0.3, -0.2, 0.4)
    x, y = cell_centres_around(pose[0], pose[1], 4.0)
    truth = world_class(x, y)
    hits_per_cell = 40
    all_x, all_y = np.tile(x, hits_per_cell), np.tile(y, hits_per_cell)
    all_truth = np.tile(truth, hits_per_cell)
    flipped = rng.random(all_truth.size) < flip_rate
    wrong = (all_truth + rng.integers(1, len(CLASSES), all_truth.size)) % len(CLASSES)
    noisy = np.where(flipped, wrong, all_truth).astype(np.uint8)
    # jitter inside the cell so hits are not all at the centre
    jx = all_x + rng.uniform(-0.19, 0.19, all_x.size)
    jy = all_y + rng.uniform(-0.19, 0.19, all_y.size)
    for part in np.array_split(np.arange(all_x.size), 10):  # ten scans
        grid.fuse(to_base_link(jx[part], jy[part], pose), noisy[part], pose)

    labels, _ = grid_values_at(grid, grid.labels(), x, y)
    np.testing.assert_array_equal(labels, truth)
    probs, _ = grid_values_at(grid, grid.probabilities(), x, y)
    p_true = probs[truth, np.arange(truth.size)]
    assert p_true.mean() == pytest.approx(1 - flip_rate, abs=0.03)


def test_bad_input_is_ignored_and_counted():
    grid = SemanticGrid(small_config(follow_robot=False, min_range=0.5), CLASSES)
    good = np.array([[1.0, 1.0, 0.0]], np.float32)
    hits = np.array(
        [
            [1.0, 1.0, 0.0],  # fused
            [np.nan, 1.0, 0.0],  # NaN hit
            [1.0, 2.0, np.inf],  # non-finite hit
            [6.0, 0.0, 0.0],  # beyond max_range 5.5
            [0.1, 0.1, 0.0],  # inside min_range (self-hit)
            [2.0, -1.0, 0.0],  # bad label
        ],
        np.float32,
    )
    labels = np.array([1, 1, 1, 1, 1, 9], np.uint8)
    stats = grid.fuse(hits, labels, (0.0, 0.0, 0.0))
    assert (stats.fused, stats.nan_hits, stats.out_of_range, stats.bad_label) == (1, 2, 2, 1)
    assert not stats.nan_pose

    before = grid.evidence.copy()
    nan_pose = grid.fuse(good, np.array([2], np.uint8), (np.nan, 0.0, 0.0))
    assert nan_pose.nan_pose and nan_pose.fused == 0
    nan_yaw = grid.fuse(good, np.array([2], np.uint8), (0.0, 0.0, np.inf))
    assert nan_yaw.nan_pose
    empty = grid.fuse(np.zeros((0, 3), np.float32), np.zeros(0, np.uint8), (0.0, 0.0, 0.0))
    assert empty.fused == 0 and empty.ignored == 0
    np.testing.assert_array_equal(grid.evidence, before)

    wide = SemanticGrid(small_config(follow_robot=False, max_range=30.0), CLASSES)
    outside = wide.fuse(np.array([[20.0, 0.0, 0.0]], np.float32), np.array([0], np.uint8), (0.0, 0.0, 0.0))
    assert outside.outside_grid == 1 and not wide.observed().any()

    c = grid.counters
    assert (c.scans, c.scans_nan_pose, c.scans_empty) == (4, 2, 1)
    assert (c.hits_fused, c.hits_nan, c.hits_out_of_range) == (1, 2, 2)
    assert (c.hits_bad_label, c.hits_nan_pose) == (1, 2)
    assert grid.labels()[grid.cell_of(1.0, 1.0)] == 1  # the grid still works after bad input

    with pytest.raises(ValueError, match="labels must have shape"):
        grid.fuse(hits, labels[:2], (0.0, 0.0, 0.0))


def test_decay_halves_old_evidence_and_eventually_forgets():
    grid = SemanticGrid(small_config(follow_robot=False, decay_half_life_s=2.0, forget_below=0.1), CLASSES)
    hit = np.array([[1.0, 0.0, 0.0]], np.float32)
    grid.fuse(hit, np.array([2], np.uint8), (0.0, 0.0, 0.0), stamp_s=10.0)
    grid.fuse(np.zeros((0, 3), np.float32), np.zeros(0, np.uint8), (0.0, 0.0, 0.0), stamp_s=12.0)
    assert grid.evidence.sum() == pytest.approx(0.5)
    grid.advance_time(11.0)  # time going backwards changes nothing
    assert grid.evidence.sum() == pytest.approx(0.5)
    grid.advance_time(20.0)
    assert not grid.observed().any() and (grid.labels() == -1).all()

    no_decay = SemanticGrid(small_config(follow_robot=False), CLASSES)
    no_decay.fuse(hit, np.array([2], np.uint8), (0.0, 0.0, 0.0), stamp_s=0.0)
    no_decay.advance_time(1e6)
    assert no_decay.evidence.sum() == 1.0


def test_fill_from_truth_samples_the_truth_grid_at_cell_centres():
    truth_res = 2 * RES  # each truth cell covers 2×2 grid cells
    rng = np.random.default_rng(3)
    truth = rng.integers(0, len(CLASSES), size=(20, 25)).astype(np.int8)
    truth[4, 7] = -1  # an unknown truth cell
    truth_origin = (-6.4, -4.8)
    grid = SemanticGrid(small_config(), CLASSES)
    known = grid.fill_from_truth(truth, truth_origin, truth_res, center_xy=(3.2, 2.4))

    upsampled = np.repeat(np.repeat(truth, 2, axis=0), 2, axis=1)  # truth on the 0.4 m lattice
    row0 = round((grid.origin[1] - truth_origin[1]) / RES)
    col0 = round((grid.origin[0] - truth_origin[0]) / RES)
    height, width = grid.shape
    expected = np.full(grid.shape, -1, dtype=np.int8)
    rows = np.arange(height) + row0
    cols = np.arange(width) + col0
    rows_ok = (rows >= 0) & (rows < upsampled.shape[0])
    cols_ok = (cols >= 0) & (cols < upsampled.shape[1])
    expected[np.ix_(rows_ok, cols_ok)] = upsampled[np.ix_(rows[rows_ok], cols[cols_ok])]
    assert (expected == -1).any() and (expected >= 0).any()  # the grid overhangs the truth map
    np.testing.assert_array_equal(grid.labels(), expected)
    assert known == int((expected >= 0).sum())
    probs = grid.probabilities()
    np.testing.assert_array_equal(probs.max(axis=0)[expected >= 0], 1.0)

    # the same map seen through a world → odom offset of exactly one truth cell along x
    shifted = SemanticGrid(small_config(), CLASSES)
    shifted.fill_from_truth(
        truth, truth_origin, truth_res, center_xy=(3.2 - truth_res, 2.4), grid_to_truth=(truth_res, 0.0, 0.0)
    )
    np.testing.assert_array_equal(shifted.labels(), expected)


def test_mapping_config_file_loads_and_bad_values_name_the_field(tmp_path):
    config = load_mapping_config()
    assert (config.grid.width, config.grid.height, config.grid.resolution) == (100, 100, 0.4)
    assert config.node.rate_hz == 10.0
    bad = tmp_path / "mapping.yaml"
    bad.write_text("grid:\n  resolution: -1\n")
    with pytest.raises(ConfigError) as err:
        load_mapping_config(bad)
    assert "grid.resolution" in str(err.value) and str(bad) in str(err.value)
    with pytest.raises(ConfigError, match="grid.widht"):
        load_mapping_config(None, {"grid.widht": 10})


def test_dirichlet_prior_smooths_probabilities_without_changing_labels():
    grid = SemanticGrid(small_config(follow_robot=False, dirichlet_prior=1.0), CLASSES)
    hits = np.array([[1.0, 0.0, 0.0]] * 3 + [[0.0, 1.0, 0.0]], np.float32)
    grid.fuse(hits, np.array([2, 2, 1, 3], np.uint8), (0.0, 0.0, 0.0))
    row, col = grid.cell_of(1.0, 0.0)
    np.testing.assert_allclose(grid.probabilities()[:, row, col], [1 / 7, 2 / 7, 3 / 7, 1 / 7], rtol=1e-6)
    assert grid.labels()[row, col] == 2
    other = grid.cell_of(0.0, 1.0)
    np.testing.assert_allclose(grid.probabilities()[:, other[0], other[1]], [0.2, 0.2, 0.2, 0.4], rtol=1e-6)
    assert grid.probabilities()[:, 0, 0].sum() == 0  # unknown cells stay all-zero
