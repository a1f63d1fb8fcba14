"""Fit p_θ(s | s_cmd, o) to (commanded speed, class, realized speed) tuples by maximum likelihood.

The target of a tuple is the speed bin of its realized speed (speeds above s_max count in the last
bin, below 0 in the first); the loss is the negative log-likelihood of that bin (cross entropy, nats).

What respects the data (stack/speedmap/episodes.py):
- the held-out split takes whole time blocks of the stream (`split: blocks`, 15 s each by default),
  never random samples of one correlated stream (`split: random` is the old behaviour);
- every sample weighs its event weight: one long stall counts as `stall_event_s` seconds of driving,
  not as hundreds of samples (the loss and the held-out NLL are weighted means);
- the mlp keeps the epoch with the lowest held-out NLL and stops after `patience` epochs without one
  (`early_stopping`); the table families choose their smoothing by the held-out NLL.
Network defaults follow the paper: Adam, learning rate 0.005, at most 10 epochs. Seeded: the same data
set and seed give the same model (network initialisation, split and shuffling all come from the seed).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn

from stack.speedmap import families
from stack.speedmap.config import ModelConfig, TrainConfig
from stack.speedmap.dataset import SpeedDataset, finite_or_none
from stack.speedmap.episodes import EpisodeRules, Episodes, block_split, find_episodes
from stack.speedmap.model import SpeedDistributionNet, SpeedModel, TableNet, TrainingSummary, bin_edges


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
def evaluate_nll(model: SpeedModel, dataset: SpeedDataset, weight: np.ndarray | None = None) -> float:
    """Mean negative log-likelihood (nats) of the data set's speed bins under the model (weighted mean
    with per-sample weights)."""
    if len(dataset) == 0:
        return float("nan")
    one_hot, cmd, target = _tensors(dataset, model)
    losses = nn.functional.cross_entropy(model.logits(one_hot, cmd), target, reduction="none")
    if weight is None:
        return float(losses.mean())
    w = torch.as_tensor(weight, dtype=losses.dtype)
    return float((losses * w).sum() / w.sum().clamp(min=1e-12))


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
        None if dataset.stamp_ns is None else dataset.stamp_ns[index],
        None if dataset.stream is None else dataset.stream[index],
    )


def episode_rules(cfg: TrainConfig) -> EpisodeRules:
    """The training config's block and stall-event rules."""
    return EpisodeRules(cfg.block_s, cfg.stall_speed, cfg.stall_ratio, cfg.stall_event_s)


def split_dataset(dataset: SpeedDataset, cfg: TrainConfig) -> tuple[Episodes, np.ndarray, np.ndarray]:
    """(episodes, train index, held-out index) by the config's split rule."""
    episodes = find_episodes(dataset, episode_rules(cfg))
    if cfg.split == "random":
        train_index, val_index = split(dataset, cfg.val_fraction, cfg.seed)
    else:
        train_index, val_index = block_split(episodes, cfg.val_fraction, cfg.seed)
    return episodes, train_index, val_index


def train_model(
    dataset: SpeedDataset,
    model_config: ModelConfig | None = None,
    train_config: TrainConfig | None = None,
    progress: Callable[[TrainProgress], None] | None = None,
) -> SpeedModel:
    """Train a new model of `model_config.family` on `dataset`; it carries its training summary."""
    model_config = model_config or ModelConfig()
    cfg = train_config or TrainConfig()
    if len(dataset) == 0:
        raise ValueError("the data set is empty: nothing to train on")
    episodes, train_index, val_index = split_dataset(dataset, cfg)
    weight = episodes.weight
    train_set, val_set = subset(dataset, train_index), subset(dataset, val_index)
    w_train, w_val = weight[train_index], weight[val_index]
    if model_config.family == "mlp":
        model, train_nll, val_nll, epochs, best_epoch = _train_mlp(
            dataset, train_set, val_set, w_train, w_val, model_config, cfg, progress
        )
    else:
        model = _fit_table(dataset.class_names, train_set, val_set, w_train, w_val, model_config)
        train_nll, val_nll, epochs, best_epoch = evaluate_nll(model, train_set, w_train), float("nan"), 0, None
        val_nll = evaluate_nll(model, val_set, w_val) if len(val_set) else float("nan")
    edges = model.edges
    cmd_edges = families.commanded_edges(model.s_max, model_config.commanded_bins)
    c = len(dataset.class_names)
    args = (train_set.commanded_speed, train_set.class_index, train_set.realized_speed, w_train, c, cmd_edges)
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
        epochs=epochs,
        learning_rate=cfg.learning_rate if model_config.family == "mlp" else None,
        batch_size=cfg.batch_size if model_config.family == "mlp" else None,
        extraction={"rules": dict(dataset.rules), "counts": asdict(dataset.stats)},
        split=cfg.split,
        blocks=episodes.num_blocks,
        stall_events=np.bincount(episodes.stall_class, minlength=c).astype(int).tolist(),
        weights=asdict(episode_rules(cfg)),
        best_epoch=best_epoch,
        speed_counts=families.speed_counts(*args, edges).tolist(),
        speed_moments=families.speed_moments(*args, model.s_max).tolist(),
    )
    return model


def _train_mlp(
    dataset: SpeedDataset,
    train_set: SpeedDataset,
    val_set: SpeedDataset,
    w_train: np.ndarray,
    w_val: np.ndarray,
    model_config: ModelConfig,
    cfg: TrainConfig,
    progress: Callable[[TrainProgress], None] | None,
) -> tuple[SpeedModel, float, float, int, int | None]:
    """The paper's network by weighted cross entropy; (model, train NLL, held-out NLL, epochs run, best
    epoch). With early stopping the returned weights are the best held-out epoch's."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(cfg.seed)
        net = SpeedDistributionNet(len(dataset.class_names), model_config.num_bins, model_config.hidden_sizes)
    model = SpeedModel(
        dataset.class_names, model_config.s_max, model_config.num_bins, model_config.hidden_sizes, net=net
    )
    one_hot, cmd, target = _tensors(train_set, model)
    features = model.features(one_hot, cmd)
    sample_weight = torch.as_tensor(w_train, dtype=torch.float32)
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
    best: tuple[float, int, dict[str, torch.Tensor]] | None = None
    epoch = 0
    for epoch in range(1, cfg.epochs + 1):
        model.net.train()
        order = torch.randperm(n, generator=generator)
        total, seen = 0.0, 0.0
        for batch in range(num_batches):
            rows = order[batch * cfg.batch_size : (batch + 1) * cfg.batch_size]
            w = sample_weight[rows]
            losses = nn.functional.cross_entropy(model.net(features[rows]), target[rows], reduction="none")
            loss = (losses * w).sum() / w.sum().clamp(min=1e-12)
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            optimiser.step()
            if schedule is not None:
                schedule.step()
            total += float((losses.detach() * w).sum())
            seen += float(w.sum())
            if progress is not None and (batch + 1) % 50 == 0:
                progress(
                    TrainProgress(
                        epoch,
                        cfg.epochs,
                        batch + 1,
                        num_batches,
                        total / max(seen, 1e-12),
                        None,
                        time.perf_counter() - start,
                        False,
                    )
                )
        model.net.eval()
        train_nll = total / max(seen, 1e-12)
        val_nll = evaluate_nll(model, val_set, w_val) if len(val_set) else float("nan")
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
        if cfg.early_stopping and math.isfinite(val_nll):
            if best is None or val_nll < best[0]:
                best = (val_nll, epoch, {k: v.detach().clone() for k, v in model.net.state_dict().items()})
            elif epoch - best[1] >= cfg.patience:
                break
    if best is not None:
        model.net.load_state_dict(best[2])
        val_nll = best[0]
        train_nll = evaluate_nll(model, train_set, w_train)
    return model, train_nll, val_nll, epoch, None if best is None else best[1]


def _fit_table(
    class_names: tuple[str, ...],
    train_set: SpeedDataset,
    val_set: SpeedDataset,
    w_train: np.ndarray,
    w_val: np.ndarray,
    model_config: ModelConfig,
) -> SpeedModel:
    """A histogram or kernel table fitted on the training split (the kernel's bandwidth and pseudo-count
    chosen per class by the held-out NLL; the first grid point when nothing is held out)."""
    s_max, b, c = model_config.s_max, model_config.num_bins, len(class_names)
    edges = bin_edges(s_max, b)
    family = model_config.family
    kc = model_config.commanded_bins if family == "histogram" else model_config.kernel_knots
    cmd_edges = families.commanded_edges(s_max, kc)
    knots = families.knot_centres(s_max, kc)
    ratio_max = model_config.ratio_max if family == "kernel" else 0.0
    rows = (train_set.commanded_speed, train_set.class_index, train_set.realized_speed, w_train, c, cmd_edges)
    if family == "kernel":
        counts = families.ratio_counts(*rows, model_config.ratio_bins, ratio_max, s_max / b)
    else:
        counts = families.speed_counts(*rows, edges)

    def build(table: np.ndarray, params: dict) -> SpeedModel:
        net = TableNet(
            torch.as_tensor(table, dtype=torch.float32),
            torch.as_tensor(knots / s_max),
            family == "kernel",
            ratio_max,
            b,
        )
        return SpeedModel(class_names, s_max, b, (), net=net, family=family, family_params=params)

    if family == "histogram":
        table = families.histogram_table(counts, model_config.concentration)
        return build(table, {"commanded_bins": kc, "concentration": model_config.concentration})
    stuck_bins = max(1, int(round(model_config.stuck_ratio / (ratio_max / model_config.ratio_bins))))
    grid = [
        (h, a, f, hs)
        for h in model_config.kernel_bandwidths
        for a in model_config.kernel_concentrations
        for f in model_config.kernel_floors
        for hs in model_config.stall_bandwidths
    ]
    tables = [
        families.pool_stall_share(families.kernel_table(counts, knots, h, a, f), counts, knots, stuck_bins, hs)
        for h, a, f, hs in grid
    ]
    best = np.zeros(c, np.int64)
    if len(val_set):
        nll = np.stack([_class_nll(build(t, {}), val_set, w_val, c) for t in tables])  # [G, C]
        best = families.select_per_class(nll)
    table = np.stack([tables[g][i] for i, g in enumerate(best)])
    params = {
        "knots": kc,
        "ratio_bins": model_config.ratio_bins,
        "ratio_max": ratio_max,
        "bandwidth_m_s": [grid[g][0] for g in best],
        "concentration": [grid[g][1] for g in best],
        "floor": [grid[g][2] for g in best],
        "stall_bandwidth_m_s": [grid[g][3] for g in best],
        "stuck_ratio_bins": stuck_bins,
    }
    return build(table, params)


@torch.no_grad()
def _class_nll(model: SpeedModel, dataset: SpeedDataset, weight: np.ndarray, num_classes: int) -> np.ndarray:
    """Weighted mean held-out NLL per class [C] (NaN for a class without held-out samples)."""
    one_hot, cmd, target = _tensors(dataset, model)
    losses = nn.functional.cross_entropy(model.logits(one_hot, cmd), target, reduction="none").numpy()
    w = np.asarray(weight, np.float64)
    total = np.bincount(dataset.class_index, weights=losses * w, minlength=num_classes)
    mass = np.bincount(dataset.class_index, weights=w, minlength=num_classes)
    with np.errstate(invalid="ignore", divide="ignore"):
        return total / mass
