"""Online β from speed surprise (pure core, no middleware). Rule and rationale: docs/concepts/beyond-the-paper.md.

Per speed sample (commanded s_c, realized s_r, terrain class c):
1. The layer: the commanded speed low-passed with the vehicle's response time (so an acceleration
   is compared with the speed the vehicle could have reached), k = ⌊s̃_c / s_max · K⌋; the
   prediction is the map's PMF p = table[k, c] (the distribution the planner used).
2. Surprise: u = F(s_r) is the predicted CDF at the realized speed (uniform density inside bins).
   The model only knows bins (it was trained on bin labels), so the tail test reads the realized
   speed at bin resolution too: with the realized speed uniform inside its bin i, u is uniform on
   [F(lo_i), F(hi_i)] (the randomized PIT), and the sample's surprise is
       z = P(u < q) = clip((q − F(lo_i)) / p_i, 0, 1)     (p_i = 0: z = [F(lo_i) < q]),
   whose expectation is exactly q when the model is calibrated, whatever the within-bin shape
   (realized ≈ commanded on firm ground, an atom at 0 m/s when stuck).
3. Tail rate: r ← r + w·(z − r), w = 1 − exp(−Δt/τ), Δt = time since the previous used sample
   (capped at max_dt: stops and skipped samples do not decay r); r starts at q.
4. Target β* = clamp(β_min + gain·(r − q), β_min, β_max); β moves toward β* by at most rise_rate·Δt
   (up) or relax_rate·Δt (down) per update, Δt the update's span of used samples.
Samples are skipped (no weight) when the command is below min_commanded_speed, the commanded turn is
harder than max_yaw_rate (a skid-steer spinning in place scrubs its forward speed away; the model,
which has no yaw-rate input, learned the training driver's gentler turns), or the (class, layer) is
not usable (unknown terrain, out-of-distribution class or unsupported pair).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stack.speedmap.config import OnlineBetaConfig

_CHUNK = 256  # samples per block of the vectorised first-order filter


def predicted_cdf(pmf: np.ndarray, edges: np.ndarray, speed: np.ndarray) -> np.ndarray:
    """u = F(speed) under PMFs [N, B] with a uniform density inside each bin; [N] in [0, 1]."""
    i, cdf_lo, p = _bin_of(pmf, edges, speed)
    lo, width = edges[i], edges[i + 1] - edges[i]
    frac = np.clip((np.asarray(speed, np.float64) - lo) / width, 0.0, 1.0)
    return np.clip(cdf_lo + p * frac, 0.0, 1.0)


def tail_probability(pmf: np.ndarray, edges: np.ndarray, speed: np.ndarray, level: float) -> np.ndarray:
    """z = P(u < level) with the realized speed uniform inside its bin; [N] in [0, 1], mean `level`
    for speeds drawn from the PMFs."""
    _, cdf_lo, p = _bin_of(pmf, edges, speed)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(
            p > 0, np.clip((level - cdf_lo) / np.where(p > 0, p, 1.0), 0.0, 1.0), (cdf_lo < level).astype(np.float64)
        )
    return z


def _bin_of(pmf: np.ndarray, edges: np.ndarray, speed: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(bin index [N], CDF at the bin's lower edge [N], bin mass [N]); speeds clipped into the edges."""
    pmf = np.asarray(pmf, np.float64)
    edges = np.asarray(edges, np.float64)
    s = np.clip(np.asarray(speed, np.float64), edges[0], edges[-1])
    i = np.clip(np.searchsorted(edges, s, side="right") - 1, 0, len(edges) - 2)
    rows = np.arange(pmf.shape[0])
    cdf_lo = (np.cumsum(pmf, axis=-1) - pmf)[rows, i]
    return i, cdf_lo, pmf[rows, i]


def first_order(x0: float, targets: np.ndarray, dts: np.ndarray, tau: float) -> np.ndarray:
    """x_i = x_{i−1} + (1 − e^{−Δt_i/τ})(target_i − x_{i−1}) for every i, vectorised in blocks."""
    targets = np.asarray(targets, np.float64)
    out = np.empty_like(targets)
    x = float(x0)
    if tau <= 0:
        return targets.copy()
    for start in range(0, targets.shape[0], _CHUNK):  # blocks of samples, each one matrix product
        v = targets[start : start + _CHUNK]
        s = np.cumsum(np.asarray(dts[start : start + _CHUNK], np.float64)) / tau
        # x_i = x·e^{−S_i} + Σ_{j≤i} (1 − e^{−Δ_j}) v_j e^{−(S_i − S_j)}
        weight = -np.expm1(-np.diff(s, prepend=0.0))
        decay = np.exp(np.where(np.tri(len(v), dtype=bool), s[None, :] - s[:, None], -np.inf))
        block = x * np.exp(-s) + decay @ (weight * v)
        out[start : start + len(v)] = block
        x = float(block[-1])
    return out


@dataclass
class BetaUpdate:
    """What one update saw and did."""

    used: int  # samples that counted
    skipped: int  # samples without weight (slow command, unusable class/layer)
    tail_rate: float  # r after the update
    target: float  # β*
    beta: float  # β after the update
    surprise: np.ndarray  # z of the used samples
    cdf: np.ndarray  # u = F(s_r) of the used samples


class OnlineBeta:
    """State of the online-β rule for one robot. Feed samples with update(); read `beta`."""

    def __init__(
        self,
        config: OnlineBetaConfig,
        pmf_table: np.ndarray,
        edges: np.ndarray,
        s_max: float,
        beta: float,
        usable: np.ndarray | None = None,
    ):
        self.config = config
        self.set_model(pmf_table, edges, s_max, usable)
        self.tail_rate = config.tail
        self.beta = float(np.clip(beta, config.beta_min, config.beta_max))
        self.command = 0.0  # low-passed commanded speed
        self.last_stamp: float | None = None  # s, previous sample (any)
        self.last_used: float | None = None  # s, previous used sample

    def set_model(
        self, pmf_table: np.ndarray, edges: np.ndarray, s_max: float, usable: np.ndarray | None = None
    ) -> None:
        """The map's per-(layer, class) PMFs [K, C, B] and which pairs are usable [K, C] (default all)."""
        self.table = np.asarray(pmf_table, np.float64)
        self.edges = np.asarray(edges, np.float64)
        self.s_max = float(s_max)
        k, c, _ = self.table.shape
        self.usable = np.ones((k, c), bool) if usable is None else np.asarray(usable, bool)

    def set_config(self, config: OnlineBetaConfig) -> None:
        self.config = config
        self.beta = float(np.clip(self.beta, config.beta_min, config.beta_max))

    def set_beta(self, beta: float) -> None:
        """β set from outside (an operator): the rule continues from there (kept within the bounds)."""
        self.beta = float(np.clip(beta, self.config.beta_min, self.config.beta_max))

    def update(
        self,
        stamps_s: np.ndarray,
        commanded: np.ndarray,
        realized: np.ndarray,
        class_index: np.ndarray,
        yaw_rate: np.ndarray | None = None,
    ) -> BetaUpdate:
        """Process N time-ordered samples (class_index −1 = unknown/OOD terrain; yaw_rate = commanded,
        rad/s, default 0) and move β once."""
        cfg = self.config
        t = np.asarray(stamps_s, np.float64)
        cmd = np.asarray(commanded, np.float64)
        real = np.asarray(realized, np.float64)
        cls = np.asarray(class_index, np.int64)
        n = t.shape[0]
        if n == 0:
            return BetaUpdate(0, 0, self.tail_rate, self._target(), self.beta, np.zeros(0), np.zeros(0))
        prev = t[0] if self.last_stamp is None else self.last_stamp
        gaps = np.clip(np.diff(t, prepend=prev), 0.0, cfg.max_dt_s)
        lagged = first_order(self.command, cmd, gaps, cfg.response_time_s)
        self.command, self.last_stamp = float(lagged[-1]), float(t[-1])
        k_layers, num_classes = self.usable.shape
        layer = np.clip((np.maximum(lagged, 0.0) / self.s_max * k_layers).astype(np.int64), 0, k_layers - 1)
        known = (cls >= 0) & (cls < num_classes)
        use = known & (cmd >= cfg.min_commanded_speed) & (lagged >= cfg.min_commanded_speed)
        if yaw_rate is not None:
            use &= np.abs(np.asarray(yaw_rate, np.float64)) <= cfg.max_yaw_rate
        use[known] &= self.usable[layer[known], cls[known]]
        if not use.any():
            return BetaUpdate(0, n, self.tail_rate, self._target(), self.beta, np.zeros(0), np.zeros(0))
        tu = t[use]
        first = tu[0] if self.last_used is None else self.last_used
        dts = np.clip(np.diff(tu, prepend=first), 0.0, cfg.max_dt_s)
        self.last_used = float(tu[-1])
        pmf = self.table[layer[use], cls[use]]  # [N_used, B]
        z = tail_probability(pmf, self.edges, real[use], cfg.tail)
        u = predicted_cdf(pmf, self.edges, real[use])
        self.tail_rate = float(first_order(self.tail_rate, z, dts, cfg.tau_s)[-1])
        target = self._target()
        span = float(dts.sum())
        limit = (cfg.rise_rate if target > self.beta else cfg.relax_rate) * span
        self.beta = float(np.clip(self.beta + np.clip(target - self.beta, -limit, limit), cfg.beta_min, cfg.beta_max))
        return BetaUpdate(int(use.sum()), int(n - use.sum()), self.tail_rate, target, self.beta, z, u)

    def _target(self) -> float:
        cfg = self.config
        return float(np.clip(cfg.beta_min + cfg.gain * (self.tail_rate - cfg.tail), cfg.beta_min, cfg.beta_max))
