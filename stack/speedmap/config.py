"""Speed-map parameters (configs/speedmap.yaml): model shape, data-set extraction, training, map building."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from stack.config import load_dataclass
from stack.speedmap.risk import check_alpha, check_beta

DEFAULT_CONFIG = "speedmap.yaml"


@dataclass(frozen=True)
class ModelConfig:
    """Shape of p_θ(s | s_cmd, o): the paper's network by default."""

    s_max: float = 5.0                                   # m/s, top of the speed bins
    num_bins: int = 10                                   # B speed bins over [0, s_max]
    hidden_sizes: tuple[int, ...] = (64, 64)             # ReLU hidden layers

    def validate(self) -> None:
        if not self.s_max > 0:
            raise ValueError(f"s_max: must be > 0, got {self.s_max}")
        if self.num_bins < 2:
            raise ValueError(f"num_bins: must be >= 2, got {self.num_bins}")
        if any(h < 1 for h in self.hidden_sizes):
            raise ValueError(f"hidden_sizes: every layer needs >= 1 unit, got {list(self.hidden_sizes)}")


@dataclass(frozen=True)
class DatasetConfig:
    """Rules for turning SpeedSample streams into (commanded, class, realized) training tuples."""

    topic_suffix: str = "/sim/speed"        # any robot namespace: bw/<robot>/sim/speed
    min_commanded_speed: float = 0.1        # m/s; below = a commanded stop (or reverse): dropped
    step_threshold: float = 0.3             # m/s; a command change larger than this starts a transient
    settle_time: float = 1.0                # s dropped after a step (and after a gap in the stream)
    max_gap: float = 0.25                   # s without samples that counts as a discontinuity
    reverse: Literal["clip", "drop"] = "clip"  # negative realized speed → 0 m/s (stuck/sliding back)

    def validate(self) -> None:
        for name in ("min_commanded_speed", "step_threshold", "settle_time", "max_gap"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name}: must be >= 0, got {getattr(self, name)}")


@dataclass(frozen=True)
class TrainConfig:
    """Optimiser settings (the paper: Adam, lr 0.005, 10 epochs)."""

    epochs: int = 10
    learning_rate: float = 0.005
    # "cosine": anneal from learning_rate to 0 over the run (the final iterate of constant-rate Adam
    # with small batches jitters by ~0.1 in total variation); "constant": the paper's plain Adam.
    lr_schedule: Literal["cosine", "constant"] = "cosine"
    batch_size: int = 64
    val_fraction: float = 0.2
    seed: int = 0

    def validate(self) -> None:
        if self.epochs < 1:
            raise ValueError(f"epochs: must be >= 1, got {self.epochs}")
        if not self.learning_rate > 0:
            raise ValueError(f"learning_rate: must be > 0, got {self.learning_rate}")
        if self.batch_size < 1:
            raise ValueError(f"batch_size: must be >= 1, got {self.batch_size}")
        if not 0 <= self.val_fraction < 1:
            raise ValueError(f"val_fraction: must be in [0, 1), got {self.val_fraction}")


@dataclass(frozen=True)
class OnlineBetaConfig:
    """Online β from speed surprise (stack/speedmap/online_beta.py, rule in ONLINE_BETA.md)."""

    enabled: bool = False
    beta_min: float = 0.3            # β when the realized speeds match the model (relax toward it)
    beta_max: float = 1.0            # β when they sit persistently in the model's lower tail
    tail: float = 0.1                # lower-tail level: a realized speed below the predicted `tail` quantile
    tau_s: float = 3.0               # s of driving: time constant of the tail-rate moving average
    gain: float = 3.0                # β per unit of tail rate above `tail`
    rise_rate: float = 0.5           # β/s at most while raising β (be careful fast) ...
    relax_rate: float = 0.05         # ... and while relaxing it (trust again slowly)
    step: float = 0.02               # set (and publish) β when it moved by at least this
    min_commanded_speed: float = 0.3  # m/s; slower commands say little about the terrain: skipped
    max_yaw_rate: float = 1.5        # rad/s; harder commanded turns (beyond the training driver's) skipped
    response_time_s: float = 0.4     # s; the command is low-passed with this before picking the layer
    max_dt_s: float = 0.1            # s; a longer gap between used samples weighs as this much

    def validate(self) -> None:
        if not 0.0 <= self.beta_min <= self.beta_max <= 1.0:
            raise ValueError(f"beta_min: need 0 <= beta_min <= beta_max <= 1, got {self.beta_min}, {self.beta_max}")
        if not 0.0 < self.tail < 1.0:
            raise ValueError(f"tail: must be in (0, 1), got {self.tail}")
        for name in ("tau_s", "rise_rate", "relax_rate", "step", "max_dt_s", "max_yaw_rate"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: must be > 0, got {getattr(self, name)}")
        for name in ("gain", "min_commanded_speed", "response_time_s"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name}: must be >= 0, got {getattr(self, name)}")


@dataclass(frozen=True)
class AdaptationConfig:
    """Dirichlet posteriors of the speed PMFs (stack/speedmap/adaptation.py; configs/speedmap.yaml `map.adaptation`)."""

    enabled: bool = False
    prior_strength_s: float = 10.0        # s of driving the learned PMF is worth, per (layer, class)
    unseen_prior_strength_s: float = 2.0  # s, for classes the model never saw (conservative prior mean)
    min_commanded_speed: float = 0.3      # m/s; slower commands say little about the terrain
    max_yaw_rate: float = 1.5             # rad/s; harder commanded turns are skipped (skid-steer scrub)
    response_time_s: float = 0.4          # s; the command is low-passed with this to pick the layer
    transient_speed: float = 0.5          # m/s; |command − low-passed| above this: still accelerating, skipped
    max_dt_s: float = 0.1                 # s; a sample weighs its gap to the previous one, at most this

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
    min_samples: int = 0                 # training samples a (class, layer) pair needs; 0 = no support check
    fallback_speed: float | None = None  # m/s for OOD cells (capped at each layer's commanded speed);
    #                                      None = the unknown value (0 m/s to the planner, as in the paper)
    unseen_as: str = ""                  # enabled: false → classes the model lacks read as this model
    #                                      class ("" = the model's first class), i.e. no OOD handling

    def validate(self) -> None:
        if self.min_samples < 0:
            raise ValueError(f"min_samples: must be >= 0, got {self.min_samples}")
        if self.fallback_speed is not None and self.fallback_speed < 0:
            raise ValueError(f"fallback_speed: must be >= 0 m/s or null (the unknown value), got {self.fallback_speed}")


@dataclass(frozen=True)
class MapConfig:
    """Map building: layers, risk and what unknown cells hold."""

    model_path: str = ""
    num_layers: int = 10                    # K commanded-speed layers over [0, s_max]
    alpha: float = 0.1                      # CVaR level
    beta: float = 0.5                       # risk weight: β·CVaR + (1 − β)·mean
    unknown_value: float = -1.0             # negative marks unknown (the planner reads 0 m/s)
    publish_distribution: bool = False
    publish_hazard: bool = True             # 'hazard@LO-HI' fields (the model's stall hazard), if it has one
    stall_memory_threshold: float = 0.5     # semantic-map stall_memory at or above this → 0 m/s (an obstacle)
    online_beta: OnlineBetaConfig = field(default_factory=OnlineBetaConfig)
    adaptation: AdaptationConfig = field(default_factory=AdaptationConfig)  # Dirichlet posteriors of the PMFs
    ood: OodConfig = field(default_factory=OodConfig)

    def validate(self) -> None:
        if self.num_layers < 1:
            raise ValueError(f"num_layers: must be >= 1, got {self.num_layers}")
        try:
            check_alpha(self.alpha)
        except ValueError as e:
            raise ValueError(f"alpha: {e}") from None
        try:
            check_beta(self.beta)
        except ValueError as e:
            raise ValueError(f"beta: {e}") from None


@dataclass(frozen=True)
class SpeedMapConfig:
    model: ModelConfig = field(default_factory=ModelConfig)
    dataset: DatasetConfig = field(default_factory=DatasetConfig)
    training: TrainConfig = field(default_factory=TrainConfig)
    map: MapConfig = field(default_factory=MapConfig)


def load_config(path: str | Path | None = DEFAULT_CONFIG,
                overrides: dict[str, Any] | None = None) -> SpeedMapConfig:
    """configs/speedmap.yaml (or `path`) plus dotted overrides like {'training.epochs': 3}."""
    return load_dataclass(SpeedMapConfig, path, overrides)
