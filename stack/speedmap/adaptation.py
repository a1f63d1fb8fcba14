"""Online adaptation of the speed distributions: a Dirichlet posterior per (commanded-speed layer, class).

The learned PMF p̂_kc is the prior mean and `prior_strength_s` the prior's weight, in seconds of driving:

    prior      α_kc = prior_strength_s · p̂_kc                     (Dirichlet over the B speed bins)
    update     α_kc[b] += Δt  for each sample (layer k, class c, realized speed in bin b), Δt ≤ max_dt_s
    map        p_kc = α_kc / Σ_b α_kc[b]                          (the posterior predictive)

Weighing samples by the time they cover (not by count) makes the update independent of the estimator's
rate, and the prior strength reads as "how many seconds of contrary driving it takes to move the PMF
half-way" (with prior_strength_s = 10: 10 s). The samples are what a robot senses: the commanded speed
(control/wheel_cmd), the class of the map cell under the estimated pose (mapping/semantic_map at
estimation/state's x, y) and the estimator's forward speed — no simulator truth.

Classes the model never saw (the map builder's OOD column) get a finite, conservative prior: per layer,
the PMF of the known class with the lowest mean speed, at the weaker `unseen_prior_strength_s`, so an
unseen terrain starts as the worst known terrain — passable, slow — and learns from driving, instead of
being a 0 m/s wall. All unseen classes share that one posterior (the builder has one OOD column).

Samples are used like the online-β rule's: commanded speed low-passed with the vehicle's response time
picks the layer, commands below `min_commanded_speed` or harder turns than `max_yaw_rate` are skipped,
and so are samples while the command is still changing (|command − low-passed| > `transient_speed`:
an accelerating robot is not slow terrain).
"""

from __future__ import annotations

import numpy as np

from stack.speedmap.config import AdaptationConfig
from stack.speedmap.online_beta import first_order


def conservative_prior(pmf_table: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """[K, B]: per layer, the PMF of the known class with the lowest mean speed."""
    centres = 0.5 * (np.asarray(edges)[1:] + np.asarray(edges)[:-1])
    means = pmf_table @ centres  # [K, C]
    worst = means.argmin(axis=1)
    return pmf_table[np.arange(pmf_table.shape[0]), worst]


class DirichletAdaptation:
    """Posterior counts α [K, C+1, B] (column C = classes the model never saw); feed `update`, read
    `predictive()`."""

    def __init__(self, config: AdaptationConfig, pmf_table: np.ndarray, edges: np.ndarray, s_max: float):
        self.config = config
        self.edges = np.asarray(edges, np.float64)
        self.s_max = float(s_max)
        self.set_prior(pmf_table)

    def set_prior(self, pmf_table: np.ndarray) -> None:
        """Start afresh from the learned PMFs [K, C, B] (a new model or trial)."""
        table = np.asarray(pmf_table, np.float64)
        table = table / table.sum(axis=-1, keepdims=True)
        unseen = conservative_prior(table, self.edges)[:, None] * self.config.unseen_prior_strength_s
        self.prior = np.concatenate([table * self.config.prior_strength_s, unseen], axis=1)  # [K, C+1, B]
        self.counts = np.zeros_like(self.prior)  # seconds per bin
        self.command = 0.0
        self.last_stamp: float | None = None
        self.used = 0

    @property
    def unseen_column(self) -> int:
        return self.prior.shape[1] - 1

    def update(
        self,
        stamps_s: np.ndarray,
        commanded: np.ndarray,
        realized: np.ndarray,
        class_index: np.ndarray,
        yaw_rate: np.ndarray | None = None,
    ) -> int:
        """N time-ordered samples; class_index in [0, C] (C = unseen class), −1 = unknown (skipped).
        Returns the number of samples used."""
        cfg = self.config
        t = np.asarray(stamps_s, np.float64)
        if t.size == 0:
            return 0
        cmd = np.asarray(commanded, np.float64)
        real = np.asarray(realized, np.float64)
        cls = np.asarray(class_index, np.int64)
        prev = t[0] if self.last_stamp is None else self.last_stamp
        gaps = np.clip(np.diff(t, prepend=prev), 0.0, cfg.max_dt_s)
        lagged = first_order(self.command, cmd, gaps, cfg.response_time_s)
        self.command, self.last_stamp = float(lagged[-1]), float(t[-1])
        k, columns, b = self.prior.shape
        use = (cls >= 0) & (cls < columns) & (cmd >= cfg.min_commanded_speed) & (lagged >= cfg.min_commanded_speed)
        use &= np.abs(cmd - lagged) <= cfg.transient_speed
        if yaw_rate is not None:
            use &= np.abs(np.asarray(yaw_rate, np.float64)) <= cfg.max_yaw_rate
        use &= gaps > 0
        if not use.any():
            return 0
        layer = np.clip((lagged[use] / self.s_max * k).astype(np.int64), 0, k - 1)
        speed = np.clip(real[use], self.edges[0], self.edges[-1])
        bins = np.clip(np.searchsorted(self.edges, speed, side="right") - 1, 0, b - 1)
        np.add.at(self.counts, (layer, cls[use], bins), gaps[use])
        self.used += int(use.sum())
        return int(use.sum())

    def posterior(self) -> np.ndarray:
        """Dirichlet parameters α [K, C+1, B]."""
        return self.prior + self.counts

    def predictive(self) -> np.ndarray:
        """Posterior predictive PMFs [K, C+1, B] (float32): α / Σα."""
        alpha = self.posterior()
        return (alpha / alpha.sum(axis=-1, keepdims=True)).astype(np.float32)
