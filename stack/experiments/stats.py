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
  A resampling p is never below 1/(R + 1) for R resamples; at that floor it is printed 'p ≤ 1/(R+1)'.
- Cluster bootstrap (two-stage: worlds, then routes within each drawn world, a route bringing all its
  simulator seeds): trials share terrain and layout, so the paired intervals above, which treat trials as
  independent, are too narrow when worlds differ; this interval knows the design.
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

    Returns {"ratio", "ci95": [low, high], "p", "p_floor": 1/(resamples + 1), "resamples", "pairs"}."""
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
    return {
        "ratio": float(a.mean() / b.mean()),
        "ci95": [float(low), float(high)],
        "p": float(p),
        "p_floor": p_floor(resamples),
        "resamples": resamples,
        "pairs": int(a.size),
    }


def p_floor(resamples: int) -> float:
    """The smallest p a resampling test with `resamples` draws can report: 1/(R + 1)."""
    return 1.0 / (resamples + 1)


def p_text(p: float | None, resamples: int | None = None) -> str:
    """A p-value for a table: a resampling p at its floor is printed as 'p ≤ 1/(R+1)' (it says only that no
    resample was as extreme), never as if it were the p itself; exact p-values (resamples None) as '.3g'."""
    if p is None:
        return "-"
    if resamples is not None and p <= p_floor(resamples) * (1 + 1e-9):
        return f"p ≤ 1/{resamples + 1}"
    return f"p {p:.3g}"


def cluster_bootstrap(
    success: Sequence[bool],
    reference_success: Sequence[bool],
    times: Sequence[float],
    reference_times: Sequence[float],
    worlds: Sequence[str],
    routes: Sequence[str],
    resamples: int = 10000,
    seed: int = 0,
) -> dict:
    """Two-stage cluster bootstrap of paired trials: worlds drawn with replacement, then, inside each drawn
    world, its routes drawn with replacement; a drawn route brings all its trials (its simulator seeds) under
    both settings. Trials i of the two settings are the same (world, route, seed).

    Statistics: the success-rate difference rate − reference rate, and the ratio of mean times
    mean(times) / mean(reference_times) (failures already counted at the timeout by the caller). Returns
    {"success_diff", "success_diff_ci95", "success_diff_se", "time_ratio", "time_ratio_ci95", "worlds",
    "routes", "resamples"}; 95 % percentile intervals. Vectorised: a resample is a count per route."""
    s, rs = np.asarray(success, dtype=float), np.asarray(reference_success, dtype=float)
    t, rt = np.asarray(times, dtype=float), np.asarray(reference_times, dtype=float)
    n = s.size
    if not (rs.size == t.size == rt.size == len(worlds) == len(routes) == n) or n == 0:
        raise ValueError(
            f"cluster bootstrap needs equal non-empty lengths, got {s.size}, {rs.size}, {t.size}, "
            f"{rt.size}, {len(worlds)}, {len(routes)}"
        )
    if not rt.sum() > 0:
        raise ValueError("need a positive reference mean time")
    # per route cluster (world, route): sums of the four series and the number of trials
    clusters = sorted({(w, r) for w, r in zip(worlds, routes)})
    cluster_of = {c: i for i, c in enumerate(clusters)}
    index = np.array([cluster_of[(w, r)] for w, r in zip(worlds, routes)])
    sums = np.stack([np.bincount(index, weights=x, minlength=len(clusters)) for x in (s, rs, t, rt)], axis=1)
    counts = np.bincount(index, minlength=len(clusters)).astype(float)
    world_names = sorted({w for w, _ in clusters})
    per_world = [[cluster_of[c] for c in clusters if c[0] == w] for w in world_names]
    n_routes = np.array([len(p) for p in per_world])
    offset = np.concatenate([[0], np.cumsum(n_routes)[:-1]])
    flat = np.array([i for p in per_world for i in p])  # route clusters ordered by world
    n_worlds, most = len(world_names), int(n_routes.max())

    rng = np.random.default_rng(seed)
    drawn_worlds = rng.integers(0, n_worlds, (resamples, n_worlds))  # stage 1
    k = n_routes[drawn_worlds]  # routes of each drawn world
    local = np.floor(rng.random((resamples, n_worlds, most)) * k[..., None]).astype(int)  # stage 2
    used = np.arange(most)[None, None, :] < k[..., None]  # a world with k routes draws k of them
    drawn = flat[offset[drawn_worlds][..., None] + np.minimum(local, k[..., None] - 1)]
    # how often each route cluster is drawn in each resample, then the resample's sums as one product
    flat_draws = (np.arange(resamples)[:, None, None] * len(clusters) + drawn)[used]
    times_drawn = np.bincount(flat_draws, minlength=resamples * len(clusters)).reshape(resamples, len(clusters))
    total = times_drawn @ sums
    count = times_drawn @ counts
    diffs = (total[:, 0] - total[:, 1]) / count
    ratios = total[:, 2] / np.maximum(total[:, 3], 1e-12)
    d_low, d_high = np.percentile(diffs, [2.5, 97.5])
    r_low, r_high = np.percentile(ratios, [2.5, 97.5])
    return {
        "success_diff": float(s.mean() - rs.mean()),
        "success_diff_ci95": [float(d_low), float(d_high)],
        "success_diff_se": float(diffs.std()),
        "time_ratio": float(t.mean() / rt.mean()),
        "time_ratio_ci95": [float(r_low), float(r_high)],
        "worlds": n_worlds,
        "routes": len(clusters),
        "resamples": resamples,
    }
