"""Table model families and the baselines of `bushwhack model eval`: PMFs per (class, commanded-speed bin)
fitted from (event-weighted) counts, pure numpy.

- ``histogram``: per (class, commanded-speed bin) the Dirichlet-smoothed histogram of the realized-speed
  bins, p = (n_b + a) / (n + a·B) (a = `concentration`, 0.5 = Jeffreys); piecewise constant in the
  commanded speed. This is also the first baseline.
- ``gaussian`` (baseline only): per (class, commanded-speed bin) a normal N(μ, σ²) of the weighted
  samples' mean and variance (σ ≥ `min_std`), integrated over the speed bins, the tails below 0 and
  above s_max folded into the end bins (where the data's speeds are clamped too). A cell with fewer than
  two samples' weight uses its class's pooled moments.
- ``kernel``: counts of the ratio r = realized / max(commanded, one speed bin) (M bins over
  [0, ratio_max]; a terrain
  that slows the vehicle to 70 % does so at every command, and stuck is r ≈ 0 at any command) on finer
  commanded-speed knots, smoothed across commanded speed with a Gaussian
  kernel of bandwidth h (m/s), n'_kb = Σ_j exp(−½((x_k − x_j)/h)²)·n_jb, then shrunk toward the class's
  pooled PMF q with a pseudo-count a, over a floor of f pseudo-counts per bin (so a bin never seen keeps a finite
  NLL): p_k = (n'_k + a·q + f) / (Σ_b n'_kb + a + f·B); the PMF between knots is the
  linear interpolation of its neighbours, and the ratio PMF becomes a speed PMF at the commanded speed
  (stack/speedmap/model.py TableNet). h, a and f are chosen per class by the held-out NLL. The result
  changes smoothly with the commanded speed, and a stall seen at one commanded speed spreads over h
  instead of making one layer "stuck" and its neighbour not.
"""

from __future__ import annotations

import math

import numpy as np


def commanded_edges(s_max: float, num_bins: int) -> np.ndarray:
    """Equal commanded-speed bins over [0, s_max] (edges [Kc+1])."""
    return np.linspace(0.0, s_max, num_bins + 1)


def bin_of(values: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Bin index of each value in equal bins `edges` (clamped to the end bins)."""
    edges = np.asarray(edges, np.float64)
    b = len(edges) - 1
    return np.clip(np.floor((np.asarray(values, np.float64) - edges[0]) / (edges[-1] - edges[0]) * b), 0, b - 1).astype(
        np.int64
    )


def speed_counts(
    commanded: np.ndarray,
    class_index: np.ndarray,
    realized: np.ndarray,
    weight: np.ndarray,
    num_classes: int,
    cmd_edges: np.ndarray,
    edges: np.ndarray,
) -> np.ndarray:
    """Weighted counts [C, Kc, B] of realized-speed bins per (class, commanded-speed bin)."""
    kc, b = len(cmd_edges) - 1, len(edges) - 1
    flat = (np.asarray(class_index, np.int64) * kc + bin_of(commanded, cmd_edges)) * b + bin_of(realized, edges)
    return np.bincount(flat, weights=np.asarray(weight, np.float64), minlength=num_classes * kc * b).reshape(
        num_classes, kc, b
    )


def ratio_counts(
    commanded: np.ndarray,
    class_index: np.ndarray,
    realized: np.ndarray,
    weight: np.ndarray,
    num_classes: int,
    cmd_edges: np.ndarray,
    num_ratio_bins: int,
    ratio_max: float,
    speed_bin_width: float,
) -> np.ndarray:
    """Weighted counts [C, Kc, M] of realized / scale ratio bins on [0, ratio_max] (clamped to the ends;
    a realized speed above s_max counts as s_max, as the speed bins do); the scale is the commanded speed,
    at least `speed_bin_width` (as TableNet reads the table)."""
    kc = len(cmd_edges) - 1
    scale = np.maximum(np.asarray(commanded, np.float64), speed_bin_width)
    real = np.clip(np.asarray(realized, np.float64), 0.0, cmd_edges[-1])
    ratio_edges = np.linspace(0.0, ratio_max, num_ratio_bins + 1)
    m = bin_of(real / scale, ratio_edges)
    flat = (np.asarray(class_index, np.int64) * kc + bin_of(commanded, cmd_edges)) * num_ratio_bins + m
    return np.bincount(
        flat, weights=np.asarray(weight, np.float64), minlength=num_classes * kc * num_ratio_bins
    ).reshape(num_classes, kc, num_ratio_bins)


def speed_moments(
    commanded: np.ndarray,
    class_index: np.ndarray,
    realized: np.ndarray,
    weight: np.ndarray,
    num_classes: int,
    cmd_edges: np.ndarray,
    s_max: float,
) -> np.ndarray:
    """Weighted (n, Σs, Σs²) [C, Kc, 3] of the realized speeds (clamped to [0, s_max]) per cell."""
    kc = len(cmd_edges) - 1
    cell = np.asarray(class_index, np.int64) * kc + bin_of(commanded, cmd_edges)
    s = np.clip(np.asarray(realized, np.float64), 0.0, s_max)
    w = np.asarray(weight, np.float64)
    out = [np.bincount(cell, weights=w * s**p, minlength=num_classes * kc) for p in (0, 1, 2)]
    return np.stack(out, axis=-1).reshape(num_classes, kc, 3)


def histogram_table(counts: np.ndarray, concentration: float = 0.5) -> np.ndarray:
    """Dirichlet-smoothed PMFs [C, Kc, B] from counts [C, Kc, B]."""
    counts = np.asarray(counts, np.float64)
    return (counts + concentration) / (counts.sum(-1, keepdims=True) + concentration * counts.shape[-1])


def _normal_cdf(x: np.ndarray) -> np.ndarray:
    erf = np.vectorize(math.erf, otypes=[np.float64])
    return 0.5 * (1.0 + erf(x / math.sqrt(2.0)))


def gaussian_table(moments: np.ndarray, edges: np.ndarray, min_std: float = 0.05) -> np.ndarray:
    """Discretised normal PMFs [C, Kc, B] from moments [C, Kc, 3] (see the module docstring)."""
    m = np.asarray(moments, np.float64)
    pooled = m.sum(axis=1, keepdims=True)  # [C, 1, 3]
    pooled = np.where(pooled[..., :1] >= 2.0, pooled, m.sum(axis=(0, 1), keepdims=True))
    m = np.where(m[..., :1] >= 2.0, m, np.broadcast_to(pooled, m.shape))
    n = np.maximum(m[..., 0], 1e-12)
    mu = m[..., 1] / n
    std = np.sqrt(np.maximum(m[..., 2] / n - mu**2, 0.0))
    std = np.maximum(std, min_std)
    inner = np.asarray(edges, np.float64)[1:-1]  # [B−1]
    cdf = _normal_cdf((inner[None, None, :] - mu[..., None]) / std[..., None])  # [C, Kc, B−1]
    cdf = np.concatenate([np.zeros(cdf.shape[:-1] + (1,)), cdf, np.ones(cdf.shape[:-1] + (1,))], axis=-1)
    pmf = np.maximum(np.diff(cdf, axis=-1), 1e-9)
    return pmf / pmf.sum(-1, keepdims=True)


def kernel_table(
    counts: np.ndarray,
    knot_speeds: np.ndarray,
    bandwidth: np.ndarray | float,
    concentration: np.ndarray | float,
    floor: np.ndarray | float = 0.5,
) -> np.ndarray:
    """Kernel-smoothed PMFs [C, Kc, B] from counts [C, Kc, B] on knots at `knot_speeds` [Kc] (m/s), with a
    bandwidth (m/s), pseudo-count and per-bin floor per class (scalars or [C])."""
    counts = np.asarray(counts, np.float64)
    c = counts.shape[0]
    h = np.broadcast_to(np.asarray(bandwidth, np.float64), (c,))
    a = np.broadcast_to(np.asarray(concentration, np.float64), (c,))
    x = np.asarray(knot_speeds, np.float64)
    d = (x[:, None] - x[None, :])[None] / np.maximum(h, 1e-9)[:, None, None]  # [C, Kc, Kc]
    kernel = np.exp(-0.5 * d**2)
    smoothed = np.einsum("ckj,cjb->ckb", kernel, counts)
    pooled = counts.sum(axis=1) + 0.5  # [C, B]: the class's PMF (Jeffreys-smoothed) as the prior mean
    pooled /= pooled.sum(-1, keepdims=True)
    f = np.broadcast_to(np.asarray(floor, np.float64), (c,))
    prior = a[:, None, None] * pooled[:, None, :] + f[:, None, None]
    return (smoothed + prior) / (smoothed.sum(-1, keepdims=True) + prior.sum(-1, keepdims=True))


def pool_stall_share(
    table: np.ndarray, counts: np.ndarray, knot_speeds: np.ndarray, stuck_bins: int, bandwidth: np.ndarray | float
) -> np.ndarray:
    """[C, Kc, B]: `table` with its share of mass in the first `stuck_bins` bins (stuck) replaced by the
    Nadaraya–Watson estimate π_k = (Σ_j K(k, j)·S_j + π̄) / (Σ_j K(k, j)·N_j + 1) over a wider bandwidth
    (S_j stuck counts, N_j all counts at knot j, π̄ the class's pooled stuck share, one pseudo-count), the
    shapes inside the stuck and the moving bins kept. Stalls are rare events: their rate is pooled over
    more commanded speed than the moving speeds' shape. A bandwidth of 0 leaves the class as it is."""
    table = np.asarray(table, np.float64).copy()
    counts = np.asarray(counts, np.float64)
    c = counts.shape[0]
    h = np.broadcast_to(np.asarray(bandwidth, np.float64), (c,))
    x = np.asarray(knot_speeds, np.float64)
    d = (x[:, None] - x[None, :])[None] / np.maximum(h, 1e-9)[:, None, None]
    kernel = np.exp(-0.5 * d**2)  # [C, Kc, Kc]
    stuck, total = counts[..., :stuck_bins].sum(-1), counts.sum(-1)  # [C, Kc]
    pooled = (stuck.sum(1) + 0.5) / (total.sum(1) + 1.0)  # [C]
    share = (np.einsum("ckj,cj->ck", kernel, stuck) + pooled[:, None]) / (np.einsum("ckj,cj->ck", kernel, total) + 1.0)
    low, high = table[..., :stuck_bins], table[..., stuck_bins:]
    low = low / np.maximum(low.sum(-1, keepdims=True), 1e-300) * share[..., None]
    high = high / np.maximum(high.sum(-1, keepdims=True), 1e-300) * (1.0 - share[..., None])
    out = np.concatenate([low, high], axis=-1)
    return np.where((h > 0)[:, None, None], out, table)


def knot_centres(s_max: float, num_knots: int) -> np.ndarray:
    """Commanded speed (m/s) at the centre of each of `num_knots` equal bins over [0, s_max]."""
    return (np.arange(num_knots) + 0.5) / num_knots * s_max


def select_per_class(nll: np.ndarray) -> np.ndarray:
    """For held-out NLLs [G, C] (one row per grid point), the index of the best grid point per class."""
    nll = np.where(np.isfinite(nll), nll, np.inf)
    return np.argmin(nll, axis=0)
