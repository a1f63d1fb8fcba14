"""The ablation: stack variants set through the modules' resets, their paired summary, the shifted worlds."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sim.config import load_world_config
from sim.world import World
from sim.worldgen import generate_world, write_world
from stack.control.node import ControllerNode
from stack.experiments.nav import BenchWorld, shifted_worlds, summarise, table
from stack.experiments.stats import mcnemar_p
from stack.experiments.variants import VARIANTS, configured_critics, parse_variants, variant_beta, variant_of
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


def test_a_variant_label_may_carry_its_own_beta():
    assert parse_variants("paper,paper@1,full") == ["paper", "paper@1", "full"]
    assert variant_beta("paper@1", 0.3) == 1.0 and variant_beta("paper", 0.3) == 0.3
    assert variant_beta("full@0.45", 0.3) == 0.45 and variant_of("paper@1") is VARIANTS["paper"]
    with pytest.raises(ValueError, match=r"variant 'paper@x': β after '@' must be a number, got 'x'"):
        parse_variants("paper@x")
    with pytest.raises(ValueError, match=r"variant 'paper@2': β must be in \[0, 1\], got 2"):
        parse_variants("paper@2")
    with pytest.raises(ValueError, match=r"unknown variant\(s\) \['papr@1'\]"):
        parse_variants("papr@1")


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
    assert "| full (best, post hoc) | 9 / 10 | 90% (60%–98%) | 0.0312 |" in text


def _sweep(out, variants, trials, model="m.pt", sets=(), perception="ideal", commit="c0ffee"):
    import json

    out.mkdir()
    report = {
        "variants": {v: {} for v in variants},
        "betas": variants,
        "worlds": [{"name": "w", "file": str(out / "worlds" / "w.yaml"), "generator_seed": 100000, "routes": ["r0"]}],
        "model": model,
        "alpha": 0.1,
        "seeds": [0],
        "timeout_s": 40.0,
        "goal_tolerance_m": 3.0,
        "trials": trials,
        "settings": {"sets": list(sets), "perception": perception},
        "perception": perception,
        "commit": commit,
    }
    (out / "results.json").write_text(json.dumps(report))
    return out


def test_summarise_with_pairs_a_later_sweep_on_the_triples_both_ran(tmp_path, capsys):
    import argparse

    from stack.experiments.nav import add_arguments, run

    parser = argparse.ArgumentParser()
    add_arguments(parser)

    def main_args(argv):
        return parser.parse_args(argv)

    first = _sweep(
        tmp_path / "a",
        ["paper", "full"],
        [_trial(f"r{i}", "paper", i < 3) for i in range(10)] + [_trial(f"r{i}", "full", i < 9) for i in range(10)],
    )
    later = _sweep(tmp_path / "b", ["paper@1"], [_trial(f"r{i}", "paper@1", i < 6) for i in range(8)])  # stopped early
    assert run(main_args(["--summarise", "--out", str(first), "--with", str(later)])) == 0
    out = capsys.readouterr().out
    assert "| variant | successes / trials |" in out and "8 triples paired across 2 sweeps" in out
    assert "| paper | 3 / 8 |" in out and "| full (best, post hoc) | 8 / 8 |" in out and "| paper@1 | 6 / 8 |" in out
    other_model = _sweep(tmp_path / "c", ["paper@1"], [], model="other.pt")
    assert run(main_args(["--summarise", "--out", str(first), "--with", str(other_model)])) == 2
    assert f"{other_model / 'results.json'} differs from {first / 'results.json'} in model" in capsys.readouterr().err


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


def test_summarise_with_refuses_other_overrides_perception_or_commit(tmp_path, capsys):
    import argparse

    from stack.experiments.nav import add_arguments, run

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    first = _sweep(
        tmp_path / "a",
        ["paper", "full"],
        [_trial(f"r{i}", "paper", i < 3) for i in range(4)] + [_trial(f"r{i}", "full", i < 4) for i in range(4)],
    )
    later = [_trial(f"r{i}", "paper@1", i < 2) for i in range(4)]

    def join(other, *extra):
        code = run(parser.parse_args(["--summarise", "--out", str(first), "--with", str(other), *extra]))
        return code, capsys.readouterr()

    code, out = join(_sweep(tmp_path / "sets", ["paper@1"], later, sets=["mppi.samples=64"]))
    assert code == 2 and out.out == ""
    err = out.err.strip()
    assert "\n" not in err and err.endswith(
        "in settings.sets (['mppi.samples=64'] vs []): its trials are not paired with those"
    )
    code, out = join(_sweep(tmp_path / "perc", ["paper@1"], later, perception="realistic"))
    assert (
        code == 2
        and "differs from" in out.err
        and "in perception, settings.perception ('realistic' vs 'ideal')" in out.err
    )
    other_commit = _sweep(tmp_path / "commit", ["paper@1"], later, commit="deadbeef")
    code, out = join(other_commit)
    assert code == 2 and "in commit (deadbeef vs c0ffee; --allow-other-commits to join)" in out.err
    code, out = join(other_commit, "--allow-other-commits")
    assert code == 0 and "| paper@1 | 2 / 4 |" in out.out and "4 triples paired across 2 sweeps" in out.out
    code, out = join(other_commit, "--allow-other-commits", "--json")
    assert code == 0 and json.loads(out.out)["commits"] == ["c0ffee", "deadbeef"]
