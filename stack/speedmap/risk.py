"""Risk metrics of binned speed distributions: mean, VaR, lower-tail CVaR, risk-adjusted speed.

A speed distribution is a PMF over B bins with edges ``edges[B+1]`` (speeds in m/s), read as a
piecewise-uniform density: mass ``pmf[..., i]`` spread evenly over ``[edges[i], edges[i+1]]`` (the
paper's rectangular approximation). CVaR is the LOWER tail (worst = slowest):

    CVaR_α = (1/α) ∫₀^α VaR_τ dτ

Closed form used here. With the CDF at the bin's lower edge ``F_i = Σ_{j<i} p_j``, the quantile inside
bin i is ``lo_i + w_i·(τ − F_i)/p_i`` for τ in [F_i, F_i + p_i]. Bin i contributes the probability
``c_i = clip(α − F_i, 0, p_i)`` below α, i.e. the fraction ``f_i = c_i / p_i`` of its mass, and the
integral of the quantile over that probability is

    ∫_{F_i}^{F_i + c_i} Q(τ) dτ = c_i · (lo_i + w_i · f_i / 2)

(the partly covered bin counts partly: its covered mass sits uniformly on [lo_i, lo_i + f_i·w_i]).
CVaR is the sum over bins divided by α. Everything is vectorised over any leading shape and works on
numpy arrays and torch tensors alike, returning the same kind (same dtype and device for torch).
"""

from __future__ import annotations

import math
import sys
from typing import Any, TypeVar, cast

import numpy as np

ArrayT = TypeVar("ArrayT")  # np.ndarray or torch.Tensor

__all__ = ["mean", "var", "cvar", "risk_adjusted", "check_alpha", "check_beta", "bin_centres"]


def check_alpha(alpha: float) -> float:
    """α as a float in (0, 1]; anything else (incl. NaN, bools, non-numbers) raises ValueError."""
    return _check_unit(alpha, "alpha", low_open=True)


def check_beta(beta: float) -> float:
    """β as a float in [0, 1]; anything else raises ValueError."""
    return _check_unit(beta, "beta", low_open=False)


def _check_unit(value: Any, name: str, low_open: bool) -> float:
    if isinstance(value, bool):
        raise ValueError(f"{name} must be a number, got {value!r}")
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    ok = (0.0 < x <= 1.0) if low_open else (0.0 <= x <= 1.0)
    if not ok or math.isnan(x):
        interval = "(0, 1]" if low_open else "[0, 1]"
        raise ValueError(f"{name} must be in {interval}, got {value!r}")
    return x


def _is_torch(x: Any) -> bool:
    torch = sys.modules.get("torch")
    return torch is not None and isinstance(x, torch.Tensor)


def _prepare(pmf: Any, edges: Any) -> tuple[Any, Any, Any, bool]:
    """(pmf as float array/tensor, lower edges, widths, is_torch), shapes checked."""
    p: Any
    e: Any
    if _is_torch(pmf):
        import torch

        p = pmf if pmf.is_floating_point() else pmf.to(torch.float64)
        e = torch.as_tensor(edges, dtype=p.dtype, device=p.device)
        is_torch = True
    else:
        p = np.asarray(pmf)
        if not np.issubdtype(p.dtype, np.floating):
            p = p.astype(np.float64)
        e = np.asarray(edges.detach().cpu().numpy() if _is_torch(edges) else edges, dtype=p.dtype)
        is_torch = False
    if e.ndim != 1 or e.shape[0] < 2:
        raise ValueError(f"edges must be 1-D with B+1 >= 2 entries, got shape {tuple(e.shape)}")
    if p.ndim < 1 or p.shape[-1] != e.shape[0] - 1:
        raise ValueError(
            f"pmf's last axis must have B = len(edges) - 1 = {e.shape[0] - 1} bins, got shape {tuple(p.shape)}"
        )
    widths = e[1:] - e[:-1]
    if bool((widths <= 0).any()):
        raise ValueError("edges must be strictly increasing")
    return p, e[:-1], widths, is_torch


def _out(x: Any, is_torch: bool) -> Any:
    return x if is_torch else np.asarray(x)


def bin_centres(edges: ArrayT) -> ArrayT:
    """Midpoints of the bins, shape [B]."""
    e = cast(Any, edges)
    return cast(ArrayT, (e[1:] + e[:-1]) / 2)


def mean(pmf: ArrayT, edges: Any) -> ArrayT:
    """Expected speed Σ p_i · centre_i (a uniform density inside a bin has its centre as mean)."""
    p, lo, widths, is_torch = _prepare(pmf, edges)
    return _out((p * (lo + widths / 2)).sum(-1), is_torch)


def _exclusive_cdf(p: Any, is_torch: bool) -> Any:
    """F_i = Σ_{j<i} p_j, the CDF at each bin's lower edge."""
    if is_torch:
        import torch

        return torch.cumsum(p, dim=-1) - p
    return np.cumsum(p, axis=-1) - p


def var(pmf: ArrayT, edges: Any, alpha: float) -> ArrayT:
    """Value at risk, the paper's max{s | P(S < s) ≤ α} for the piecewise-uniform density.

    Bin i contributes the fraction of its width on which the CDF stays ≤ α; an empty bin counts
    whole when the CDF at its edge is ≤ α (the max picks the top of a flat stretch of the CDF).
    """
    a = check_alpha(alpha)
    p, lo, widths, is_torch = _prepare(pmf, edges)
    cdf_lo = _exclusive_cdf(p, is_torch)
    if is_torch:
        import torch

        frac = torch.where(p > 0, ((a - cdf_lo) / torch.where(p > 0, p, 1)).clamp(0, 1), (cdf_lo <= a).to(p.dtype))
    else:
        with np.errstate(divide="ignore", invalid="ignore"):
            frac = np.where(p > 0, np.clip((a - cdf_lo) / np.where(p > 0, p, 1), 0, 1), (cdf_lo <= a).astype(p.dtype))
    return _out(lo[0] + (frac * widths).sum(-1), is_torch)


def _cvar_unchecked(p: Any, lo: Any, widths: Any, a: float, is_torch: bool) -> Any:
    cdf_lo = _exclusive_cdf(p, is_torch)
    if is_torch:
        import torch

        covered = torch.minimum((a - cdf_lo).clamp_min(0), p)
        frac = covered / torch.where(p > 0, p, 1)
    else:
        covered = np.minimum(np.maximum(a - cdf_lo, 0, out=cdf_lo), p, out=cdf_lo)
        frac = np.divide(covered, p, out=np.zeros_like(p), where=p > 0)
    # c_i · (lo_i + w_i · f_i / 2), summed, over α.
    return (covered * (lo + widths * 0.5 * frac)).sum(-1) / a


def cvar(pmf: ArrayT, edges: Any, alpha: float) -> ArrayT:
    """Lower-tail CVaR_α = (1/α)∫₀^α VaR_τ dτ, exact for the piecewise-uniform density."""
    a = check_alpha(alpha)
    p, lo, widths, is_torch = _prepare(pmf, edges)
    return _out(_cvar_unchecked(p, lo, widths, a, is_torch), is_torch)


def risk_adjusted(pmf: ArrayT, edges: Any, alpha: float, beta: float) -> ArrayT:
    """β · CVaR_α + (1 − β) · mean: the risk-adjusted speed (between CVaR and the mean)."""
    a, b = check_alpha(alpha), check_beta(beta)
    p, lo, widths, is_torch = _prepare(pmf, edges)
    mu = (p * (lo + widths / 2)).sum(-1) if b < 1 else None
    risk = _cvar_unchecked(p, lo, widths, a, is_torch) if b > 0 else None
    if risk is None:
        out = mu
    elif mu is None:
        out = risk
    else:
        out = b * risk + (1 - b) * mu
    return _out(out, is_torch)
