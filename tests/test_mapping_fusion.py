"""Fusing class probabilities into the rolling grid (ProbabilisticGrid): hand-computed posteriors,
convergence, contradiction, unknown stays unknown, bad probabilities refused, decay and scrolling."""

from __future__ import annotations

import math

import numpy as np
import pytest

from stack.mapping.config import GridConfig
from stack.mapping.grid import ProbabilisticGrid, probability_problem
from stack.mapping.quality import map_quality, truth_at_cells

CLASSES = ["dirt", "vegetation"]


def _grid(**kw) -> ProbabilisticGrid:
    return ProbabilisticGrid(GridConfig(width=20, height=20, resolution=0.5, **kw), CLASSES)


def _cell(grid: ProbabilisticGrid, x: float, y: float) -> tuple[int, int]:
    row, col = grid.cell_of(x, y)
    return int(row), int(col)


def _view(grid, p_dirt: float, at=(2.2, 1.2), points: int = 1, stamp_s=None):
    hits = np.tile(np.array([[at[0], at[1], 0.0]]), (points, 1))
    probs = np.tile(np.array([[p_dirt, 1 - p_dirt]], dtype=np.float32), (points, 1))
    return grid.fuse_probabilities(hits, probs, (0.0, 0.0, 0.0), stamp_s=stamp_s)


def test_one_view_gives_the_weighted_posterior_by_hand():
    grid = _grid(observation_weight=0.5)
    _view(grid, 0.7)
    r, c = _cell(grid, 2.2, 1.2)
    expected = 0.7**0.5 / (0.7**0.5 + 0.3**0.5)  # L = 0.5·log p, posterior = softmax(L)
    probs = grid.probabilities()
    assert math.isclose(float(probs[0, r, c]), expected, rel_tol=1e-5)
    assert math.isclose(float(probs[:, r, c].sum()), 1.0, rel_tol=1e-6)
    assert grid.labels()[r, c] == 0 and grid.views[r, c] == 1


def test_the_points_of_one_scan_in_a_cell_are_one_view():
    one, many = _grid(), _grid()
    _view(one, 0.8, points=1)
    _view(many, 0.8, points=40)
    np.testing.assert_allclose(one.probabilities(), many.probabilities())


def test_consistent_views_converge_and_a_contradicting_view_lowers_confidence():
    grid = _grid(observation_weight=0.5, max_log_odds=4.0)
    r, c = _cell(grid, 2.2, 1.2)
    confidence = []
    for _ in range(30):
        _view(grid, 0.8)
        confidence.append(float(grid.probabilities()[0, r, c]))
    assert all(b >= a for a, b in zip(confidence, confidence[1:])) and confidence[1] > confidence[0]
    clamp = 1.0 / (1.0 + math.exp(-4.0))  # the clamp bounds how sure a cell can get
    assert math.isclose(confidence[-1], clamp, rel_tol=1e-5)
    _view(grid, 0.1)  # a view that says vegetation
    after = float(grid.probabilities()[0, r, c])
    assert after < confidence[-1]
    expected_log_odds = 4.0 + 0.5 * (math.log(0.1) - math.log(0.9))  # L_dirt − L_veg after the view
    assert math.isclose(after, 1 / (1 + math.exp(-expected_log_odds)), rel_tol=1e-5)
    for _ in range(10):
        _view(grid, 0.1)
    assert grid.labels()[r, c] == 1  # enough contradicting views turn the cell


def test_cells_never_seen_stay_unknown():
    grid = _grid()
    _view(grid, 0.6)
    labels, probs = grid.labels(), grid.probabilities()
    r, c = _cell(grid, 2.2, 1.2)
    unseen = np.ones(labels.shape, bool)
    unseen[r, c] = False
    assert (labels[unseen] == -1).all() and (probs[:, unseen] == 0).all()
    assert grid.observed().sum() == 1


@pytest.mark.parametrize(
    "probs, reason",
    [
        ([[np.nan, 1.0]], "non-finite"),
        ([[-0.1, 1.1]], "negative"),
        ([[0.5, 0.4]], "do not sum to 1"),
        ([[0.2, 0.3, 0.5]], "N×2"),
    ],
)
def test_bad_probabilities_are_refused_with_the_reason(probs, reason):
    grid = _grid()
    _view(grid, 0.9)
    before = grid.probabilities().copy()
    values = np.array(probs, dtype=np.float32)
    assert reason in probability_problem(values, 2)
    with pytest.raises(ValueError, match=reason):
        grid.fuse_probabilities(np.array([[2.2, 1.2, 0.0]]), values, (0.0, 0.0, 0.0))
    np.testing.assert_array_equal(grid.probabilities(), before)  # nothing of the bad scan got in


def test_decay_forgets_and_scrolling_keeps_the_posterior():
    grid = _grid(decay_half_life_s=1.0, forget_below=0.3)
    _view(grid, 0.9, stamp_s=0.0)
    r, c = _cell(grid, 2.2, 1.2)
    strong = float(grid.probabilities()[0, r, c])
    grid.advance_time(1.0)
    assert 0.5 < float(grid.probabilities()[0, r, c]) < strong and grid.views[r, c] == pytest.approx(0.5)
    grid.advance_time(3.0)  # views 0.125 < 0.3: unknown again
    assert grid.labels()[r, c] == -1
    keep = _grid()
    _view(keep, 0.9)
    before = float(keep.probabilities()[0, *_cell(keep, 2.2, 1.2)])
    keep.recenter(1.6, -1.1)
    assert float(keep.probabilities()[0, *_cell(keep, 2.2, 1.2)]) == pytest.approx(before)
    assert keep.views[_cell(keep, 2.2, 1.2)] == 1


def test_map_quality_counts_known_and_correct_cells():
    labels = np.array([[0, 1, -1], [1, 1, 0]])
    truth = np.array([[0, 0, 1], [1, -1, 0]])
    q = map_quality(labels, truth, 2)
    assert (q.cells_in_world, q.cells_known, q.cells_correct) == (5, 4, 3)
    assert q.known_per_class == (3, 1) and q.correct_per_class == (2, 1)
    assert q.seen_fraction == pytest.approx(0.8) and q.accuracy == pytest.approx(0.75)
    # the truth sampled through a transform: grid frame rotated 90° about the truth origin, (0.5, −1.5) → (1.5, 0.5)
    truth_grid = np.array([[0, 1], [2, 3]])
    sampled = truth_at_cells(np.array([0.5]), np.array([-1.5]), truth_grid, (0.0, 0.0), 1.0, (0.0, 0.0, math.pi / 2))
    assert sampled.tolist() == [[1]]
