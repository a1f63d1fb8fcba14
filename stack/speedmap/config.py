"""Speed-map parameters (configs/speedmap.yaml): model shape, data-set extraction, training, map building."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

from stack.config import Fraction, NonNegFloat, NonNegInt, PosFloat, PosInt, each, ge, in_range, load_dataclass

DEFAULT_CONFIG = "speedmap.yaml"


@dataclass(frozen=True)
class ModelConfig:
    """Shape of p_θ(s | s_cmd, o): the kernel table by default, the paper's network with family "mlp"."""

    s_max: PosFloat = 5.0  # m/s, top of the speed bins
    num_bins: Annotated[int, ge(2)] = 10  # B speed bins over [0, s_max]
    hidden_sizes: Annotated[tuple[int, ...], each(ge(1))] = (64, 64)  # ReLU hidden layers (units each)
    # "kernel" (default: best held-out NLL, docs/speed-model.md): realized/commanded ratio table on knots,
    # kernel-smoothed across commanded speed; "mlp": the paper's network; "histogram": a Dirichlet-smoothed
    # table per (class, commanded-speed bin) (stack/speedmap/families.py)
    family: Literal["mlp", "histogram", "kernel"] = "kernel"
    commanded_bins: Annotated[int, ge(1)] = 10  # histogram: commanded-speed bins over [0, s_max]
    concentration: PosFloat = 0.5  # histogram: Dirichlet pseudo-count per speed bin
    kernel_knots: Annotated[int, ge(2)] = 20  # kernel: commanded-speed knots over [0, s_max]
    # kernel: bins of realized / max(commanded, s_max / num_bins) over [0, ratio_max]
    ratio_bins: Annotated[int, ge(2)] = 30
    ratio_max: PosFloat = 1.5  # kernel: a higher ratio counts as this
    kernel_bandwidths: Annotated[tuple[float, ...], each(ge(0.01))] = (0.1, 0.2, 0.35, 0.5, 0.75, 1.0)  # m/s
    kernel_concentrations: Annotated[tuple[float, ...], each(ge(0.01))] = (0.5, 2.0, 8.0, 32.0)  # pseudo-counts
    kernel_floors: Annotated[tuple[float, ...], each(ge(0.001))] = (0.01, 0.1, 0.5)  # pseudo-counts per bin
    # kernel: the stuck share (ratio below stuck_ratio) pooled over a wider bandwidth (m/s; 0 = not). Fixed
    # at 1 m/s by default: the in-log held-out blocks prefer 0 (no pooling), another seed's log prefers 1 m/s
    # (NLL 0.44 vs 0.52) and its CVaR then changes smoothly across layers (docs/speed-model.md)
    stuck_ratio: PosFloat = 0.1
    stall_bandwidths: Annotated[tuple[float, ...], each(ge(0))] = (1.0,)


@dataclass(frozen=True)
class DatasetConfig:
    """Rules for turning SpeedSample streams into (commanded, class, realized) training tuples."""

    topic_suffix: str = "/sim/speed"  # any robot namespace: bw/<robot>/sim/speed
    min_commanded_speed: NonNegFloat = 0.1  # m/s; below = a commanded stop (or reverse): dropped
    step_threshold: NonNegFloat = 0.3  # m/s; a command change larger than this starts a transient
    settle_time: NonNegFloat = 1.0  # s dropped after a step (and after a gap in the stream)
    max_gap: NonNegFloat = 0.25  # s without samples that counts as a discontinuity
    reverse: Literal["clip", "drop"] = "clip"  # negative realized speed → 0 m/s (stuck/sliding back)


@dataclass(frozen=True)
class TrainConfig:
    """Optimiser settings (the paper: Adam, lr 0.005, 10 epochs)."""

    epochs: PosInt = 10
    learning_rate: PosFloat = 0.005
    # "cosine": anneal from learning_rate to 0 over the run (the final iterate of constant-rate Adam
    # with small batches jitters by ~0.1 in total variation); "constant": the paper's plain Adam.
    lr_schedule: Literal["cosine", "constant"] = "cosine"
    batch_size: PosInt = 64
    val_fraction: Annotated[float, in_range(0, 1, open_hi=True)] = 0.2
    seed: int = 0
    # held-out split and event weighting (stack/speedmap/episodes.py)
    split: Literal["blocks", "random"] = "blocks"  # whole time blocks held out; "random": samples (old)
    block_s: PosFloat = 5.0  # s of one stream per time block
    stall_speed: PosFloat = 0.25  # m/s: realized below this ...
    stall_ratio: Fraction = 0.5  # ... and below this share of the command is a stall
    stall_event_s: NonNegFloat = 1.0  # s: a longer stall weighs as this much driving (0 = no weighting)
    early_stopping: bool = True  # mlp: keep the epoch with the lowest held-out NLL ...
    patience: PosInt = 3  # ... and stop after this many epochs without improvement
    min_class_samples: NonNegInt = 300  # `bushwhack train` warns below this many samples of a class


@dataclass(frozen=True)
class OnlineBetaConfig:
    """Online β from speed surprise (stack/speedmap/online_beta.py, rule in docs/concepts/beyond-the-paper.md)."""

    enabled: bool = False
    beta_min: Fraction = 0.3  # β when the realized speeds match the model (relax toward it)
    beta_max: Fraction = 1.0  # β when they sit persistently in the model's lower tail
    tail: Annotated[float, in_range(0, 1, open_lo=True, open_hi=True)] = 0.1  # lower-tail level: a realized
    #                                  speed below the predicted `tail` quantile
    tau_s: PosFloat = 3.0  # s of driving: time constant of the tail-rate moving average
    gain: NonNegFloat = 3.0  # β per unit of tail rate above `tail`
    rise_rate: PosFloat = 0.5  # β/s at most while raising β (be careful fast) ...
    relax_rate: PosFloat = 0.05  # ... and while relaxing it (trust again slowly)
    step: PosFloat = 0.02  # set (and publish) β when it moved by at least this
    min_commanded_speed: NonNegFloat = 0.3  # m/s; slower commands say little about the terrain: skipped
    max_yaw_rate: PosFloat = 1.5  # rad/s; harder commanded turns (beyond the training driver's) skipped
    response_time_s: NonNegFloat = 0.4  # s; the command is low-passed with this before picking the layer
    max_dt_s: PosFloat = 0.1  # s; a longer gap between used samples weighs as this much

    def validate(self) -> None:
        if self.beta_min > self.beta_max:
            raise ValueError(f"beta_min: must be <= beta_max, got {self.beta_min} > {self.beta_max}")


@dataclass(frozen=True)
class AdaptationConfig:
    """Dirichlet posteriors of the speed PMFs (stack/speedmap/adaptation.py; configs/speedmap.yaml `map.adaptation`)."""

    enabled: bool = False
    prior_strength_s: float = 10.0  # s of driving the learned PMF is worth, per (layer, class)
    unseen_prior_strength_s: float = 2.0  # s, for classes the model never saw (conservative prior mean)
    min_commanded_speed: float = 0.3  # m/s; slower commands say little about the terrain
    max_yaw_rate: float = 1.5  # rad/s; harder commanded turns are skipped (skid-steer scrub)
    response_time_s: float = 0.4  # s; the command is low-passed with this to pick the layer
    transient_speed: float = 0.5  # m/s; |command − low-passed| above this: still accelerating, skipped
    max_dt_s: float = 0.1  # s; a sample weighs its gap to the previous one, at most this

    def validate(self) -> None:
        for name in ("prior_strength_s", "unseen_prior_strength_s", "max_dt_s", "transient_speed"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: must be > 0, got {getattr(self, name)}")
        for name in ("min_commanded_speed", "max_yaw_rate", "response_time_s"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name}: must be >= 0, got {getattr(self, name)}")


@dataclass(frozen=True)
class OodConfig:
    """Out-of-distribution terrain (stack/speedmap/ood.py): classes the model never saw, and (class,
    commanded-speed layer) pairs with less than `min_samples` training samples, get the fallback."""

    enabled: bool = True
    min_samples: NonNegInt = 0  # training samples a (class, layer) pair needs; 0 = no support check
    fallback_speed: Annotated[float | None, ge(0)] = None  # m/s for OOD cells (capped at each layer's
    #                                      commanded speed);
    #                                      None = the unknown value (0 m/s to the planner, as in the paper)
    unseen_as: str = ""  # enabled: false → classes the model lacks read as this model
    #                                      class ("" = the model's first class), i.e. no OOD handling


@dataclass(frozen=True)
class MapConfig:
    """Map building: layers, risk and what unknown cells hold."""

    model_path: str = ""
    num_layers: PosInt = 10  # K commanded-speed layers over [0, s_max]
    alpha: Annotated[float, in_range(0, 1, open_lo=True)] = 0.1  # CVaR level
    beta: Fraction = 0.5  # risk weight: β·CVaR + (1 − β)·mean
    unknown_value: float = -1.0  # negative marks unknown (the planner reads 0 m/s)
    input: Literal["probabilities", "labels"] = "labels"  # the semantic map's class posterior (the exact
    #   mixture) or its most likely class per cell (the paper's; the OOD handling works on labels)
    publish_distribution: bool = False
    publish_hazard: bool = True  # 'hazard@LO-HI' fields (the model's stall hazard), if it has one
    stall_memory_threshold: float = 0.5  # semantic-map stall_memory at or above this → 0 m/s (an obstacle)
    online_beta: OnlineBetaConfig = field(default_factory=OnlineBetaConfig)
    adaptation: AdaptationConfig = field(default_factory=AdaptationConfig)  # Dirichlet posteriors of the PMFs
    ood: OodConfig = field(default_factory=OodConfig)


@dataclass(frozen=True)
class SpeedMapConfig:
    model: ModelConfig = field(default_factory=ModelConfig)
    dataset: DatasetConfig = field(default_factory=DatasetConfig)
    training: TrainConfig = field(default_factory=TrainConfig)
    map: MapConfig = field(default_factory=MapConfig)


def load_config(path: str | Path | None = DEFAULT_CONFIG, overrides: dict[str, Any] | None = None) -> SpeedMapConfig:
    """configs/speedmap.yaml (or `path`) plus dotted overrides like {'training.epochs': 3}."""
    return load_dataclass(SpeedMapConfig, path, overrides)
