"""The ablation: stack variants set through the modules' resets, their paired summary, the shifted worlds."""

from __future__ import annotations

import numpy as np
import pytest

from sim.config import load_world_config
from sim.world import World
from sim.worldgen import generate_world, write_world
from stack.control.node import ControllerNode
from stack.experiments.nav import BenchWorld, shifted_worlds, summarise, table
from stack.experiments.stats import mcnemar_p
from stack.experiments.variants import VARIANTS, configured_critics, parse_variants
from stack.mapping.node import MappingNode


def test_variants_parse_and_switch_exactly_their_feature():
    assert parse_variants("paper, full,full-no-adapt") == ["paper", "full", "full-no-adapt"]
    with pytest.raises(ValueError, match=r"unknown variant\(s\) \['fulll'\].*known: paper, full"):
        parse_variants("paper,fulll")
    paper, full = VARIANTS["paper"].requests({"stage_time": 1.0}), VARIANTS["full"].requests({"stage_time": 1.0})
    assert paper["control"] == {
        "pose_topic": "sim/odom",
        "recovery.enabled": False,
        "mppi.critics": {"stage_time": 1.0, "stall_hazard": 0.0},
    }
    assert full["control"]["mppi.critics"]["stall_hazard"] == 1.0 and full["mapping"] == {
        "node.pose_topic": "estimation/pose",
        "memory.enabled": True,
    }
    assert full["speedmap"] == {"adaptation.enabled": True} and paper["speedmap"] == {"adaptation.enabled": False}
    no_adapt = VARIANTS["full-no-adapt"].requests({})
    assert no_adapt["speedmap"] == {"adaptation.enabled": False} and no_adapt["control"]["recovery.enabled"]
    assert VARIANTS["full-no-estimator"].requests({})["mapping"]["node.pose_topic"] == "sim/odom"
    assert configured_critics()["stage_time"] == 1.0


def test_a_variants_reset_sets_the_controller_and_mapping_and_refuses_other_keys(robot):
    control, mapping = ControllerNode(robot=robot), MappingNode(robot=robot)
    try:
        request = VARIANTS["full"].requests(dict(control.p.mppi.critics))
        assert control.on_reset(request["control"])["ok"]
        assert control.p.pose_topic == "estimation/pose" and control.p.recovery.enabled
        assert control.p.mppi.critics["stall_hazard"] == 1.0 and control.controller.critics.get("stall_hazard")
        assert control.controller.extra_layers_read == {"stall_hazard"}  # its maps' hazard layers are decoded
        assert control.recovery.config.enabled  # the rebuilt planner state uses them
        refused = control.on_reset({"mppi.num_rollouts": 10})
        assert not refused["ok"] and "reset takes" in refused["error"]
        with pytest.raises(ValueError, match="planner parameters apply at start"):
            control.on_param_change("mppi.critics", {}, {})  # outside a trial's reset: still refused
        assert mapping.on_reset(request["mapping"])["ok"]
        assert mapping.p.node.pose_topic == "estimation/pose" and mapping.p.memory.enabled
        assert mapping.on_reset(VARIANTS["paper"].requests({})["mapping"])["ok"] and not mapping.p.memory.enabled
    finally:
        control.close()
        mapping.close()


def _trial(route, variant, success):
    return {
        "world": "w",
        "route": route,
        "seed": 0,
        "beta": variant,
        "ok": True,
        "success": success,
        "time_s": 10.0 if success else 40.0,
        "average_speed": 3.0 if success else 0.5,
        "reference_time_s": 5.0,
    }


def test_variant_summary_is_paired_against_the_paper_stack():
    results = [_trial(f"r{i}", "paper", i < 3) for i in range(10)] + [_trial(f"r{i}", "full", i < 9) for i in range(10)]
    rows = {r["beta"]: r for r in summarise(results, ["paper", "full"], 40.0, reference="paper")}
    assert rows["full"]["successes"] == 9 and rows["full"]["discordant_vs_beta0"] == [6, 0]
    assert rows["full"]["mcnemar_p_vs_beta0"] == pytest.approx(mcnemar_p(6, 0))
    assert rows["full"]["mean_time_with_failures_s"] == pytest.approx((9 * 10 + 40) / 10)
    text = table(list(rows.values()))
    assert "| variant | successes / trials |" in text and "McNemar p vs paper" in text
    assert "| full (best) | 9 / 10 | 90% (60%–98%) | 0.0312 |" in text


def test_shifted_worlds_double_the_rigid_fraction_and_keep_the_rigid_bushes(tmp_path):
    path = tmp_path / "w7.yaml"
    write_world(generate_world(7), path)
    (shifted,) = shifted_worlds([BenchWorld(path, "w7", 7)], tmp_path, "rigid2x")
    base, harder = load_world_config(path), load_world_config(shifted.path)
    assert harder.bushes.rigid_fraction == pytest.approx(2 * base.bushes.rigid_fraction)
    assert harder.routes == base.routes and shifted.name == "w7_rigid2x"
    a, b = World(base, 0).bushes, World(harder, 0).bushes
    np.testing.assert_array_equal(a.position, b.position)  # the same bushes ...
    assert (b.rigid >= a.rigid).all() and b.rigid.sum() == pytest.approx(2 * a.rigid.sum(), abs=1)  # ... twice rigid
