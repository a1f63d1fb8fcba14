"""Statistics for paired navigation trials: Wilson intervals, the exact McNemar test, SCT.

Pure functions over plain numbers (no numpy needed), so the benchmark's summary can be checked by hand.

- Wilson score interval (Wilson 1927) for a success rate k/n: the usual choice for small n and rates
  near 0 or 1, where the normal (Wald) interval leaves [0, 1] or collapses to a point.
- Exact McNemar test for paired binary outcomes: only the discordant pairs count (b: A succeeded and
  B failed; c: the reverse); under H0 each discordant pair goes either way with probability 1/2, so
  p = min(1, 2·P[Binomial(b + c, 1/2) ≤ min(b, c)]) (two-sided).
- SCT, success weighted by completion time (Yokoyama et al. 2021): per trial S·t_ref / max(t, t_ref),
  with t_ref the route's shortest-time reference; a failure scores 0.
- Paired comparison of mean times (failures at the timeout): the ratio of the means with a percentile
  bootstrap interval over the pairs, and a two-sided paired permutation test (random sign flips of the
  per-pair differences) of the difference of the means. Numpy, seeded: the same data give the same figures.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

Z95 = 1.959963984540054  # two-sided 95 % standard-normal quantile


def wilson_interval(successes: int, trials: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval (low, high) for a binomial proportion successes/trials; (0, 1) for none."""
    if trials < 0 or not 0 <= successes <= trials:
        raise ValueError(f"need 0 <= successes <= trials, got {successes}/{trials}")
    if trials == 0:
        return 0.0, 1.0
    n, p = float(trials), successes / trials
    denominator = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denominator
    half = z / denominator * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return max(0.0, centre - half), min(1.0, centre + half)


def mcnemar_exact(a: Sequence[bool], b: Sequence[bool]) -> dict:
    """Exact two-sided McNemar test of paired outcomes a[i], b[i] (the same trial under two settings).

    Returns {"p": p-value, "a_only": pairs where only a succeeded, "b_only": where only b did}.
    """
    if len(a) != len(b):
        raise ValueError(f"paired outcomes need equal lengths, got {len(a)} and {len(b)}")
    a_only = sum(1 for x, y in zip(a, b) if x and not y)
    b_only = sum(1 for x, y in zip(a, b) if y and not x)
    return {"p": mcnemar_p(a_only, b_only), "a_only": a_only, "b_only": b_only}


def mcnemar_p(a_only: int, b_only: int) -> float:
    """Exact two-sided McNemar p-value from the two discordant counts (1.0 when there are none)."""
    n = a_only + b_only
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(min(a_only, b_only) + 1)) / 2.0**n
    return min(1.0, 2.0 * tail)


def sct(success: bool, time_s: float | None, reference_s: float | None) -> float:
    """Success weighted by completion time for one trial: S·t_ref / max(t, t_ref) (0 for a failure)."""
    if not success:
        return 0.0
    if time_s is None or reference_s is None or not reference_s > 0:
        raise ValueError(f"a successful trial needs a time and a positive reference, got {time_s}, {reference_s}")
    return reference_s / max(time_s, reference_s)


def mean_time_with_failures(success: Sequence[bool], time_s: Sequence[float | None], timeout_s: float) -> float:
    """Mean time-to-goal over all trials, a failure counted at the timeout."""
    if not success:
        raise ValueError("no trials")
    values = [t if ok and t is not None else timeout_s for ok, t in zip(success, time_s)]
    return sum(values) / len(values)


def paired_time_ratio(
    times: Sequence[float], reference: Sequence[float], resamples: int = 10000, seed: int = 0
) -> dict:
    """mean(times) / mean(reference) over paired trials, with a 95 % percentile-bootstrap interval (pairs
    resampled together) and the paired permutation p-value of mean(times − reference) = 0.

    Returns {"ratio", "ci95": [low, high], "p", "pairs"}."""
    a, b = np.asarray(times, dtype=float), np.asarray(reference, dtype=float)
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError(f"paired times need equal 1-D lengths, got {a.shape} and {b.shape}")
    if a.size == 0 or not b.sum() > 0:
        raise ValueError("need at least one pair and a positive reference mean")
    rng = np.random.default_rng(seed)
    index = rng.integers(0, a.size, (resamples, a.size))
    ratios = a[index].mean(axis=1) / np.maximum(b[index].mean(axis=1), 1e-12)
    diff = a - b
    signs = rng.integers(0, 2, (resamples, a.size)) * 2 - 1
    null = np.abs((signs * diff).mean(axis=1))
    p = (np.count_nonzero(null >= abs(diff.mean()) - 1e-12) + 1) / (resamples + 1)
    low, high = np.percentile(ratios, [2.5, 97.5])
    return {"ratio": float(a.mean() / b.mean()), "ci95": [float(low), float(high)], "p": float(p), "pairs": int(a.size)}
