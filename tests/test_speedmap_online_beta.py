"""Online β from speed surprise: the pure rule on synthetic streams, and the speed-map node over real
Zenoh turning β changes into ParamEvents with source "auto"."""

from __future__ import annotations

import numpy as np
import pytest

from stack.msgs import bushwhack_pb2 as bw
from stack.speedmap import risk
from stack.speedmap.config import OnlineBetaConfig
from stack.speedmap.mapbuilder import SpeedMapBuilder
from stack.speedmap.model import SpeedModel, bin_edges, layer_speeds
from stack.speedmap.node import SpeedMapNode
from stack.speedmap.online_beta import OnlineBeta, first_order, predicted_cdf, tail_probability
from tests.conftest import Spinning, wait_until
from tests.fakes import SensedRobot

S_MAX, K, B = 5.0, 10, 10
EDGES = bin_edges(S_MAX, B)
CFG = OnlineBetaConfig(enabled=True)  # the shipped defaults: β in [0.3, 1], q = 0.1, τ = 3 s


def _table() -> np.ndarray:
    """[K, 2, B]: dirt ~ the commanded speed's bin and the one below; vegetation adds a stuck mode."""
    table = np.zeros((K, 2, B))
    for k, cmd in enumerate(layer_speeds(K, S_MAX)):
        top = min(int(cmd / S_MAX * B), B - 1)
        table[k, 0, top] = 0.8
        table[k, 0, max(top - 1, 0)] += 0.2
        table[k, 1] = 0.6 * table[k, 0]
        table[k, 1, 0] += 0.4  # stuck on a bush: realized ≈ 0 m/s
    return table


def _draw(rng: np.random.Generator, pmf: np.ndarray) -> np.ndarray:
    """Realized speeds from PMFs [N, B], uniform inside the drawn bin."""
    bins = (pmf.cumsum(-1) < rng.random((pmf.shape[0], 1))).sum(-1)
    return EDGES[bins] + rng.random(pmf.shape[0]) * (EDGES[1] - EDGES[0])


def _stream(
    estimator: OnlineBeta,
    seconds: float,
    realized,
    cls: int = 0,
    cmd: float = 3.0,
    start: float = 0.0,
    rate_hz: float = 100.0,
    tick_s: float = 0.05,
) -> list[float]:
    """Feed `seconds` of samples tick by tick (as the node does in lockstep); β after every tick."""
    betas = []
    n = int(round(tick_s * rate_hz))
    for tick in range(int(round(seconds / tick_s))):
        t = start + tick * tick_s + np.arange(1, n + 1) / rate_hz
        commanded = np.full(n, cmd)
        estimator.update(t, commanded, realized(commanded, t), np.full(n, cls))
        betas.append(estimator.beta)
    return betas


def test_tail_probability_is_calibrated_at_bin_resolution_even_with_atoms():
    rng = np.random.default_rng(0)
    table = _table()
    pmf = table[rng.integers(0, K, 20000), rng.integers(0, 2, 20000)]
    speeds = _draw(rng, pmf)
    assert tail_probability(pmf, EDGES, speeds, 0.1).mean() == pytest.approx(0.1, abs=0.01)
    assert predicted_cdf(pmf, EDGES, speeds).mean() == pytest.approx(0.5, abs=0.01)
    # realized speeds at the bottom of their bin (stuck at exactly 0 m/s, or right at a bin edge) are
    # deep in the tail for u = F(s), but not for the bin-level statistic
    at_edges = EDGES[np.searchsorted(EDGES, speeds, side="right") - 1]
    assert predicted_cdf(pmf, EDGES, at_edges).mean() < 0.3
    assert tail_probability(pmf, EDGES, at_edges, 0.1).mean() == pytest.approx(0.1, abs=0.01)
    # far below the prediction: every sample counts fully; far above: not at all
    assert np.all(tail_probability(pmf[:100], EDGES, np.full(100, -0.5), 0.1)[pmf[:100, 0] < 0.1] == 1.0)
    assert np.all(tail_probability(pmf[:100], EDGES, np.full(100, 9.0), 0.1) == 0.0)


def test_first_order_filter_matches_the_recursion_whatever_the_blocks():
    rng = np.random.default_rng(1)
    values, dts = rng.random(700), rng.random(700) * 0.05
    x, expected = 0.2, []
    for v, dt in zip(values, dts):
        x += (1 - np.exp(-dt / 0.7)) * (v - x)
        expected.append(x)
    np.testing.assert_allclose(first_order(0.2, values, dts, 0.7), expected, atol=1e-12)
    np.testing.assert_allclose(first_order(0.2, values, dts, 0.0), values)


def test_realized_speeds_far_below_the_prediction_raise_beta_to_its_upper_bound():
    estimator = OnlineBeta(CFG, _table(), EDGES, S_MAX, beta=CFG.beta_min)
    betas = _stream(estimator, 8.0, lambda cmd, t: 0.2 * cmd)  # 3 m/s commanded, 0.6 m/s realized
    assert np.all(np.diff(betas) >= 0)
    assert betas[-1] == CFG.beta_max
    first_max = betas.index(CFG.beta_max) * 0.05
    assert 0.5 < first_max < 4.0  # a few τ-fractions, not instantly
    assert estimator.tail_rate > 0.8


def test_a_stream_matching_the_model_lets_beta_relax_to_its_lower_bound():
    rng = np.random.default_rng(2)
    table = _table()
    estimator = OnlineBeta(CFG, table, EDGES, S_MAX, beta=CFG.beta_max)
    layer = int(3.0 / S_MAX * K)
    for cls in (0, 1):  # firm ground, and vegetation with its stuck mode (in the model: no surprise)
        estimator.set_beta(CFG.beta_max)
        pmf = table[layer, cls]
        betas = _stream(
            estimator,
            20.0,
            lambda cmd, t, pmf=pmf: _draw(rng, pmf[None].repeat(len(cmd), 0)),
            cls=cls,
            start=100.0 * (cls + 1),
        )
        near = CFG.beta_min + 0.03  # r fluctuates around q: β stays within sampling noise of β_min
        reached = next(i for i, b in enumerate(betas) if b < near)
        assert np.all(np.diff(betas[: reached + 1]) < 0) and max(betas[reached:]) < near
        assert abs(estimator.tail_rate - CFG.tail) < 0.05
        # relaxing is rate-limited: (β_max − β_min) / relax_rate seconds at the earliest
        assert reached * 0.05 >= (CFG.beta_max - near) / CFG.relax_rate - 0.1


def test_stops_unknown_terrain_and_unusable_pairs_do_not_count():
    usable = np.ones((K, 2), bool)
    usable[:, 1] = False
    estimator = OnlineBeta(CFG, _table(), EDGES, S_MAX, beta=0.5, usable=usable)
    t = np.arange(1, 301) / 100.0
    # a slow command, unknown/OOD terrain, an unusable pair, spinning in place
    for cmd, cls, yaw in ((0.1, 0, 0.0), (3.0, -1, 0.0), (3.0, 1, 0.0), (3.0, 0, -4.0)):
        result = estimator.update(t, np.full(300, cmd), np.zeros(300), np.full(300, cls), np.full(300, yaw))
        assert result.used == 0 and result.skipped == 300
        assert estimator.beta == 0.5 and estimator.tail_rate == CFG.tail
        t = t + 3.0


def test_tail_rate_does_not_depend_on_how_samples_are_batched():
    rng = np.random.default_rng(3)
    t = np.arange(1, 1001) / 100.0
    cmd = np.full(1000, 3.0)
    realized = rng.uniform(0, 3.5, 1000)
    whole = OnlineBeta(CFG, _table(), EDGES, S_MAX, beta=0.5)
    whole.update(t, cmd, realized, np.zeros(1000, int))
    ticks = OnlineBeta(CFG, _table(), EDGES, S_MAX, beta=0.5)
    for part in np.array_split(np.arange(1000), 200):
        ticks.update(t[part], cmd[part], realized[part], np.zeros(len(part), int))
    assert ticks.tail_rate == pytest.approx(whole.tail_rate, abs=1e-12)


def test_the_acceleration_transient_from_standstill_is_not_surprise():
    """Realized speed lagging a step command (first-order, 0.4 s) is compared with the lagged command."""
    estimator = OnlineBeta(CFG, _table(), EDGES, S_MAX, beta=CFG.beta_min)
    betas = _stream(estimator, 3.0, lambda cmd, t: cmd * (1 - np.exp(-t / 0.4)))
    assert max(betas) < CFG.beta_min + 0.1


# ----- through the node, over real Zenoh ------------------------------------------------------------
def test_node_turns_beta_changes_into_param_events_with_source_auto(robot, tmp_path):
    model_path = tmp_path / "model.pt"
    model = SpeedModel(["dirt", "vegetation"], seed=1)
    model.save(model_path)
    pmf = SpeedMapBuilder(model, 0.1, 0.5).pmf_table()[int(3.0 / S_MAX * K), 0].astype(np.float64)
    node = SpeedMapNode(
        robot=robot,
        overrides={
            "model_path": str(model_path),
            "beta": 0.3,
            "online_beta.enabled": True,
            "online_beta.relax_rate": 1.0,
        },
    )
    sim = SensedRobot(robot=robot)
    with Spinning(node, sim):
        # routes are there once a map arrives (the map alone gives no speed sample)
        assert wait_until(lambda: node.stats()["mapping/semantic_map"]["received"] > 0 or sim.send(0.0, 0.0, None), 10)
        sim.send(0.0, 6.0, lambda: 0.0)  # stopped dead at 3 m/s commanded: the world is worse than the model
        assert wait_until(lambda: node.p.beta == 1.0, 30)
        assert wait_until(lambda: sim.events and sim.events[-1].new_value_json == "1.0", 5)
        events = sim.events
        rising = [e for e in events if e.source == "auto" and e.name == "beta"]
        values = [float(e.new_value_json) for e in rising]
        assert len(rising) >= 3 and values == sorted(values) and values[-1] == 1.0
        assert all(e.node == "speedmap" for e in rising)
        count = len(events)
        typical = float(risk.mean(pmf, EDGES))
        sim.send(10.0, 8.0, lambda: typical)  # the model's expected speed: no surprise, relax
        assert wait_until(lambda: node.p.beta == 0.3, 30)
        # the node sets β before its event reaches the subscriber: wait for the event of the bound too
        assert wait_until(lambda: events[-1].new_value_json in ("0.3", "0.30"), 5), events[-1]
        relaxing = [float(e.new_value_json) for e in events[count:] if e.source == "auto"]
        assert relaxing and relaxing == sorted(relaxing, reverse=True) and relaxing[-1] == 0.3


def test_online_beta_off_leaves_beta_alone(robot, tmp_path):
    model_path = tmp_path / "model.pt"
    SpeedModel(["dirt", "vegetation"], seed=1).save(model_path)
    node = SpeedMapNode(robot=robot, overrides={"model_path": str(model_path), "beta": 0.3})
    try:
        assert not node.p.online_beta.enabled
        node.on_wheel_cmd(bw.WheelCommand(left=10.0, right=10.0), None)
        node.on_estimator_state(bw.EstimatorState(stamp_ns=1, forward_speed=0.0), None)
        node.update_beta()
        assert node.p.beta == 0.3 and not node.samples
    finally:
        node.close()
