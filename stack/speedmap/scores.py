"""Scores of binned speed forecasts against realized speeds: NLL, CRPS, PIT, reliability, empirical
mean and lower-tail CVaR (pure numpy, vectorised over samples).

A forecast is a PMF ``pmf[N, B]`` over equal bins ``edges[B+1]`` on [0, s_max], read as a piecewise-
uniform density (the paper's rectangular approximation, as in stack/speedmap/risk.py). Realized speeds
are clamped to [0, s_max] first (as training does).

- **NLL** (nats): −log p[b(y)] of the bin holding y — the training loss. (The density's NLL is this
  plus log(bin width), a constant for equal bins.)
- **CRPS** (m/s): ∫₀^{s_max} (F(x) − 1{x ≥ y})² dx with F piecewise linear. Per bin [x₀, x₀+w] with
  F(x₀) = a, F(x₀+w) = b, the part below y (length l = clip(y − x₀, 0, w), F from a to
  c = a + (b − a)·l/w) contributes l·(a² + ac + c²)/3 and the part above contributes
  (w − l)·((1−c)² + (1−c)(1−b) + (1−b)²)/3 — exact for the piecewise-linear F.
- **PIT**: the forecast is discrete (bins), so the PIT of a sample in bin b is uniform on
  [F_b, F_{b+1}] (Czado, Gneiting & Held 2009, non-randomised): the mean PIT CDF is
  F̄(u) = mean_i clip((u − F_{b_i}) / p_{b_i}, 0, 1). A calibrated forecast has F̄(u) = u; the
  Kolmogorov–Smirnov distance is sup_u |F̄(u) − u| (on a grid of 1001 u, error ≤ 0.001), the PIT
  histogram is F̄'s increments over 10 equal bins, and reliability at level τ is F̄(τ): the share of
  samples at or below the forecast's τ-quantile (τ for a calibrated forecast).
- **Empirical CVaR_α**: (1/α)∫₀^α Q(τ) dτ of the weighted empirical distribution — the weighted mean of
  the lowest α share of the samples, the boundary sample counted in part.
"""

from __future__ import annotations

import numpy as np

PIT_GRID = np.linspace(0.0, 1.0, 1001)
RELIABILITY_LEVELS = (0.05, 0.1, 0.25, 0.5, 0.75, 0.9, 0.95)


def bin_index(speed: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Bin of each speed in equal bins (clamped to the end bins)."""
    edges = np.asarray(edges, np.float64)
    b = len(edges) - 1
    x = (np.asarray(speed, np.float64) - edges[0]) / (edges[-1] - edges[0]) * b
    return np.clip(np.floor(x), 0, b - 1).astype(np.int64)


def nll(pmf: np.ndarray, speed: np.ndarray, edges: np.ndarray, floor: float = 1e-12) -> np.ndarray:
    """[N] −log p of the realized speed's bin (nats)."""
    p = np.asarray(pmf, np.float64)
    b = bin_index(speed, edges)
    return -np.log(np.maximum(p[np.arange(p.shape[0]), b], floor))


def _cdf_edges(pmf: np.ndarray) -> np.ndarray:
    """[N, B+1] the CDF at the bin edges (0 … 1)."""
    p = np.asarray(pmf, np.float64)
    p = p / p.sum(-1, keepdims=True)
    return np.concatenate([np.zeros(p.shape[:-1] + (1,)), np.cumsum(p, axis=-1)], axis=-1)


def crps(pmf: np.ndarray, speed: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """[N] CRPS (m/s) of the piecewise-uniform forecast (see the module docstring)."""
    edges = np.asarray(edges, np.float64)
    cdf = _cdf_edges(pmf)
    a, b = cdf[:, :-1], cdf[:, 1:]  # [N, B]
    lo, w = edges[:-1][None, :], np.diff(edges)[None, :]
    y = np.clip(np.asarray(speed, np.float64), edges[0], edges[-1])[:, None]
    below = np.clip(y - lo, 0.0, w)
    c = a + (b - a) * below / w
    part_below = below * (a * a + a * c + c * c) / 3.0
    ua, ub = 1.0 - c, 1.0 - b
    part_above = (w - below) * (ua * ua + ua * ub + ub * ub) / 3.0
    return (part_below + part_above).sum(-1)


def pit_cdf(
    pmf: np.ndarray,
    speed: np.ndarray,
    edges: np.ndarray,
    weight: np.ndarray | None = None,
    grid: np.ndarray = PIT_GRID,
    chunk: int = 4096,
) -> np.ndarray:
    """[G] the (weighted) mean PIT CDF F̄(u) on `grid` (see the module docstring); NaN without samples."""
    cdf = _cdf_edges(pmf)
    n = cdf.shape[0]
    w = np.ones(n) if weight is None else np.asarray(weight, np.float64)
    if n == 0 or w.sum() <= 0:
        return np.full(len(grid), np.nan)
    b = bin_index(speed, edges)
    lo = cdf[np.arange(n), b]
    p = cdf[np.arange(n), b + 1] - lo
    total = np.zeros(len(grid))
    for start in range(0, n, chunk):  # chunks of samples bound the [chunk, G] memory; vectorised within
        sl = slice(start, start + chunk)
        u = (grid[None, :] - lo[sl, None]) / np.maximum(p[sl, None], 1e-15)
        total += (np.clip(u, 0.0, 1.0) * w[sl, None]).sum(0)
    return total / w.sum()


def ks_distance(cdf: np.ndarray, grid: np.ndarray = PIT_GRID) -> float:
    """sup |F̄(u) − u| over the grid (NaN for a NaN CDF)."""
    return float(np.max(np.abs(cdf - grid))) if np.all(np.isfinite(cdf)) else float("nan")


def pit_histogram(cdf: np.ndarray, grid: np.ndarray = PIT_GRID, num_bins: int = 10) -> np.ndarray:
    """[num_bins] share of PIT mass per equal PIT bin (1/num_bins each when calibrated)."""
    at = np.interp(np.linspace(0.0, 1.0, num_bins + 1), grid, cdf)
    return np.diff(at)


def reliability(cdf: np.ndarray, levels: tuple[float, ...] = RELIABILITY_LEVELS, grid: np.ndarray = PIT_GRID):
    """[L] observed share of samples at or below the forecast τ-quantile, for each level τ."""
    return np.interp(np.asarray(levels), grid, cdf)


def group_mean(values: np.ndarray, group: np.ndarray, weight: np.ndarray, num_groups: int) -> np.ndarray:
    """[G] weighted mean of values per group (NaN for empty groups)."""
    total = np.bincount(group, weights=values * weight, minlength=num_groups)
    mass = np.bincount(group, weights=weight, minlength=num_groups)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(mass > 0, total / np.where(mass > 0, mass, 1.0), np.nan)


def group_cvar(values: np.ndarray, group: np.ndarray, weight: np.ndarray, num_groups: int, alpha: float):
    """[G] weighted empirical lower-tail CVaR_α per group (NaN for empty groups); vectorised over samples
    by one sort on (group, value) and cumulative weights within groups."""
    values = np.asarray(values, np.float64)
    weight = np.asarray(weight, np.float64)
    order = np.lexsort((values, group))
    v, g, w = values[order], group[order], weight[order]
    mass = np.bincount(g, weights=w, minlength=num_groups)  # [G]
    cum = np.cumsum(w)
    start = np.concatenate([[0.0], np.cumsum(mass)])[:-1]  # cumulative weight before each group
    before = cum - w - start[g]  # group weight below each sample
    share = np.clip(alpha * mass[g] - before, 0.0, w)  # the part of each sample inside the α tail
    tail = np.bincount(g, weights=share * v, minlength=num_groups)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(mass > 0, tail / (alpha * np.where(mass > 0, mass, 1.0)), np.nan)
