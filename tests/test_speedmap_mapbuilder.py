"""Map builder: fast paths equal the naive per-cell pipeline; bad input; the service core's swaps."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest

from stack.speedmap import risk
from stack.speedmap.mapbuilder import SpeedMapBuilder
from stack.speedmap.model import ModelFileError, SpeedModel, layer_speeds

CLASSES = ("dirt", "grass", "bush", "tree")


@pytest.fixture()
def builder() -> SpeedMapBuilder:
    return SpeedMapBuilder(SpeedModel(CLASSES, seed=0), alpha=0.1, beta=0.5, num_layers=10)


def random_grid(rng: np.random.Generator, h: int = 30, w: int = 40) -> tuple[np.ndarray, np.ndarray]:
    labels = rng.integers(-1, len(CLASSES), (h, w))
    probs = rng.dirichlet(np.full(len(CLASSES), 0.4), (h, w)).transpose(2, 0, 1).astype(np.float32)
    probs[:, 0, :5] = np.eye(len(CLASSES), dtype=np.float32)[[0, 1, 2, 3, 1]].T  # some one-hot cells
    return labels, probs


@pytest.mark.parametrize(("alpha", "beta"), [(0.1, 0.5), (0.02, 1.0), (0.5, 0.0), (1.0, 0.7), (0.33, 0.2)])
def test_fast_paths_equal_naive(builder: SpeedMapBuilder, alpha: float, beta: float) -> None:
    rng = np.random.default_rng(int(alpha * 100 + beta * 10))
    labels, probs = random_grid(rng)
    builder.set_risk(alpha, beta)
    fast = builder.build_from_labels(labels, with_distribution=True)
    naive = builder.naive_from_labels(labels, with_distribution=True)
    assert fast.risk_map.shape == (10, 30, 40) and fast.risk_map.dtype == np.float32
    np.testing.assert_allclose(fast.risk_map, naive.risk_map, atol=1e-5)
    np.testing.assert_allclose(fast.distribution, naive.distribution, atol=1e-6)
    np.testing.assert_array_equal(fast.unknown, labels < 0)
    assert np.all(fast.risk_map[:, labels < 0] == -1.0) and np.all(fast.risk_map[:, labels >= 0] >= 0)

    unknown = rng.random(labels.shape) < 0.1
    fast = builder.build_from_probs(probs, unknown, with_distribution=True)
    naive = builder.naive_mixture_from_probs(probs, unknown, with_distribution=True)
    np.testing.assert_allclose(fast.risk_map, naive.risk_map, atol=1e-5)
    np.testing.assert_allclose(fast.distribution, naive.distribution, atol=1e-6)
    assert np.all(fast.risk_map[:, unknown] == -1.0)
    # The per-cell general path agrees with the mixture on one-hot cells (where input = mixture).
    one_hot = np.eye(len(CLASSES), dtype=np.float32)[np.clip(labels, 0, None)].transpose(2, 0, 1)
    general = builder.build_from_features(one_hot, labels < 0)
    np.testing.assert_allclose(general.risk_map, builder.build_from_labels(labels).risk_map, atol=1e-5)


def test_layers_use_the_bin_centre_commanded_speed(builder: SpeedMapBuilder) -> None:
    np.testing.assert_allclose(builder.commanded_speeds, (np.arange(10) + 0.5) / 10 * 5.0)
    np.testing.assert_allclose(layer_speeds(4, 2.0), [0.25, 0.75, 1.25, 1.75])
    labels = np.array([[1]])
    pmf = builder.model.pmf(np.eye(4, dtype=np.float32)[[1, 1]], np.array([0.25, 4.75]))
    expected = risk.risk_adjusted(pmf, builder.edges, 0.1, 0.5)
    out = builder.build_from_labels(labels).risk_map[[0, 9], 0, 0]
    np.testing.assert_allclose(out, expected, atol=1e-6)


def test_risk_change_applies_without_new_network_run(builder: SpeedMapBuilder) -> None:
    labels = np.array([[0, 1], [2, -3]])
    table = builder.pmf_table()
    before = builder.build_from_labels(labels).risk_map.copy()
    builder.set_risk(0.1, 1.0)
    after = builder.build_from_labels(labels).risk_map
    assert builder.pmf_table() is table  # cached: network not run again
    assert np.all(after[:, labels >= 0] <= before[:, labels >= 0] + 1e-6)
    np.testing.assert_allclose(after[:, 0, 0], risk.cvar(table[:, 0], builder.edges, 0.1), atol=1e-6)
    with pytest.raises(ValueError, match="alpha"):
        builder.set_risk(0.0, 0.5)
    assert (builder.alpha, builder.beta) == (0.1, 1.0)  # a rejected change keeps the old one
    builder.set_unknown_value(0.0)
    assert builder.build_from_labels(labels).risk_map[0, 1, 1] == 0.0


def test_bad_probabilities_become_unknown_with_a_warning(
    builder: SpeedMapBuilder, caplog: pytest.LogCaptureFixture
) -> None:
    rng = np.random.default_rng(3)
    _, probs = random_grid(rng, 5, 6)
    probs[:, 1, 1] = np.nan
    probs[2, 2, 3] = -0.2
    probs[:, 4, 5] = 0.0  # no information: unknown, not invalid
    probs[:, 3, 0] *= 2.0  # unnormalised: renormalised
    with caplog.at_level(logging.WARNING, logger="stack.speedmap.mapbuilder"):
        result = builder.build_from_probs(probs)
    assert result.invalid_count == 2
    assert "2 cells" in caplog.text
    assert result.unknown.sum() == 3 and result.unknown[1, 1] and result.unknown[2, 3] and result.unknown[4, 5]
    assert np.all(result.risk_map[:, result.unknown] == -1.0)
    assert np.all(np.isfinite(result.risk_map))
    fixed = probs[:, 3, 0] / probs[:, 3, 0].sum()
    single = builder.build_from_probs(fixed[:, None, None]).risk_map[:, 0, 0]
    np.testing.assert_allclose(result.risk_map[:, 3, 0], single, atol=1e-6)
    with pytest.raises(ValueError, match="C=4"):
        builder.build_from_probs(probs[:3])


def test_labels_beyond_the_model_are_unknown(builder: SpeedMapBuilder, caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING):
        result = builder.build_from_labels(np.array([[0, 7]]))
    assert result.invalid_count == 1 and result.unknown.tolist() == [[False, True]]
    with pytest.raises(ValueError, match="integer"):
        builder.build_from_labels(np.zeros((2, 2), np.float32))


def test_load_model_validates_before_swapping(builder: SpeedMapBuilder, tmp_path: Path) -> None:
    old = builder.model
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"garbage")
    with pytest.raises(ModelFileError, match="corrupt"):
        builder.load_model(bad)
    assert builder.model is old
    other = SpeedModel(("dirt", "vegetation"), seed=1)
    path = other.save(tmp_path / "other.pt")
    with pytest.raises(ModelFileError, match="class names"):
        builder.load_model(path, expected_class_names=list(CLASSES))
    assert builder.model is old
    before = builder.build_from_labels(np.array([[0, 1]])).risk_map
    builder.load_model(path)
    assert builder.class_names == ("dirt", "vegetation")
    after = builder.build_from_labels(np.array([[0, 1]])).risk_map
    assert not np.allclose(before, after)  # the new model's table, not the cache


@pytest.mark.parametrize("with_blocked", [False, True])
def test_table_map_encodes_the_same_message_as_the_gathered_layers(with_blocked: bool) -> None:
    """The speed map node packs one cell record per table column and gathers whole records; the bytes must
    be those of packing the gathered speed, hazard and OOD layers field by field."""
    from stack.msgs.layers import msg_to_speed_map_with_hazard, speed_map_from_table, speed_map_to_msg
    from stack.speedmap.hazard import StallHazard

    hazard = StallHazard(
        ["dirt", "grass"], list(np.linspace(0, 5, 11)), [[100.0] * 10, [50.0] * 10], [[0] * 10, [0] * 5 + [2] * 5]
    )
    builder = SpeedMapBuilder(SpeedModel(["dirt", "grass"], seed=3, stall_hazard=hazard), 0.1, 0.5, num_layers=10)
    rng = np.random.default_rng(7)
    labels = rng.integers(-1, 3, (30, 40))  # −1 unknown, 2: a class the model never saw
    lut = np.array([0, 1, builder.ood_column])
    blocked = rng.random((30, 40)) < 0.1 if with_blocked else None
    result = builder.build_from_labels(labels, class_lut=lut)
    layers = result.risk_map if blocked is None else np.where(blocked[None], np.float32(0.0), result.risk_map)
    gathered = speed_map_to_msg(layers, 5.0, (1.5, -2.0), 0.4, result.ood, stamp_ns=77, hazard=result.hazard)
    cells = builder.build_table_map(labels, class_lut=lut, blocked=blocked)
    table = speed_map_from_table(
        cells.speeds, cells.index, 5.0, (1.5, -2.0), 0.4, cells.ood_codes, stamp_ns=77, hazard_table=cells.hazard
    )
    assert table.SerializeToString() == gathered.SerializeToString()
    np.testing.assert_array_equal(cells.risk_map(), layers)
    speeds, _, _, _, ood, hazard_layers = msg_to_speed_map_with_hazard(table)
    np.testing.assert_array_equal(speeds, layers)
    np.testing.assert_array_equal(hazard_layers, result.hazard)
    if blocked is not None:
        assert (speeds[:, blocked] == 0).all() and blocked.any()
        np.testing.assert_array_equal(ood, result.ood)  # a remembered stall keeps its class's OOD mark


def test_mixture_map_of_a_posterior_by_hand() -> None:
    """The speed map from a fused class posterior: per cell the risk of the mixture PMF Σ_c P(c)·p(s | c)
    (computed here by building that PMF and calling risk.cvar / risk.mean), the expected stall hazard
    Σ_c P(c)·λ(c), blocked cells 0 m/s, unknown cells the unknown value (−1)."""
    from stack.speedmap.hazard import StallHazard

    hazard = StallHazard(
        ["dirt", "grass"], list(np.linspace(0, 5, 11)), [[100.0] * 10, [50.0] * 10], [[0] * 10, [0] * 5 + [2] * 5]
    )
    builder = SpeedMapBuilder(SpeedModel(["dirt", "grass"], seed=3, stall_hazard=hazard), 0.1, 0.6, num_layers=10)
    probs = np.zeros((2, 2, 3), dtype=np.float32)
    probs[:, 0, 0] = [0.3, 0.7]
    probs[:, 0, 1] = [1.0, 0.0]
    probs[:, 0, 2] = [0.5, 0.5]  # blocked
    probs[:, 1, 0] = [0.9, 0.1]
    unknown = np.zeros((2, 3), bool)
    unknown[1, 1:] = True
    blocked = np.zeros((2, 3), bool)
    blocked[0, 2] = True
    result = builder.build_mixture_map(probs, unknown_mask=unknown, blocked=blocked)
    table = builder.pmf_table()  # [K, C, B]
    lam = builder.hazard_table()[:, :2]
    for r, c in [(0, 0), (0, 1), (1, 0)]:
        mixture = np.einsum("c,kcb->kb", probs[:, r, c].astype(np.float64), table.astype(np.float64))
        expected = 0.6 * risk.cvar(mixture, builder.edges, 0.1) + 0.4 * risk.mean(mixture, builder.edges)
        np.testing.assert_allclose(result.risk_map[:, r, c], expected, rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(result.hazard[:, r, c], lam @ probs[:, r, c], rtol=1e-5)
    assert (result.risk_map[:, 0, 2] == 0).all()  # a remembered stall
    assert (result.risk_map[:, 1, 1:] == -1).all() and (result.hazard[:, 1, 1:] == -1).all()
    # one-hot posteriors give the label map's values
    labels_result = builder.build_from_labels(np.array([[0, 1]]))
    onehot = builder.build_mixture_map(np.eye(2, dtype=np.float32)[:, None, :])
    np.testing.assert_allclose(onehot.risk_map, labels_result.risk_map, rtol=1e-5, atol=1e-6)
