"""Mapping parameters (configs/mapping.yaml): the grid core's and the mapping node's."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

from stack.config import NonNegFloat, PosFloat, PosInt, in_range, load_dataclass
from stack.mapping.memory import StallMemoryConfig


@dataclass(frozen=True)
class GridConfig:
    """The rolling semantic grid (section `grid`)."""

    width: PosInt = 100  # cells along x (columns)
    height: PosInt = 100  # cells along y (rows)
    resolution: PosFloat = 0.4  # m per cell
    max_range: PosFloat = 20.0  # m, horizontal hit distance from the robot beyond which hits are ignored
    min_range: NonNegFloat = 0.0  # m, hits closer than this (e.g. the robot's own body) are ignored
    follow_robot: bool = True  # fuse() recentres the grid on the scan's pose before fusing
    hit_weight: PosFloat = 1.0  # evidence added per labelled hit
    dirichlet_prior: NonNegFloat = 0.0  # pseudo-count per class added when turning evidence into probabilities
    decay_half_life_s: NonNegFloat = 0.0  # half-life of old evidence (s); 0 disables decay
    forget_below: NonNegFloat = 0.05  # a cell whose total evidence decays below this becomes unknown again
    # probability fusion (ProbabilisticGrid, node.source segmentation): see stack/mapping/grid.py
    observation_weight: Annotated[float, in_range(0.01, 1.0)] = 0.5  # log-evidence per view (views correlate)
    max_log_odds: PosFloat = 4.0  # clamp: the least likely class at most e^4 ≈ 55× below the most likely
    probability_floor: Annotated[float, in_range(1e-9, 0.5)] = 1e-3  # p below this counts as this (finite logs)
    unknown_label: Annotated[int, in_range(-128, -1)] = -1  # label of never-observed cells (a negative int8,
    #                                                        as in the paper)

    def validate(self) -> None:
        if self.min_range >= self.max_range:
            raise ValueError(f"max_range: must be > min_range, got {self.max_range} <= {self.min_range}")

    @property
    def extent(self) -> tuple[float, float]:
        """Grid size in metres (x, y)."""
        return self.width * self.resolution, self.height * self.resolution

    @property
    def decays(self) -> bool:
        return self.decay_half_life_s > 0 and math.isfinite(self.decay_half_life_s)


@dataclass(frozen=True)
class MappingNodeConfig:
    """The mapping node's own parameters (section `node`); the node builds on the pure grid core."""

    rate_hz: PosFloat = 10.0  # semantic grid publishing rate
    source: Literal["segmentation", "lidar", "patch", "ground_truth"] = "lidar"  # what fills the grid
    diagnostics: bool = False  # publish mapping/map_quality: the map against the truth (reads sim/truth_map and
    #                           sim/ground_truth for that only; no planning module may read the result)
    frame_id: str = "odom"
    class_names: tuple[str, ...] = ("dirt", "vegetation")  # the sim world's ground classes, in order
    pose_topic: Literal["sim/odom", "estimation/pose"] = "sim/odom"  # estimated pose the scans are placed with


@dataclass(frozen=True)
class MappingConfig:
    """configs/mapping.yaml as a whole."""

    grid: GridConfig = field(default_factory=GridConfig)
    node: MappingNodeConfig = field(default_factory=MappingNodeConfig)
    memory: StallMemoryConfig = field(default_factory=StallMemoryConfig)  # stall places as decaying obstacles


def load_mapping_config(
    path: str | Path | None = "mapping.yaml", overrides: dict[str, Any] | None = None
) -> MappingConfig:
    """Load configs/mapping.yaml (or `path`) plus dotted overrides ('grid.resolution=0.5')."""
    return load_dataclass(MappingConfig, path, overrides)
