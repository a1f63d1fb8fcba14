"""Time blocks, stall events and event weights (stack/speedmap/episodes.py) on synthetic MCAP logs with
known stalls; the held-out split by blocks."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from test_speedmap_dataset import LogWriter

from stack.speedmap.dataset import load_dataset
from stack.speedmap.episodes import EpisodeRules, block_split, find_episodes

RATE_HZ = 50
DT_NS = 1_000_000_000 // RATE_HZ
SEGMENT_S = 4.0
COMMANDS = (1.0, 2.0, 3.2, 4.0, 1.5, 2.5, 3.5, 4.5)


def write_terrain_drive(
    path: Path,
    seed: int = 0,
    stall_s: float = 20.0,
    stall_cmd: float = 3.2,
    short_stall_s: float = 0.5,
    classes: tuple[str, ...] = ("dirt", "vegetation"),
    robot: str = "warthog",
    vegetation: bool = True,
    repeats: int = 3,
) -> dict:
    """A drive at 50 Hz in 4 s segments of constant command (COMMANDS, `repeats` times), terrain alternating
    dirt / vegetation by segment and repeat (or dirt only). Dirt drives at 0.95 × the command, vegetation
    at 0.7 × (noise 0.05 / 0.1 m/s). Known stalls on vegetation: one long one (`stall_s` s at `stall_cmd`, after the 1 s
    settle time of its segment) and one short one (`short_stall_s` s, in the segment at 1.0 m/s of the
    second repeat). Returns what was written."""
    rng = np.random.default_rng(seed)
    log = LogWriter(path, list(classes))
    topic = f"bw/{robot}/sim/speed"
    t = 0
    plan = []
    for r in range(repeats):
        for k, cmd in enumerate(COMMANDS):
            veg = vegetation and (k + r) % 2 == 1
            plan.append((cmd, veg, 0.0, r == 1 and cmd == 1.0))
    if vegetation:
        plan.insert(2, (stall_cmd, True, stall_s, False))  # the long stall, after the first two segments
    for cmd, veg, stall, short in plan:
        seconds = SEGMENT_S + stall
        n = int(seconds * RATE_HZ)
        noise = rng.normal(0.0, 0.1 if veg else 0.05, n)
        real = (0.7 if veg else 0.95) * cmd + noise
        since = np.arange(n) / RATE_HZ
        if stall:
            real[(since >= 1.0) & (since < 1.0 + stall)] = 0.0
        if short and veg:
            real[(since >= 2.0) & (since < 2.0 + short_stall_s)] = 0.0
        name = "vegetation" if veg else "dirt"
        for i in range(n):
            log.speed(topic, t, cmd, float(real[i]), classes.index(name), name)
            t += DT_NS
    log.close()
    return {"plan": plan, "seconds": t / 1e9}


def test_stall_events_and_their_weights(tmp_path: Path) -> None:
    path = tmp_path / "drive.mcap"
    write_terrain_drive(path)
    data = load_dataset([path])
    episodes = find_episodes(data, EpisodeRules(block_s=5.0, stall_event_s=1.0))
    # exactly the two stalls that were written: 20 s and 0.5 s (at 50 Hz), both vegetation
    assert episodes.num_stalls == 2
    np.testing.assert_allclose(sorted(episodes.stall_seconds), [0.5, 20.0], atol=0.03)
    assert list(episodes.stall_class) == [1, 1]
    long_run = int(np.argmax(episodes.stall_seconds))
    in_long = episodes.stall_run == long_run
    # the long stall counts as 1 s of driving (its 1000 samples weigh 1/20 each), the short one fully
    assert in_long.sum() == 1000
    np.testing.assert_allclose(episodes.weight[in_long], 1.0 / 20.0, rtol=1e-3)
    assert np.isclose(episodes.weight[in_long].sum() / RATE_HZ, 1.0, rtol=1e-3)
    short = (episodes.stall_run >= 0) & ~in_long
    assert short.sum() == 25 and np.all(episodes.weight[short] == 1.0)
    assert np.all(episodes.weight[episodes.stall_run < 0] == 1.0)
    # a stall is never cut by a block boundary: all 1000 samples share one block
    assert len(np.unique(episodes.block[in_long])) == 1
    # off: every sample weighs 1
    assert np.all(find_episodes(data, EpisodeRules(stall_event_s=0.0)).weight == 1.0)


def test_held_out_split_takes_whole_blocks(tmp_path: Path) -> None:
    path = tmp_path / "drive.mcap"
    write_terrain_drive(path)
    data = load_dataset([path])
    episodes = find_episodes(data, EpisodeRules(block_s=5.0))
    train, held = block_split(episodes, 0.2, seed=0)
    assert len(train) + len(held) == len(data) and not set(train) & set(held)
    train_blocks, held_blocks = set(episodes.block[train]), set(episodes.block[held])
    assert not train_blocks & held_blocks  # no block on both sides
    assert len(held_blocks) == round(0.2 * episodes.num_blocks)
    # blocks are 5 s of the stream (the long stall's block is longer: it keeps the whole stall)
    stamps = data.stamp_ns * 1e-9
    spans = [np.ptp(stamps[episodes.block == b]) for b in range(episodes.num_blocks)]
    assert sorted(spans)[len(spans) // 2] <= 5.0
    # seeded: the same seed gives the same split, another seed another one
    np.testing.assert_array_equal(block_split(episodes, 0.2, seed=0)[1], held)
    assert not np.array_equal(block_split(episodes, 0.2, seed=1)[1], held)
