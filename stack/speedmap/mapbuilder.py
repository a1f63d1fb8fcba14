"""Semantic grid → K×H×W×B speed distribution map → K×H×W risk-adjusted speed map (pure core).

Layer k (0-based here) covers commanded speeds [k/K, (k+1)/K]·s_max and uses the centre
(k + 0.5)/K·s_max as the network's commanded-speed input. Unknown cells hold ``unknown_value``
(negative by default: unknown, read as 0 m/s by the planner) and an all-zero PMF.

Fast paths (what the speed-map node calls):
- labels [H, W]: the network runs once on the K×C (layer, class) pairs; the risk of that K×C table
  is cached, and the map is one numpy gather. Recomputed only when the model, K, α or β changes.
- class probabilities [C, H, W]: the exact mixture Σ_c P(c)·p(s | s_cmd, c) as one matmul of the
  cached K×C×B table with the probabilities, then the exact CVaR per cell (CVaR is not linear in
  the PMF, so it cannot be mixed from the per-class table), vectorised over K×H×W×B.
The naive paths run the network on every cell and layer; they are the reference for tests and bench.

Out-of-distribution terrain (stack/speedmap/ood.py) on the label path: the tables have two extra
columns, C = unknown and C + 1 = a class the model never saw (``OOD_COLUMN``), and the (layer, class)
entries without training support hold the fallback value too. A semantic map with its own class list
reaches the tables through a label → column lookup (``class_lut``), still one gather per map.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch

from stack.speedmap import risk
from stack.speedmap.model import SpeedModel, layer_speeds
from stack.speedmap.ood import OOD_CLASS, OOD_SUPPORT

log = logging.getLogger(__name__)

DEFAULT_UNKNOWN_VALUE = -1.0


@dataclass
class SpeedMapResult:
    """Output of one map build."""

    risk_map: np.ndarray  # [K, H, W] float32; unknown cells = unknown_value
    unknown: np.ndarray  # [H, W] bool
    distribution: np.ndarray | None = None  # [K, H, W, B] float32; unknown cells all zero
    invalid_count: int = 0  # cells marked unknown because their input was bad
    ood: np.ndarray | None = None  # [H, W] uint8 (ood.OOD_*), label path only
    hazard: np.ndarray | None = None  # [K, H, W] float32 stalls per metre (model's λ); unknown −1


@dataclass
class TableMap:
    """A label map as a lookup: cell (r, c) is column index[r, c] of the K×N tables (what a speed map from
    labels is, before it is gathered; stack.msgs.layers.speed_map_from_table encodes it without gathering)."""

    index: np.ndarray  # [H, W] int column
    speeds: np.ndarray  # [K, N] float32 risk-adjusted speed per column
    ood_codes: np.ndarray  # [N] uint8
    hazard: np.ndarray | None = None  # [K, N] float32 stalls per metre

    def risk_map(self) -> np.ndarray:
        """[K, H, W], as SpeedMapResult.risk_map."""
        return self.speeds[:, self.index]


class SpeedMapBuilder:
    """The speed-map service core: model + risk setting + unknown policy → maps from semantic grids."""

    def __init__(
        self,
        model: SpeedModel,
        alpha: float = 0.1,
        beta: float = 0.5,
        num_layers: int = 10,
        unknown_value: float = DEFAULT_UNKNOWN_VALUE,
    ):
        if num_layers < 1:
            raise ValueError(f"num_layers must be >= 1, got {num_layers}")
        self.alpha = risk.check_alpha(alpha)
        self.beta = risk.check_beta(beta)
        self.num_layers = int(num_layers)
        self.unknown_value = float(unknown_value)
        self._model = model
        self._low_support: np.ndarray | None = None  # [K, C] bool: (layer, class) pairs to fall back
        self._fallback: np.ndarray | None = None  # [K] value of OOD entries; None = unknown_value
        self._adapted: np.ndarray | None = None  # [K, C+1, B] online posterior PMFs (adaptation.py)
        self._invalidate_table()

    # -- settings -------------------------------------------------------------------------------
    @property
    def model(self) -> SpeedModel:
        return self._model

    @property
    def class_names(self) -> tuple[str, ...]:
        return self._model.class_names

    @property
    def edges(self) -> np.ndarray:
        return self._model.edges

    @property
    def commanded_speeds(self) -> np.ndarray:
        """[K] commanded speed of each layer (m/s)."""
        return layer_speeds(self.num_layers, self._model.s_max)

    def set_risk(self, alpha: float, beta: float) -> None:
        """Change α and β (checked first; on error the old setting stays)."""
        a, b = risk.check_alpha(alpha), risk.check_beta(beta)
        if (a, b) != (self.alpha, self.beta):
            self.alpha, self.beta = a, b
            self._risk_table: np.ndarray | None = None  # [K, C+2] (see _invalidate_table)

    def set_unknown_value(self, value: float) -> None:
        self.unknown_value = float(value)
        self._risk_table = None

    @property
    def ood_column(self) -> int:
        """Table column of classes the model never saw (C + 1; column C is unknown)."""
        return self._model.num_classes + 1

    @property
    def low_support(self) -> np.ndarray | None:
        return self._low_support

    def set_ood(self, low_support: np.ndarray | None, fallback: np.ndarray | None) -> None:
        """OOD policy: [K, C] pairs without training support (None = none) and the [K] value of OOD
        entries (None = the unknown value)."""
        k, c = self.num_layers, self._model.num_classes
        if low_support is not None:
            low_support = np.asarray(low_support, bool)
            if low_support.shape != (k, c):
                raise ValueError(f"low_support must be [K={k}, C={c}], got {low_support.shape}")
        if fallback is not None:
            fallback = np.asarray(fallback, np.float32)
            if fallback.shape != (k,):
                raise ValueError(f"fallback must be [K={k}], got {fallback.shape}")
        self._low_support, self._fallback = low_support, fallback
        self._risk_table = None

    def fallback_values(self) -> np.ndarray:
        """[K] value of OOD entries."""
        if self._fallback is None:
            return np.full(self.num_layers, self.unknown_value, np.float32)
        return self._fallback

    def set_model(self, model: SpeedModel) -> None:
        """Swap in an already loaded model (the OOD policy is reset: set_ood it for the new model)."""
        self._model = model
        self._low_support = None
        self._adapted = None
        self._invalidate_table()

    def set_adapted_pmfs(self, table: np.ndarray | None) -> None:
        """Use online posterior PMFs [K, C+1, B] instead of the network's (column C: classes the model never
        saw, instead of the OOD fallback value); None goes back to the network."""
        if table is not None:
            table = np.asarray(table, np.float32)
            k, c, b = self.num_layers, self._model.num_classes, self._model.num_bins
            if table.shape != (k, c + 1, b):
                raise ValueError(f"adapted PMFs must be [K={k}, C+1={c + 1}, B={b}], got {table.shape}")
        self._adapted = table
        self._invalidate_table()

    def model_pmf_table(self) -> np.ndarray:
        """[K, C, B] the network's per-class PMFs (the adaptation's prior), whatever is adapted."""
        return self._model.pmf_table(self.commanded_speeds)

    def load_model(self, path: str | Path, expected_class_names: list[str] | None = None) -> SpeedModel:
        """Load and check a model file, then swap it in; on ModelFileError the old model stays."""
        model = SpeedModel.load(path, expected_class_names=expected_class_names)
        self.set_model(model)
        return model

    def _invalidate_table(self) -> None:
        self._pmf_table: np.ndarray | None = None  # [K, C, B]
        self._pmf_table_ext: np.ndarray | None = None  # [K, C+2, B], columns C, C+1 = unknown, OOD (zeros)
        self._risk_table = None  # [K, C+2], columns C, C+1 = unknown, OOD value
        self._mix_tables: tuple[np.ndarray, np.ndarray] | None = None
        self._hazard_table: np.ndarray | None = None  # [K, C+2]; columns C, C+1 = unknown (−1), OOD

    # -- cached tables --------------------------------------------------------------------------
    def pmf_table(self) -> np.ndarray:
        """[K, C, B] per-class PMF of each layer (network on the K×C distinct pairs; cached)."""
        if self._pmf_table is None:
            if self._adapted is not None:
                table, unseen = self._adapted[:, :-1], self._adapted[:, -1:]
            else:
                table = self._model.pmf_table(self.commanded_speeds)
                unseen = np.zeros((table.shape[0], 1, table.shape[2]), np.float32)
            self._pmf_table = table
            k, _, b = table.shape
            self._pmf_table_ext = np.concatenate([table, np.zeros((k, 1, b), np.float32), unseen], axis=1)
        return self._pmf_table

    def risk_table(self) -> np.ndarray:
        """[K, C+2] risk-adjusted speed per (layer, class); column C the unknown value, C+1 and the
        unsupported (layer, class) pairs the OOD fallback (cached)."""
        if self._risk_table is None:
            table = risk.risk_adjusted(self.pmf_table(), self.edges, self.alpha, self.beta).astype(np.float32)
            fallback = self.fallback_values()
            if self._adapted is not None:  # unseen classes: the posterior of their conservative prior
                unseen = risk.risk_adjusted(self._adapted[:, -1], self.edges, self.alpha, self.beta)
                fallback = unseen.astype(np.float32)
            elif self._low_support is not None:
                table = np.where(self._low_support, fallback[:, None], table)
            unknown = np.full((self.num_layers, 1), self.unknown_value, np.float32)
            self._risk_table = np.concatenate([table, unknown, fallback[:, None]], axis=1)
        return self._risk_table

    def hazard_table(self) -> np.ndarray | None:
        """[K, C+2] stall hazard per (layer, class) in stalls per metre, None if the model has none. Column
        C (unknown) is −1 (the planner's unknown value applies); C+1, a class the model never saw, takes the
        highest hazard of a known class at that layer (finite and conservative)."""
        if self._hazard_table is None:
            table = self._model.hazard_table(self.commanded_speeds)
            if table is None:
                return None
            unknown = np.full((self.num_layers, 1), -1.0)
            self._hazard_table = np.concatenate([table, unknown, table.max(axis=1, keepdims=True)], axis=1).astype(
                np.float32
            )
        return self._hazard_table

    def ood_codes(self) -> np.ndarray:
        """[C+2] uint8 OOD mark per table column (ood.OOD_NONE / OOD_SUPPORT / OOD_CLASS)."""
        c = self._model.num_classes
        codes = np.zeros(c + 2, np.uint8)
        if self._low_support is not None:
            codes[:c][self._low_support.any(axis=0)] = OOD_SUPPORT
        codes[c + 1] = OOD_CLASS
        return codes

    # -- fast paths -----------------------------------------------------------------------------
    def _label_index(self, labels: np.ndarray, class_lut: np.ndarray | None = None) -> tuple[np.ndarray, int]:
        """Labels → column of the extended tables (C = unknown, C+1 = OOD), and the count of
        out-of-range labels. ``class_lut[M]`` maps a map's own labels 0..M−1 to columns (default:
        labels are model class indices)."""
        labels = np.asarray(labels)
        if labels.ndim != 2 or not np.issubdtype(labels.dtype, np.integer):
            raise ValueError(f"labels must be an integer [H, W] array, got {labels.dtype} {labels.shape}")
        c = self._model.num_classes
        m = c if class_lut is None else len(class_lut)
        too_high = labels >= m
        invalid = int(np.count_nonzero(too_high))
        if invalid:
            log.warning("%d cells have labels >= %d (the map has %d classes); marked unknown", invalid, m, m)
        out = (labels < 0) | too_high
        if class_lut is None:
            return np.where(out, c, labels), invalid
        lut = np.append(np.asarray(class_lut, np.int64), c)  # label M (out of range) → unknown
        return lut[np.where(out, m, labels)], invalid

    def build_from_labels(
        self, labels: np.ndarray, with_distribution: bool = False, class_lut: np.ndarray | None = None
    ) -> SpeedMapResult:
        """Risk-adjusted map [K, H, W] from a label grid [H, W] (negative = unknown): one gather.
        ``class_lut``: see _label_index (a map with its own class list, OOD classes → ood_column)."""
        index, invalid = self._label_index(labels, class_lut)
        table = self.risk_table()
        risk_map = table[:, index]  # [K, H, W]
        distribution = cast(np.ndarray, self._pmf_table_ext)[:, index] if with_distribution else None  # [K, H, W, B]
        hazard = self.hazard_table()
        return SpeedMapResult(
            risk_map,
            index == self._model.num_classes,
            distribution,
            invalid,
            self.ood_codes()[index],
            None if hazard is None else hazard[:, index],
        )

    def build_table_map(
        self, labels: np.ndarray, class_lut: np.ndarray | None = None, blocked: np.ndarray | None = None
    ) -> TableMap:
        """build_from_labels as a lookup table and a column per cell; `blocked` [H, W] cells (remembered
        stalls) read 0 m/s at every speed, keeping their class's hazard and OOD mark."""
        index, _ = self._label_index(labels, class_lut)
        speeds, codes, hazard = self.risk_table(), self.ood_codes(), self.hazard_table()
        if blocked is not None and blocked.any():  # a blocked twin of every column, after the originals
            n = speeds.shape[1]
            index = np.where(blocked, index + n, index)
            speeds = np.concatenate([speeds, np.zeros_like(speeds)], axis=1)
            codes = np.concatenate([codes, codes])
            hazard = None if hazard is None else np.concatenate([hazard, hazard], axis=1)
        return TableMap(index, speeds, codes, hazard)

    def _check_probs(self, probs: np.ndarray, unknown_mask: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, int]:
        """(probabilities [C, H, W] normalised per cell, unknown [H, W], count of invalid cells)."""
        probs = np.asarray(probs, dtype=np.float32)
        c = self._model.num_classes
        if probs.ndim != 3 or probs.shape[0] != c:
            raise ValueError(f"class probabilities must be [C={c}, H, W], got {probs.shape}")
        _, h, w = probs.shape
        unknown = np.zeros((h, w), bool) if unknown_mask is None else np.asarray(unknown_mask, bool).copy()
        if unknown.shape != (h, w):
            raise ValueError(f"unknown mask must be [H={h}, W={w}], got {unknown.shape}")
        total = probs.sum(axis=0)
        bad = ~np.isfinite(total) | (probs < 0).any(axis=0)
        empty = ~bad & (total <= 1e-6)
        invalid_cells = bad & ~unknown
        invalid = int(np.count_nonzero(invalid_cells))
        if invalid:
            log.warning("%d cells have NaN, infinite or negative class probabilities; marked unknown", invalid)
        unknown |= bad | empty
        # Renormalise so every known cell's mixture is a PMF (a grid may leave out a remainder).
        scale = np.where(unknown, 0.0, 1.0 / np.where(unknown, 1.0, total)).astype(np.float32)
        return np.nan_to_num(probs, nan=0.0, posinf=0.0, neginf=0.0) * scale, unknown, invalid

    def distribution_from_probs(
        self, probs: np.ndarray, unknown_mask: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, int]:
        """Mixture distribution map [K, H, W, B] (unknown cells zero), unknown [H, W], invalid count."""
        probs, unknown, invalid = self._check_probs(probs, unknown_mask)
        return self._mix(probs), unknown, invalid

    def _mix(self, probs: np.ndarray) -> np.ndarray:
        """[K, H, W, B] = Σ_c P(c) · table[k, c, :] for checked probabilities [C, H, W]."""
        c, h, w = probs.shape
        flat = probs.reshape(c, h * w).T  # [H·W, C]
        mixture = np.matmul(flat[None], self.pmf_table())  # [K, H·W, B]
        return mixture.reshape(self.num_layers, h, w, -1)

    def _cumulative_tables(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-class tables that mix linearly: [K, 3, B, C] (PMF, CDF at each bin's upper edge, partial
        mean Σ_{j<=i} p_j·centre_j) and the per-class mean [K, C]. Cached with the PMF table."""
        if self._mix_tables is None:
            table = np.moveaxis(self.pmf_table().astype(np.float64), 1, 2)  # [K, B, C]
            centres = risk.bin_centres(self.edges)[None, :, None]
            partial_mean = np.cumsum(table * centres, axis=1)
            stacked = np.stack([table, np.cumsum(table, axis=1), partial_mean], axis=1)
            self._mix_tables = (stacked.astype(np.float32), partial_mean[:, -1, :].astype(np.float32))
        return self._mix_tables

    def _mixture_risk(self, flat_probs: np.ndarray) -> np.ndarray:
        """Exact β·CVaR_α + (1 − β)·mean of the class mixtures of H·W cells, [K, H·W].

        The PMF, the CDF and the partial means are linear in the mixture weights, so one matmul with
        the cached per-class tables gives them per cell and bin. CVaR then needs only the bin where
        the CDF crosses α: i* = #bins whose upper-edge CDF is ≤ α; below it the full bins contribute
        their partial mean M(i*−1), and the crossing bin contributes c·(lo + w·c/(2p)), c = α − F_lo.
        """
        tables, class_means = self._cumulative_tables()
        mean = class_means @ flat_probs  # [K, N], linear in P(c)
        if self.beta == 0:
            return mean
        alpha, num_bins = self.alpha, tables.shape[2]
        mixed = np.matmul(tables, flat_probs)  # [K, 3, B, N]
        crossing = np.count_nonzero(mixed[:, 1] <= alpha, axis=1)  # [K, N] = i*
        beyond = crossing >= num_bins  # α ≥ total mass (α = 1)
        index = np.minimum(crossing, num_bins - 1)
        at = np.take_along_axis(mixed, index[:, None, None, :], axis=2)[:, :, 0]  # [K, 3, N]
        p, cdf_hi, partial_hi = at[:, 0], at[:, 1], at[:, 2]
        lo, widths = self.edges[:-1].astype(np.float32), np.diff(self.edges).astype(np.float32)
        centres = lo + widths / 2
        below = partial_hi - p * centres[index]  # M before the crossing bin
        covered = np.minimum(np.maximum(alpha - (cdf_hi - p), 0), p)
        crossing_part = covered * (lo[index] + widths[index] * 0.5 * covered / np.maximum(p, 1e-30))
        cvar = np.where(beyond, mean, (below + crossing_part) / alpha)
        return self.beta * cvar + (1 - self.beta) * mean

    def build_from_probs(
        self, probs: np.ndarray, unknown_mask: np.ndarray | None = None, with_distribution: bool = False
    ) -> SpeedMapResult:
        """Risk-adjusted map [K, H, W] of the exact class mixture; unknown / invalid cells marked."""
        probs, unknown, invalid = self._check_probs(probs, unknown_mask)
        c, h, w = probs.shape
        risk_map = self._mixture_risk(probs.reshape(c, h * w)).reshape(self.num_layers, h, w)
        risk_map = risk_map.astype(np.float32, copy=False)
        risk_map[:, unknown] = self.unknown_value
        distribution = self._mix(probs) if with_distribution else None
        return SpeedMapResult(risk_map, unknown, distribution, invalid)

    def build_mixture_map(
        self, probs: np.ndarray, unknown_mask: np.ndarray | None = None, blocked: np.ndarray | None = None
    ) -> SpeedMapResult:
        """build_from_probs for the speed-map module: the exact mixture's risk [K, H, W] (blocked cells 0 m/s,
        unknown cells the unknown value) and the expected stall hazard Σ_c P(c)·λ(k, c) [K, H, W] (unknown
        −1) when the model has one; hazards mix linearly, the expected stalls per metre of the cell. Only
        the known cells are evaluated (a partly seen map is mostly unknown)."""
        checked, unknown, invalid = self._check_probs(probs, unknown_mask)
        c, h, w = checked.shape
        known = np.flatnonzero(~unknown.reshape(-1))
        cells = checked.reshape(c, h * w)[:, known]  # [C, N known]
        speeds = np.full((self.num_layers, h * w), self.unknown_value, dtype=np.float32)
        speeds[:, known] = self._mixture_risk(cells)
        if blocked is not None:
            speeds[:, np.asarray(blocked, bool).reshape(-1) & ~unknown.reshape(-1)] = 0.0
        table = self.hazard_table()
        hazard = None
        if table is not None:
            hazard = np.full((self.num_layers, h * w), -1.0, dtype=np.float32)
            hazard[:, known] = table[:, :c].astype(np.float32) @ cells
            hazard = hazard.reshape(-1, h, w)
        return SpeedMapResult(speeds.reshape(-1, h, w), unknown, None, invalid, None, hazard)

    # -- naive reference paths ------------------------------------------------------------------
    def _naive(
        self, class_probs: np.ndarray, unknown: np.ndarray, invalid: int, with_distribution: bool
    ) -> SpeedMapResult:
        """Network on every (layer, cell) with features [K·H·W, C+1], then mean and CVaR per cell."""
        c, h, w = class_probs.shape
        k = self.num_layers
        cells = torch.from_numpy(np.ascontiguousarray(class_probs.reshape(c, h * w).T))  # [H·W, C]
        probs = cells.repeat(k, 1)  # [K·H·W, C]
        cmd = torch.from_numpy(self.commanded_speeds.astype(np.float32)).repeat_interleave(h * w)
        with torch.no_grad():
            pmf = torch.softmax(self._model.logits(probs, cmd), dim=-1)  # [K·H·W, B]
        edges = torch.from_numpy(self.edges.astype(np.float32))
        mean = risk.mean(pmf, edges)
        risk_speed = risk.cvar(pmf, edges, self.alpha)
        values = (self.beta * risk_speed + (1 - self.beta) * mean).reshape(k, h, w).numpy()
        pmf_cells = pmf.reshape(k, h, w, -1).numpy()
        values[:, unknown] = self.unknown_value
        pmf_cells[:, unknown] = 0.0
        return SpeedMapResult(values.astype(np.float32), unknown, pmf_cells if with_distribution else None, invalid)

    def naive_from_labels(self, labels: np.ndarray, with_distribution: bool = False) -> SpeedMapResult:
        """Reference: one-hot every cell and evaluate the network on all K×H×W inputs."""
        index, invalid = self._label_index(labels)
        c = self._model.num_classes
        one_hot = np.eye(c + 1, dtype=np.float32)[index][..., :c]  # unknown → all zeros
        return self._naive(np.moveaxis(one_hot, -1, 0), index == c, invalid, with_distribution)

    def naive_from_probs(
        self, probs: np.ndarray, unknown_mask: np.ndarray | None = None, with_distribution: bool = False
    ) -> SpeedMapResult:
        """Reference: class probabilities of every cell straight into the network (K×H×W inputs).

        Note: this feeds the probabilities as the network input (what a naive pipeline does); it equals
        the exact mixture only for one-hot cells. ``naive_mixture_from_probs`` is the exact reference.
        """
        probs, unknown, invalid = self._check_probs(probs, unknown_mask)
        return self._naive(probs, unknown, invalid, with_distribution)

    def naive_mixture_from_probs(
        self, probs: np.ndarray, unknown_mask: np.ndarray | None = None, with_distribution: bool = False
    ) -> SpeedMapResult:
        """Reference for the mixture: network on every (layer, cell, class), mix, then mean and CVaR."""
        probs, unknown, invalid = self._check_probs(probs, unknown_mask)
        c, h, w = probs.shape
        k = self.num_layers
        one_hot = torch.eye(c).repeat(k * h * w, 1)  # [K·H·W·C, C]
        cmd = torch.from_numpy(self.commanded_speeds.astype(np.float32)).repeat_interleave(h * w * c)
        with torch.no_grad():
            per_class = torch.softmax(self._model.logits(one_hot, cmd), dim=-1).reshape(k, h, w, c, -1)
        weights = torch.from_numpy(np.moveaxis(probs, 0, -1).copy())  # [H, W, C]
        pmf = (per_class * weights[None, ..., None]).sum(dim=3)  # [K, H, W, B]
        edges = torch.from_numpy(self.edges.astype(np.float32))
        values = (self.beta * risk.cvar(pmf, edges, self.alpha) + (1 - self.beta) * risk.mean(pmf, edges)).numpy()
        pmf_np = pmf.numpy()
        values[:, unknown] = self.unknown_value
        pmf_np[:, unknown] = 0.0
        return SpeedMapResult(values.astype(np.float32), unknown, pmf_np if with_distribution else None, invalid)

    # -- per-cell continuous features ----------------------------------------------------------
    def build_from_features(
        self, features: np.ndarray, unknown_mask: np.ndarray | None = None, batch_cells: int = 16384
    ) -> SpeedMapResult:
        """General path: per-cell input vectors [C, H, W] (e.g. soft scores) through the network in
        batches of cells, all K layers per batch; then the risk per cell."""
        feats = np.asarray(features, dtype=np.float32)
        c, h, w = feats.shape
        if c != self._model.num_classes:
            raise ValueError(f"features must be [C={self._model.num_classes}, H, W], got {feats.shape}")
        unknown = np.zeros((h, w), bool) if unknown_mask is None else np.asarray(unknown_mask, bool).copy()
        bad = ~np.isfinite(feats).all(axis=0) & ~unknown
        invalid = int(np.count_nonzero(bad))
        if invalid:
            log.warning("%d cells have non-finite features; marked unknown", invalid)
        unknown |= bad
        cells = np.nan_to_num(feats.reshape(c, h * w).T)
        k, b = self.num_layers, self._model.num_bins
        cmd = self.commanded_speeds.astype(np.float32)
        pmf = np.empty((k, h * w, b), np.float32)
        for start in range(0, h * w, batch_cells):  # batches of cells (not a loop over cells)
            block = cells[start : start + batch_cells]
            n = block.shape[0]
            pmf[:, start : start + n] = self._model.pmf(np.tile(block, (k, 1)), np.repeat(cmd, n)).reshape(k, n, b)
        pmf = pmf.reshape(k, h, w, b)
        values = risk.risk_adjusted(pmf, self.edges, self.alpha, self.beta).astype(np.float32)
        values[:, unknown] = self.unknown_value
        pmf[:, unknown] = 0.0
        return SpeedMapResult(values, unknown, pmf, invalid)

    def describe(self) -> dict[str, Any]:
        """Current settings (for status/parameter listings)."""
        return {
            "alpha": self.alpha,
            "beta": self.beta,
            "num_layers": self.num_layers,
            "unknown_value": self.unknown_value,
            "class_names": list(self.class_names),
            "s_max": self._model.s_max,
            "num_bins": self._model.num_bins,
        }
