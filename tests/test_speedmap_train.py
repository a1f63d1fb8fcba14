"""Training on synthetic data drawn from known speed distributions recovers them.

Ground truth (s_max = 5 m/s, 10 bins of 0.5 m/s, commanded speed c uniform on [0.1, 5]):
- dirt: unimodal, realized ~ N(0.9·c, 0.3²)
- vegetation: bimodal, stuck with probability 0.3 (realized ~ U[0, 0.4]) else through,
  realized ~ N(0.85·c, 0.3²)
Realized speeds are binned with clamping (below 0 → first bin, above s_max → last bin), so the true
binned PMF at a commanded speed has a closed form through the normal CDF.

Distance bound, per class and commanded-speed layer k (centre c_k): total variation
TV(p̂, p) = ½ Σ_i |p̂_i − p_i|. A histogram of n_k samples has E|p̂_i − p_i| ≤ sqrt(p_i(1 − p_i)/n_k),
so E[TV] ≤ ½ Σ_i sqrt(p_i/n_k) ≤ ½ sqrt(B/n_k) (Cauchy–Schwarz), with n_k the samples of that class
whose commanded speed falls in the layer. The network pools neighbouring commanded speeds, so it
should do no worse than that per-layer histogram; we allow 3× the histogram's expected error:
bound_k = 1.5·sqrt(B/n_k) (≈ 0.13 for n_k ≈ 1400; over 8 seeds the largest TV seen was 0.075).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from stack.speedmap.config import ModelConfig, TrainConfig
from stack.speedmap.dataset import synthetic_dataset
from stack.speedmap.model import SpeedModel, bin_edges, layer_speeds
from stack.speedmap.train import evaluate_nll, train_model

S_MAX, BINS, K = 5.0, 10, 10
CLASSES = ("dirt", "vegetation")
P_STUCK, STUCK_MAX = 0.3, 0.4


def sample_realized(rng: np.random.Generator, cls: np.ndarray, cmd: np.ndarray) -> np.ndarray:
    dirt = rng.normal(0.9 * cmd, 0.3)
    through = rng.normal(0.85 * cmd, 0.3)
    stuck = rng.uniform(0.0, STUCK_MAX, cmd.shape)
    vegetation = np.where(rng.random(cmd.shape) < P_STUCK, stuck, through)
    return np.where(cls == 0, dirt, vegetation)


def _normal_binned(mu: float, sigma: float, edges: np.ndarray) -> np.ndarray:
    cdf = torch.special.ndtr(torch.tensor((edges - mu) / sigma, dtype=torch.float64)).numpy()
    cdf[0], cdf[-1] = 0.0, 1.0  # clamping: the tails fall into the end bins
    return np.diff(cdf)


def true_pmf(class_name: str, cmd: float, edges: np.ndarray) -> np.ndarray:
    if class_name == "dirt":
        return _normal_binned(0.9 * cmd, 0.3, edges)
    stuck = np.clip(np.minimum(edges[1:], STUCK_MAX) - edges[:-1], 0, None) / STUCK_MAX
    return P_STUCK * stuck + (1 - P_STUCK) * _normal_binned(0.85 * cmd, 0.3, edges)


@pytest.mark.parametrize("family", ["mlp", "kernel"])
def test_training_recovers_bimodal_and_unimodal_distributions(family: str) -> None:
    rng = np.random.default_rng(7)
    data = synthetic_dataset(rng, 30_000, CLASSES, sample_realized, S_MAX)
    reports = []
    config = ModelConfig(S_MAX, BINS, (64, 64), family=family)
    model = train_model(data, config, TrainConfig(seed=3), progress=reports.append)
    if family == "mlp":  # i.i.d. samples: the held-out NLL keeps falling, no early stop
        assert [r.epoch for r in reports if r.done] == list(range(1, 11))
    edges = bin_edges(S_MAX, BINS)
    speeds = layer_speeds(K, S_MAX)
    table = model.pmf_table(speeds)  # [K, C, B]
    layer_edges = np.linspace(0, S_MAX, K + 1)
    for c, name in enumerate(CLASSES):
        cmd = data.commanded_speed[data.class_index == c]
        n_k = np.histogram(cmd, layer_edges)[0]
        for k, speed in enumerate(speeds):
            truth = true_pmf(name, speed, edges)
            tv = 0.5 * np.abs(table[k, c] - truth).sum()
            bound = 1.5 * np.sqrt(BINS / n_k[k])
            assert tv < bound, f"{name} at {speed} m/s: TV {tv:.3f} ≥ bound {bound:.3f}"
    # The shapes the paper's figure shows: vegetation at a high command has mass near 0 and near the
    # command, with little between; dirt is unimodal near the command.
    veg, dirt = table[-2, 1], table[-2, 0]  # commanded 4.25 m/s
    assert veg[0] > 0.2 and veg[6:9].sum() > 0.5 and veg[2:5].sum() < 0.05
    assert dirt[0] < 0.01 and np.argmax(dirt) == 7 and dirt[6:9].sum() > 0.9
    # Training summary and NLL bookkeeping.
    summary = model.training
    assert summary.class_counts == [int(x) for x in np.bincount(data.class_index)]
    assert np.array(summary.class_speed_counts).sum() == len(data)
    assert summary.num_train + summary.num_val == len(data) and summary.seed == 3
    assert summary.val_nll is not None
    if family == "mlp":
        assert abs(summary.val_nll - min(r.val_nll for r in reports if r.done)) < 1e-9


def test_training_is_reproducible_and_beats_the_prior() -> None:
    rng = np.random.default_rng(1)
    data = synthetic_dataset(rng, 3_000, CLASSES, sample_realized, S_MAX)
    cfg = TrainConfig(epochs=2, seed=5)
    a = train_model(data, ModelConfig(family="mlp"), cfg)
    b = train_model(data, ModelConfig(family="mlp"), cfg)
    for (ka, va), (kb, vb) in zip(a.net.state_dict().items(), b.net.state_dict().items(), strict=True):
        assert ka == kb and torch.equal(va, vb)
    untrained = SpeedModel(CLASSES, seed=0)
    assert evaluate_nll(a, data) < evaluate_nll(untrained, data) - 0.5
