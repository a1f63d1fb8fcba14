"""Stall hazard: learned from the estimator's stalls in logs, carried in the model file, turned into map
layers, and the path-risk critic 1 − exp(−Σ λ·Δs) against hand computations."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
import torch

from stack.config import ConfigError, VehicleGeometry
from stack.control.config import MppiConfig, load_controller_config
from stack.control.costs import RolloutBatch, SpeedMapLookup, goal_activity
from stack.control.critics import CriticSet, PlanningInputs
from stack.control.dynamics import DiffDriveModel
from stack.msgs import bushwhack_pb2 as bw
from stack.msgs import encoding_for
from stack.record.writer import LogWriter
from stack.runtime.wire import Header
from stack.speedmap.hazard import StallHazard, stall_hazard_from_logs
from stack.speedmap.mapbuilder import SpeedMapBuilder
from stack.speedmap.model import ModelFileError, SpeedModel

GEOMETRY = VehicleGeometry(wheel_radius=0.3, track_width=1.1, max_wheel_speed=16.67)
DT = 0.05


def hazard_critics(mode: str = "expected", weight: float = 1.0, **params) -> CriticSet:
    config = MppiConfig(critics={"stall_hazard": weight}, critic_params={"stall_hazard": {"mode": mode, **params}})
    return CriticSet(config, torch.float64)


def straight_batch(wheel: float, steps: int, hazard: np.ndarray, goal=(200.0, 0.5), tolerance: float = 1.0):
    """Rollouts from (0.5, 0.5) east at wheel speeds `wheel` (N,) on a 1 m grid 2 × 200; hazard K×2×200."""
    wheels = torch.as_tensor(np.repeat(np.asarray(wheel, float)[:, None, None], steps, 1).repeat(2, 2))
    traj = DiffDriveModel(GEOMETRY).rollout(torch.tensor([0.5, 0.5, 0.0], dtype=torch.float64), wheels, DT)
    speeds = np.full(hazard.shape, 2.0)
    lookup = SpeedMapLookup(speeds, (0.0, 0.0), 1.0, 5.0, dtype=torch.float64)
    stage, terminal = goal_activity(traj, goal[0], goal[1], tolerance)
    batch = RolloutBatch(
        traj=traj,
        wheels=wheels,
        dt=DT,
        goal_x=goal[0],
        goal_y=goal[1],
        stage_active=stage,
        terminal_active=terminal,
        speed_map=lookup,
        s_default=0.5,
    )
    inputs = PlanningInputs(lookup, speeds, (0.0, 0.0), 1.0, 5.0, goal, {"stall_hazard": hazard})
    return batch, inputs


def test_path_risk_is_one_minus_exp_of_the_summed_hazard_times_distance():
    layers = 10
    hazard = np.zeros((layers, 2, 200))
    hazard[:, :, 5:10] = 0.02  # a risky strip at x 5–10 m: 0.02 stalls per metre
    hazard[:, :, 10:] = 0.001
    hazard[6, :, 5:10] = 0.05  # ... 0.05 at commanded speeds 3.0–3.5 m/s (layer 6)
    wheel = np.array([10.0, 5.0])  # 3 m/s (layer 6) and 1.5 m/s (layer 3)
    batch, inputs = straight_batch(wheel, steps=100, hazard=hazard)
    critics = hazard_critics(failure_cost_s=30.0, weight=2.0)
    critics.update(inputs)
    x = batch.traj.x.numpy()  # position after each step (N, T)
    expected = []
    for n, speed in enumerate(0.3 * wheel):
        cell = np.floor(x[n]).astype(int)  # the cell each step arrives in
        lam = hazard[int(speed / 0.5), 0, cell]
        exposure = (lam * speed * DT).sum()  # Σ λ·Δs
        expected.append(2.0 * 30.0 * (1.0 - math.exp(-exposure)))
    np.testing.assert_allclose(critics.cost(batch).numpy(), expected, rtol=1e-9)
    # by hand for the 3 m/s rollout: 15 m in 5 s; 5 m of strip at 0.05 (0.25) + 5.5 m beyond at 0.001
    assert expected[0] == pytest.approx(60.0 * (1 - math.exp(-(0.25 + 0.0055))), rel=0.02)


def test_exposure_stops_at_the_goal_and_the_chance_constraint_charges_only_beyond_delta():
    hazard = np.full((10, 2, 200), 0.01)
    batch, inputs = straight_batch(np.array([10.0]), steps=100, hazard=hazard, goal=(6.0, 0.5), tolerance=0.5)
    expected_probability = None
    critic = hazard_critics().get("stall_hazard")
    critic.update(inputs)
    x = batch.traj.states()[0, :, 0].numpy()
    first_done = int(np.argmax(np.abs(x - 6.0) <= 0.5))  # steps 0..first_done−1 count
    expected_probability = 1 - math.exp(-0.01 * 3.0 * DT * first_done)
    assert critic.probability(batch).item() == pytest.approx(expected_probability, rel=1e-9)
    loose = hazard_critics("chance", delta=0.1, violation_cost_s=100.0)
    loose.update(inputs)
    assert loose.cost(batch).item() == 0.0  # P ≈ 0.053 is within δ = 0.1
    tight = hazard_critics("chance", delta=0.02, violation_cost_s=100.0)
    tight.update(inputs)
    excess = (expected_probability - 0.02) / (1 - 0.02)
    assert tight.cost(batch).item() == pytest.approx(100.0 * (1 + excess), rel=1e-9)


def test_without_hazard_layers_the_critic_costs_nothing_and_bad_params_fail_at_load():
    batch, inputs = straight_batch(np.array([10.0, 3.0]), steps=20, hazard=np.zeros((10, 2, 200)))
    inputs.extra_layers.clear()
    critics = hazard_critics()
    critics.update(inputs)
    assert critics.cost(batch).tolist() == [0.0, 0.0]
    with pytest.raises(ConfigError, match=r"critic_params\.stall_hazard\.delta.*must be in \(0, 1\)"):
        load_controller_config(overrides={"mppi.critic_params": {"stall_hazard": {"mode": "chance", "delta": 1.5}}})
    with pytest.raises(ConfigError, match="unknown critic 'stall_hazzard'"):
        load_controller_config(overrides={"mppi.critics.stall_hazzard": 1.0})


def write_log(path, speed_rows, state_rows) -> None:
    """An MCAP log with sim/speed tuples (stamp, commanded, class name) and estimation/state rows
    (stamp, forward speed, stall_count), as the recorder writes them."""
    items = []
    for stamp, cmd, name in speed_rows:
        payload = bw.SpeedSample(
            stamp_ns=stamp,
            commanded_speed=cmd,
            realized_speed=99.0,
            terrain_name=name,
            terrain_class=["dirt", "vegetation"].index(name),
        ).SerializeToString()
        items.append(("bw/r/sim/speed", encoding_for("bushwhack.SpeedSample"), Header(stamp, 1, 1), stamp, payload))
    for stamp, speed, count in state_rows:
        payload = bw.EstimatorState(stamp_ns=stamp, forward_speed=speed, stall_count=count).SerializeToString()
        items.append(
            ("bw/r/estimation/state", encoding_for("bushwhack.EstimatorState"), Header(stamp, 1, 2), stamp, payload)
        )
    items.sort(key=lambda item: item[3])
    writer = LogWriter(path)
    writer.write_batch(items)
    writer.close()


def test_hazard_from_a_log_counts_the_estimators_metres_and_stalls(tmp_path):
    s = 1_000_000_000
    # 0–10 s: dirt at 2.2 m/s commanded (bin 4); 10–20 s: vegetation at 1.2 (bin 2), a stall at 15 s
    speed_rows = [(t * s // 10, 2.2 if t < 100 else 1.2, "dirt" if t < 100 else "vegetation") for t in range(200)]
    state_rows = []
    for t in range(1, 400):  # 20 Hz estimator states
        stamp = t * s // 20
        speed = 2.0 if stamp < 10 * s else (1.0 if stamp < 15 * s else 0.0)
        state_rows.append((stamp, speed, 1 if stamp >= 15 * s else 0))
    write_log(tmp_path / "a.mcap", speed_rows, state_rows)
    write_log(tmp_path / "b.mcap", speed_rows, [])  # no estimator: contributes nothing
    edges = np.linspace(0.0, 5.0, 11)
    hazard = stall_hazard_from_logs([tmp_path / "a.mcap", tmp_path / "b.mcap"], ["dirt", "vegetation"], edges)
    metres, stalls = np.array(hazard.metres), np.array(hazard.stalls)
    # dirt: states at 0.05..9.95 s at 2 m/s (the first has no predecessor) → 198 × 0.1 m
    assert metres[0, 4] == pytest.approx(198 * 0.1) and metres[0].sum() == pytest.approx(metres[0, 4])
    # vegetation: 10.0..14.95 s at 1 m/s → 100 × 0.05 m; stopped after
    assert metres[1, 2] == pytest.approx(100 * 0.05) and metres[1].sum() == pytest.approx(metres[1, 2])
    assert stalls.tolist() == [[0] * 10, [0, 0, 1] + [0] * 7] and hazard.sources == ["a.mcap"]
    rate = hazard.rate()
    assert rate[1, 2] == pytest.approx((1 + 0.5) / (5.0 + 500.0))
    assert rate[0, 4] == pytest.approx(0.5 / (19.8 + 500.0)) and rate[0, 0] == pytest.approx(0.5 / 500.0)
    assert stall_hazard_from_logs([tmp_path / "b.mcap"], ["dirt", "vegetation"], edges) is None


def test_model_file_carries_the_hazard_model_show_prints_it_and_the_map_has_its_layers(tmp_path):
    hazard = StallHazard(
        ["dirt", "vegetation"], list(np.linspace(0, 5, 11)), [[100.0] * 10, [50.0] * 10], [[0] * 10, [0] * 5 + [2] * 5]
    )
    path = SpeedModel(["dirt", "vegetation"], seed=0, stall_hazard=hazard).save(tmp_path / "m.pt")
    loaded = SpeedModel.load(path)
    np.testing.assert_allclose(loaded.stall_hazard.rate(), hazard.rate())
    res = subprocess.run(
        [sys.executable, "-m", "stack.cli", "model", "show", str(path), "--no-figure"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 0, res.stderr
    assert "stall hazard (stalls per 100 m" in res.stdout
    assert "4.5-5.0" in res.stdout and f"{100 * 2.5 / 550:.3f} ( 2/    50 m)" in res.stdout
    builder = SpeedMapBuilder(loaded, 0.1, 0.5, num_layers=10)
    labels = np.array([[0, 1], [-1, 1]])
    result = builder.build_from_labels(labels, class_lut=np.array([0, builder.ood_column]))  # 1 → never seen
    rate = hazard.rate()
    np.testing.assert_allclose(result.hazard[:, 0, 0], rate[0], rtol=1e-6)
    np.testing.assert_allclose(result.hazard[:, 0, 1], rate.max(axis=0), rtol=1e-6)  # unseen: the worst class
    assert (result.hazard[:, 1, 0] == -1).all()  # unknown cell
    broken = torch.load(path, weights_only=True)
    broken["stall_hazard"]["stalls"] = [[0] * 10]
    torch.save(broken, tmp_path / "bad.pt")
    with pytest.raises(ModelFileError, match=r"bad\.pt: stall_hazard: metres and stalls must be \[2\]\[10\]"):
        SpeedModel.load(tmp_path / "bad.pt")
