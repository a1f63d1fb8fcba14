"""Out-of-distribution terrain from the model file's training-data summary (pure core, no middleware).

Two kinds of input the model cannot be trusted on:
- a terrain class it never saw: the semantic map names a class the model file does not list (or
  lists with zero training samples);
- a (class, commanded-speed layer) pair with too little support: fewer than ``min_samples`` training
  samples whose commanded speed falls in the layer's range [k/K, (k+1)/K]·s_max. The training summary
  counts samples per (class, commanded-speed bin) on its own edges; a layer's support is the sum of
  the bins' counts weighted by the fraction of each bin that the layer covers (exact when the edges
  coincide, as they do for the default K = B = 10).

Classes are matched BY NAME between the semantic map and the model: classes unknown to the model are
OOD (or, with OOD handling off, read as a configured known class, like a closed-set segmenter would
label them); classes the model knows but the map lacks are simply absent.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from stack.speedmap.model import TrainingSummary

# Values of the published "ood" grid field (uint8).
OOD_NONE = 0  # in distribution (or unknown cell)
OOD_CLASS = 1  # class never seen in training: every layer holds the fallback
OOD_SUPPORT = 2  # class seen, but some commanded-speed layers lack support: those hold the fallback


def layer_support(training: TrainingSummary, num_classes: int, num_layers: int, s_max: float) -> np.ndarray | None:
    """[K, C] training samples per (layer, class), or None if the summary has no per-bin counts."""
    counts = np.asarray(training.class_speed_counts, dtype=np.float64)
    edges = np.asarray(training.commanded_speed_edges, dtype=np.float64)
    if counts.ndim != 2 or counts.shape[0] != num_classes or edges.shape != (counts.shape[1] + 1,):
        return None
    layer_edges = np.linspace(0.0, s_max, num_layers + 1)
    lo = np.maximum(layer_edges[:-1, None], edges[None, :-1])  # [K, Kc]
    hi = np.minimum(layer_edges[1:, None], edges[None, 1:])
    widths = np.maximum(np.diff(edges), 1e-12)
    overlap = np.clip(hi - lo, 0.0, None) / widths[None, :]  # fraction of bin j inside layer k
    return overlap @ counts.T  # [K, C]


def low_support(
    training: TrainingSummary, num_classes: int, num_layers: int, s_max: float, min_samples: int
) -> np.ndarray | None:
    """[K, C] True where the pair has fewer than min_samples training samples; None = no check possible
    (min_samples 0, or a model without a training summary)."""
    if min_samples <= 0:
        return None
    support = layer_support(training, num_classes, num_layers, s_max)
    return None if support is None else support < min_samples


def unseen_classes(training: TrainingSummary, class_names: Sequence[str]) -> list[str]:
    """Model classes with zero training samples (a model file can list a class it never saw)."""
    counts = list(training.class_counts)
    if len(counts) != len(class_names):
        return []
    return [n for n, c in zip(class_names, counts) if c <= 0]


@dataclass(frozen=True)
class ClassMapping:
    """Semantic-map label → column of the speed-map tables: a model class index, or ``ood_column``."""

    lut: np.ndarray  # [M] int64 for the map's M classes
    ood_names: tuple[str, ...]  # map classes treated as OOD
    aliased: tuple[str, ...]  # map classes read as `unseen_as` (OOD handling off)


def map_classes(
    map_names: Sequence[str],
    model_names: Sequence[str],
    ood_column: int,
    *,
    enabled: bool = True,
    unseen_as: str = "",
    never_seen: Sequence[str] = (),
) -> ClassMapping:
    """Match map classes to model classes by name (see the module docstring).

    ``never_seen``: model classes with no training samples, OOD like absent ones when enabled.
    Raises ValueError if ``unseen_as`` is not a model class.
    """
    index = {n: i for i, n in enumerate(model_names)}
    alias = unseen_as or model_names[0]
    if alias not in index:
        raise ValueError(f"ood.unseen_as: '{alias}' is not a class of the model ({', '.join(model_names)})")
    lut = np.empty(len(map_names), np.int64)
    ood: list[str] = []
    aliased: list[str] = []
    for j, name in enumerate(map_names):  # M class names, once per class list (not per cell)
        if name in index and not (enabled and name in never_seen):
            lut[j] = index[name]
        elif enabled:
            lut[j] = ood_column
            ood.append(name)
        else:  # OOD handling off: what a closed-set pipeline does, read it as a known class
            lut[j] = index[alias]
            aliased.append(name)
    return ClassMapping(lut, tuple(ood), tuple(aliased))


def fallback_layers(fallback_speed: float | None, unknown_value: float, layer_speeds: np.ndarray) -> np.ndarray:
    """[K] value of OOD cells per layer: the unknown value, or the fallback speed capped at each layer's
    commanded speed (a speed map never promises more than was commanded)."""
    if fallback_speed is None:
        return np.full(layer_speeds.shape, unknown_value, np.float32)
    return np.minimum(float(fallback_speed), layer_speeds).astype(np.float32)
