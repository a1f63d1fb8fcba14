"""Online adaptation of the speed PMFs: Dirichlet posteriors against hand computations, unseen classes,
and the speed-map node learning from what the robot senses (no simulator truth)."""

from __future__ import annotations

import numpy as np
import pytest

from stack.msgs import bushwhack_pb2 as bw
from stack.msgs.layers import semantic_grid_to_msg
from stack.speedmap import risk
from stack.speedmap.adaptation import DirichletAdaptation, conservative_prior
from stack.speedmap.config import AdaptationConfig
from stack.speedmap.mapbuilder import SpeedMapBuilder
from stack.speedmap.model import SpeedModel
from stack.speedmap.node import SpeedMapNode

EDGES = np.array([0.0, 1.0, 2.0, 3.0, 4.0])
PRIOR = np.array(
    [
        [[0.1, 0.2, 0.3, 0.4], [0.4, 0.3, 0.2, 0.1]],  # layer 0: dirt, vegetation
        [[0.0, 0.1, 0.2, 0.7], [0.5, 0.2, 0.2, 0.1]],
    ]
)  # layer 1
CFG = AdaptationConfig(
    enabled=True,
    prior_strength_s=10.0,
    unseen_prior_strength_s=2.0,
    response_time_s=0.0,
    min_commanded_speed=0.3,
    max_yaw_rate=1.5,
    transient_speed=0.5,
    max_dt_s=0.1,
)


def test_posterior_is_prior_strength_times_the_learned_pmf_plus_the_seconds_seen_per_bin():
    adapt = DirichletAdaptation(CFG, PRIOR, EDGES, s_max=4.0)
    t = 0.05 * np.arange(11)  # 10 gaps of 0.05 s after the first sample
    realized = np.array([9, 0.5, 0.5, 0.2, 3.5, 3.9, 2.5, 0.5, 0.5, 0.5, 0.5])
    cmd = np.full(11, 3.0)  # layer 1 (commanded 2–4 m/s)
    used = adapt.update(t, cmd, realized, np.full(11, 1))  # on vegetation
    assert used == 10  # the first sample has no gap to weigh
    alpha = adapt.posterior()
    # by hand: bins of the 10 used samples 0,0,0,3,3,2,0,0,0,0 → 7 × 0.05 s in bin 0, 1 in bin 2, 2 in bin 3
    expected = 10.0 * PRIOR[1, 1] + np.array([0.35, 0.0, 0.05, 0.10])
    np.testing.assert_allclose(alpha[1, 1], expected)
    np.testing.assert_allclose(adapt.predictive()[1, 1], expected / expected.sum(), rtol=1e-6)
    np.testing.assert_allclose(alpha[:, 0], 10.0 * PRIOR[:, 0])  # nothing else moved
    np.testing.assert_allclose(alpha[0, 1], 10.0 * PRIOR[0, 1])
    # unseen classes (column C): per layer the slowest known class's PMF at strength 2
    means = PRIOR @ (0.5 * (EDGES[1:] + EDGES[:-1]))
    assert means[0].argmin() == 1 and means[1].argmin() == 1
    np.testing.assert_allclose(alpha[:, 2], 2.0 * PRIOR[:, 1])
    np.testing.assert_allclose(conservative_prior(PRIOR, EDGES), PRIOR[:, 1])


def test_unseen_class_learns_fast_and_skipped_samples_do_not_count():
    adapt = DirichletAdaptation(CFG, PRIOR, EDGES, s_max=4.0)
    t = 0.1 * np.arange(6)
    used = adapt.update(t, np.full(6, 1.0), np.full(6, 1.5), np.full(6, 2))  # the unseen class, layer 0, bin 1
    assert used == 5
    expected = 2.0 * PRIOR[0, 1] + np.array([0.0, 0.5, 0.0, 0.0])
    np.testing.assert_allclose(adapt.posterior()[0, 2], expected)
    before = adapt.posterior().copy()
    t2 = 1.0 + 0.05 * np.arange(5)
    # too slow a command, unknown class, too hard a turn, a command still changing: none counts
    assert adapt.update(t2, [0.2, 3.0, 3.0, 3.0, 3.0], [1.0] * 5, [0, -1, 0, 0, 0], [0, 0, 2.0, 2.0, 2.0]) == 0
    lagging = DirichletAdaptation(AdaptationConfig(enabled=True, response_time_s=0.4), PRIOR, EDGES, 4.0)
    assert lagging.update(0.05 * np.arange(5), [3.0] * 5, [0.0] * 5, [0] * 5) == 0  # accelerating from rest
    np.testing.assert_allclose(adapt.posterior(), before)


def test_the_map_uses_the_posterior_predictive_and_unseen_terrain_is_slow_not_a_wall(tmp_path):
    model = SpeedModel(["dirt", "vegetation"], seed=3)
    builder = SpeedMapBuilder(model, alpha=0.1, beta=0.5, num_layers=10)
    table = builder.model_pmf_table()
    adapt = DirichletAdaptation(CFG, table, builder.edges, model.s_max)
    builder.set_adapted_pmfs(adapt.predictive())
    labels = np.array([[0, 1, 2]])  # dirt, vegetation, mud (never seen)
    lut = np.array([0, 1, builder.ood_column])
    fresh = builder.build_from_labels(labels, class_lut=lut).risk_map
    np.testing.assert_allclose(fresh[:, 0, :2], risk.risk_adjusted(table, builder.edges, 0.1, 0.5), rtol=1e-5)
    worst = conservative_prior(table.astype(np.float64), builder.edges)
    np.testing.assert_allclose(fresh[:, 0, 2], risk.risk_adjusted(worst, builder.edges, 0.1, 0.5), rtol=1e-5)
    assert (fresh[:, 0, 2] > 0).all()  # finite and passable
    t = 0.1 * np.arange(40)  # 3.9 s stuck in mud at 2.25 m/s commanded
    adapt.update(t, np.full(40, 2.25), np.zeros(40), np.full(40, 2))
    builder.set_adapted_pmfs(adapt.predictive())
    learned = builder.build_from_labels(labels, class_lut=lut).risk_map
    assert learned[4, 0, 2] < 0.5 * fresh[4, 0, 2]  # layer 4 (2.0–2.5 m/s) learned it is stuck
    np.testing.assert_allclose(learned[:, 0, :2], fresh[:, 0, :2])  # dirt and vegetation unchanged
    alpha = adapt.posterior()[4, 2]
    expected = (2.0 * worst[4] + np.array([3.9] + [0.0] * 9)) / (2.0 + 3.9)
    np.testing.assert_allclose(adapt.predictive()[4, 2], expected, rtol=1e-5)
    assert alpha.sum() == pytest.approx(5.9)


def test_the_node_learns_from_command_map_class_and_estimated_speed(robot, tmp_path):
    path = tmp_path / "model.pt"
    SpeedModel(["dirt", "vegetation"], seed=1).save(path)
    node = SpeedMapNode(
        robot=robot, overrides={"model_path": str(path), "adaptation.enabled": True, "adaptation.response_time_s": 0.0}
    )
    try:
        labels = np.array([[0, 1], [2, -1]], np.int8)  # dirt, vegetation / mud, unknown
        probs = np.zeros((3, 2, 2), np.float32)
        node.on_semantic_map(
            semantic_grid_to_msg(labels, probs, ["dirt", "vegetation", "mud"], (0.0, 0.0), 1.0, stamp_ns=1), None
        )
        points = ((0.5, 0.5), (1.5, 0.5), (0.5, 1.5), (1.5, 1.5), (9.0, 9.0))
        assert [node.class_under(x, y) for x, y in points] == [0, 1, 2, -1, -1]
        node.on_wheel_cmd(bw.WheelCommand(left=5.0, right=5.0), None)  # 1.5 m/s commanded: layer 3
        for i in range(21):
            node.on_estimator_state(
                bw.EstimatorState(stamp_ns=1 + i * 50_000_000, x=0.5, y=1.5, forward_speed=0.2), None
            )  # in the mud, crawling
        node.update_beta()
        alpha = node.adaptation.posterior()
        prior = node.adaptation.prior
        np.testing.assert_allclose((alpha - prior)[3, 2], [1.0] + [0.0] * 9)  # 20 × 0.05 s in bin 0
        assert (alpha - prior)[:, :2].sum() == 0
        np.testing.assert_allclose(node.builder.pmf_table(), node.adaptation.predictive()[:, :2])
        assert node.on_reset({})["ok"] and node.adaptation.counts.sum() == 0
    finally:
        node.close()
