"""Fit p_θ(s | s_cmd, o) to (commanded speed, class, realized speed) tuples by maximum likelihood.

The target of a tuple is the speed bin of its realized speed (speeds above s_max count in the last
bin, below 0 in the first); the loss is the negative log-likelihood of that bin (cross entropy, nats).
Defaults follow the paper: Adam, learning rate 0.005, 10 epochs. Seeded: the same data set and seed
give the same model (network initialisation, split and shuffling all come from the seed).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn

from stack.speedmap.config import ModelConfig, TrainConfig
from stack.speedmap.dataset import SpeedDataset, finite_or_none
from stack.speedmap.model import SpeedDistributionNet, SpeedModel, TrainingSummary


@dataclass
class TrainProgress:
    """One progress report: after a batch (batch < num_batches) or at the end of an epoch (done)."""

    epoch: int
    epochs: int
    batch: int
    num_batches: int
    train_nll: float  # running mean over the epoch so far
    val_nll: float | None  # set at the end of an epoch
    seconds: float
    done: bool


def speed_bin_index(realized_speed: torch.Tensor, s_max: float, num_bins: int) -> torch.Tensor:
    """Index of the equal-width bin on [0, s_max] holding each realized speed (clamped to the ends)."""
    return torch.clamp((realized_speed / s_max * num_bins).floor().long(), 0, num_bins - 1)


def _tensors(dataset: SpeedDataset, model: SpeedModel) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    index = torch.from_numpy(dataset.class_index)
    one_hot = torch.nn.functional.one_hot(index, model.num_classes).float()
    cmd = torch.from_numpy(dataset.commanded_speed.astype(np.float32))
    target = speed_bin_index(torch.from_numpy(dataset.realized_speed.astype(np.float32)), model.s_max, model.num_bins)
    return one_hot, cmd, target


@torch.no_grad()
def evaluate_nll(model: SpeedModel, dataset: SpeedDataset) -> float:
    """Mean negative log-likelihood (nats) of the data set's speed bins under the model."""
    if len(dataset) == 0:
        return float("nan")
    one_hot, cmd, target = _tensors(dataset, model)
    return float(nn.functional.cross_entropy(model.logits(one_hot, cmd), target))


def split(dataset: SpeedDataset, val_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Random train/validation index split (seeded)."""
    order = np.random.default_rng(seed).permutation(len(dataset))
    num_val = int(round(val_fraction * len(dataset)))
    return order[num_val:], order[:num_val]


def subset(dataset: SpeedDataset, index: np.ndarray) -> SpeedDataset:
    return SpeedDataset(
        dataset.commanded_speed[index],
        dataset.class_index[index],
        dataset.realized_speed[index],
        dataset.class_names,
        dataset.sources,
        dataset.stats,
        dataset.rules,
    )


def train_model(
    dataset: SpeedDataset,
    model_config: ModelConfig | None = None,
    train_config: TrainConfig | None = None,
    progress: Callable[[TrainProgress], None] | None = None,
) -> SpeedModel:
    """Train a new model on `dataset`; the returned model carries its training summary."""
    model_config = model_config or ModelConfig()
    cfg = train_config or TrainConfig()
    if len(dataset) == 0:
        raise ValueError("the data set is empty: nothing to train on")
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(cfg.seed)
        net = SpeedDistributionNet(len(dataset.class_names), model_config.num_bins, model_config.hidden_sizes)
    model = SpeedModel(
        dataset.class_names, model_config.s_max, model_config.num_bins, model_config.hidden_sizes, net=net
    )
    train_index, val_index = split(dataset, cfg.val_fraction, cfg.seed)
    train_set, val_set = subset(dataset, train_index), subset(dataset, val_index)
    one_hot, cmd, target = _tensors(train_set, model)
    features = model.features(one_hot, cmd)
    optimiser = torch.optim.Adam(model.net.parameters(), lr=cfg.learning_rate)
    generator = torch.Generator().manual_seed(cfg.seed)
    n = features.shape[0]
    num_batches = max(1, math.ceil(n / cfg.batch_size))
    schedule = (
        torch.optim.lr_scheduler.CosineAnnealingLR(optimiser, T_max=cfg.epochs * num_batches)
        if cfg.lr_schedule == "cosine"
        else None
    )
    start = time.perf_counter()
    train_nll = val_nll = float("nan")
    for epoch in range(1, cfg.epochs + 1):
        model.net.train()
        order = torch.randperm(n, generator=generator)
        total, seen = 0.0, 0
        for batch in range(num_batches):
            rows = order[batch * cfg.batch_size : (batch + 1) * cfg.batch_size]
            loss = nn.functional.cross_entropy(model.net(features[rows]), target[rows])
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            optimiser.step()
            if schedule is not None:
                schedule.step()
            total += float(loss.detach()) * rows.shape[0]
            seen += rows.shape[0]
            if progress is not None and (batch + 1) % 50 == 0:
                progress(
                    TrainProgress(
                        epoch,
                        cfg.epochs,
                        batch + 1,
                        num_batches,
                        total / seen,
                        None,
                        time.perf_counter() - start,
                        False,
                    )
                )
        model.net.eval()
        train_nll = total / max(seen, 1)
        val_nll = evaluate_nll(model, val_set) if len(val_set) else float("nan")
        if progress is not None:
            progress(
                TrainProgress(
                    epoch,
                    cfg.epochs,
                    num_batches,
                    num_batches,
                    train_nll,
                    finite_or_none(val_nll),
                    time.perf_counter() - start,
                    True,
                )
            )
    edges = model.edges
    model.training = TrainingSummary(
        class_counts=[int(x) for x in dataset.class_counts()],
        commanded_speed_edges=[float(e) for e in edges],
        class_speed_counts=dataset.class_speed_counts(edges).tolist(),
        sources=list(dataset.sources),
        seed=cfg.seed,
        num_train=len(train_set),
        num_val=len(val_set),
        train_nll=finite_or_none(train_nll),
        val_nll=finite_or_none(val_nll),
        epochs=cfg.epochs,
        learning_rate=cfg.learning_rate,
        batch_size=cfg.batch_size,
        extraction={"rules": dict(dataset.rules), "counts": asdict(dataset.stats)},
    )
    return model
