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
class MapConfig:
    """Map building: layers, risk and what unknown cells hold."""

    model_path: str = ""
    num_layers: int = 10                    # K commanded-speed layers over [0, s_max]
    alpha: float = 0.1                      # CVaR level
    beta: float = 0.5                       # risk weight: β·CVaR + (1 − β)·mean
    unknown_value: float = -1.0             # negative marks unknown (the planner reads 0 m/s)
    publish_distribution: bool = False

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
