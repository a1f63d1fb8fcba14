"""Time blocks and stall events of a speed data set: the units a held-out split, a bootstrap and the
event weighting work on (pure numpy, vectorised).

The samples of a log are a correlated stream (50 Hz from one drive): two samples 20 ms apart say almost
the same thing. So nothing here treats a sample as independent:

- **Time blocks.** Each stream (one channel of one log) is cut into consecutive blocks of `block_s`
  seconds of its own time. A held-out split takes whole blocks (never random samples of one stream), and
  `bushwhack model eval` bootstraps over blocks ("episodes").
- **Stall events.** A stall is a run of consecutive samples of one stream with the realized speed below
  `stall_speed` and below `stall_ratio` times the command, with no gap longer than `max_gap`
  between them. A run belongs wholly to the block it started in, so a split never cuts a stall in two.
- **Event weights.** One long stall is one event, not hundreds of samples: every sample weighs 1, except
  the samples of a stall that lasts longer than `stall_event_s` seconds, which weigh
  `stall_event_s / duration` each — the whole stall then counts as `stall_event_s` seconds of driving,
  as much as a short stall. `stall_event_s = 0` turns the weighting off (every sample weighs 1).

A data set without times (built from arrays) is read as one stream sampled at `NOMINAL_RATE_HZ`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stack.speedmap.dataset import SpeedDataset

NOMINAL_RATE_HZ = 50.0  # the simulator's SpeedSample rate; used for data sets without stamps


@dataclass(frozen=True)
class EpisodeRules:
    """How blocks and stall events are cut (configs/speedmap.yaml `training:`)."""

    block_s: float = 5.0  # s of one stream per time block
    stall_speed: float = 0.25  # m/s: realized below this (half the first speed bin) ...
    stall_ratio: float = 0.5  # ... and below this share of the command is stuck
    stall_event_s: float = 1.0  # s: a longer stall weighs as this much driving in total (0 = no weighting)
    max_gap: float = 0.25  # s: a longer silence ends a stall run


@dataclass
class Episodes:
    """Per-sample block and stall-run labels of a data set ([N] each)."""

    block: np.ndarray  # block id 0..num_blocks−1
    stall_run: np.ndarray  # stall-run id 0..num_stalls−1, −1 when not stalled
    stall_seconds: np.ndarray  # [num_stalls] duration of each stall run, s
    stall_class: np.ndarray  # [num_stalls] class index of each stall run (of its first sample)
    weight: np.ndarray  # event weight of each sample (see the module docstring)

    @property
    def num_blocks(self) -> int:
        return int(self.block.max()) + 1 if self.block.size else 0

    @property
    def num_stalls(self) -> int:
        return int(self.stall_seconds.shape[0])


def sample_times(dataset: SpeedDataset) -> tuple[np.ndarray, np.ndarray]:
    """(seconds [N], stream [N]) in data-set order; nominal 50 Hz times for a data set without stamps."""
    n = len(dataset)
    if dataset.stamp_ns is None or dataset.stream is None:
        return np.arange(n, dtype=np.float64) / NOMINAL_RATE_HZ, np.zeros(n, np.int64)
    return np.asarray(dataset.stamp_ns, np.int64) * 1e-9, np.asarray(dataset.stream, np.int64)


def find_episodes(dataset: SpeedDataset, rules: EpisodeRules | None = None) -> Episodes:
    """Blocks, stall runs and event weights of a data set (samples ordered by time within each stream)."""
    rules = rules or EpisodeRules()
    n = len(dataset)
    if n == 0:
        empty = np.zeros(0, np.int64)
        return Episodes(empty, empty, np.zeros(0), empty, np.zeros(0))
    t, stream = sample_times(dataset)
    order = np.lexsort((t, stream))  # time order within streams (the data set is already, normally)
    ts, ss = t[order], stream[order]
    new_stream = np.ones(n, bool)
    new_stream[1:] = ss[1:] != ss[:-1]
    start_index = np.maximum.accumulate(np.where(new_stream, np.arange(n), 0))
    since = ts - ts[start_index]
    dt = np.diff(ts, prepend=ts[0])
    dt[new_stream] = 0.0
    # stall runs
    cmd = np.asarray(dataset.commanded_speed, np.float64)[order]
    real = np.asarray(dataset.realized_speed, np.float64)[order]
    stalled = (real < rules.stall_speed) & (real < rules.stall_ratio * cmd)
    begins = stalled.copy()
    begins[1:] &= ~stalled[:-1] | new_stream[1:] | (dt[1:] > rules.max_gap)
    run = np.where(stalled, np.cumsum(begins) - 1, -1)
    num_runs = int(begins.sum())
    first = np.flatnonzero(begins)  # [R] index of each run's first sample
    counts = np.bincount(run[stalled], minlength=num_runs)
    typical_dt = float(np.median(dt[~new_stream])) if np.any(~new_stream) else 1.0 / NOMINAL_RATE_HZ
    typical_dt = typical_dt if typical_dt > 0 else 1.0 / NOMINAL_RATE_HZ
    seconds = counts * typical_dt  # each sample stands for one sample interval
    # blocks: by the stream's own time; a stall run's samples go to the block of its first sample
    raw_block = np.floor(since / rules.block_s).astype(np.int64)
    raw_block[stalled] = raw_block[first[run[stalled]]]
    _, block_sorted = np.unique(np.stack([ss, raw_block]), axis=1, return_inverse=True)
    weight_sorted = np.ones(n)
    if rules.stall_event_s > 0 and num_runs:
        run_weight = np.minimum(1.0, rules.stall_event_s / np.maximum(seconds, 1e-12))
        weight_sorted[stalled] = run_weight[run[stalled]]
    inverse = np.empty(n, np.int64)
    inverse[order] = np.arange(n)
    return Episodes(
        block=block_sorted.reshape(-1)[inverse],
        stall_run=run[inverse],
        stall_seconds=seconds,
        stall_class=np.asarray(dataset.class_index, np.int64)[order][first],
        weight=weight_sorted[inverse],
    )


def block_split(episodes: Episodes, val_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(train index, held-out index): a seeded random choice of whole blocks, `val_fraction` of them
    (at least one when val_fraction > 0 and there are two or more blocks)."""
    n_blocks = episodes.num_blocks
    num_val = int(round(val_fraction * n_blocks))
    if val_fraction > 0 and n_blocks >= 2:
        num_val = min(max(num_val, 1), n_blocks - 1)
    else:
        num_val = 0
    held_out_blocks = np.random.default_rng(seed).permutation(n_blocks)[:num_val]
    held = np.isin(episodes.block, held_out_blocks)
    return np.flatnonzero(~held), np.flatnonzero(held)
