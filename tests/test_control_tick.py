"""The controller's cheaper tick (issue 17): the same numbers as before from less work.

Lookup tables built in float32 carry the bits of the float64 route; held noise by expand+reshape is
repeat_interleave; the speed map decodes in one copy, and its hazard layers only for a critic that reads them.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch

from stack.config import load_vehicle_geometry
from stack.control.config import load_controller_config
from stack.control.costs import SpeedMapLookup, goal_activity
from stack.control.dynamics import DiffDriveModel
from stack.control.mppi import MppiController, hold_knots
from stack.msgs.grid import grid_to_msg, msg_to_grid
from stack.msgs.layers import (
    hazard_field_names,
    layer_field_names,
    msg_to_speed_map,
    msg_to_speed_map_with_hazard,
    speed_map_to_msg,
)

GEOMETRY = load_vehicle_geometry()
K, H, W, RES, S_MAX = 10, 40, 50, 0.4, 5.0
START, GOAL = (2.0, 2.0, 0.3), (15.0, 11.0)


def float64_route_tables(speeds: np.ndarray, unknown_speed: float, speed_eps: float) -> tuple[np.ndarray, np.ndarray]:
    """The lookup tables as SpeedMapLookup built them before issue 17: all in float64, cast at the end."""
    s = torch.from_numpy(np.array(speeds, np.float64))
    known = torch.isfinite(s) & (s >= 0)
    s = torch.where(known, s, torch.full_like(s, unknown_speed))
    padded = torch.nn.functional.pad(s, (1, 1, 1, 1), value=float(unknown_speed))
    inverse = 1.0 / padded.clamp_min(speed_eps)
    return padded.reshape(-1).float().numpy(), inverse.reshape(-1).float().numpy()


def awkward_map(seed: int, speed_eps: float) -> np.ndarray:
    """K×H×W float32 speeds: random over [0, s_max], unknown (−1, NaN, inf) cells, zeros, and values
    one float32 step either side of eps (where the floor decides)."""
    rng = np.random.default_rng(seed)
    speeds = rng.uniform(0.0, S_MAX, (K, H, W)).astype(np.float32)
    eps32 = np.float32(speed_eps)
    special = [0.0, -1.0, np.nan, np.inf, eps32, np.nextafter(eps32, np.float32(0)), np.nextafter(eps32, np.float32(9))]
    cells = rng.integers(0, K * H * W, (len(special), 50))
    for value, where in zip(special, cells):
        speeds.reshape(-1)[where] = value
    return speeds


@pytest.mark.parametrize("speed_eps", [0.001, 0.05, 0.1])  # float32(eps) above, below and above eps
@pytest.mark.parametrize("unknown_speed", [0.0, 0.3])  # 0.3 is not a float32 number
def test_float32_tables_have_the_bits_of_the_float64_route(speed_eps, unknown_speed):
    speeds = awkward_map(int(speed_eps * 1000), speed_eps)
    lookup = SpeedMapLookup(
        speeds, (0.0, 0.0), RES, S_MAX, unknown_speed=unknown_speed, speed_eps=speed_eps, dtype=torch.float32
    )
    speed_table, inverse_table = float64_route_tables(speeds, unknown_speed, speed_eps)
    np.testing.assert_array_equal(lookup.speed_flat.numpy(), speed_table)
    np.testing.assert_array_equal(lookup.inverse_speed_flat.numpy(), inverse_table)
    assert lookup.speed_flat.dtype == lookup.inverse_speed_flat.dtype == torch.float32


def test_a_read_only_float32_map_is_used_without_a_copy_or_a_warning():
    speeds = awkward_map(3, 0.001)
    frozen = np.frombuffer(speeds.tobytes(), dtype=np.float32).reshape(speeds.shape)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        lookup = SpeedMapLookup(frozen, (0.0, 0.0), RES, S_MAX)
    np.testing.assert_array_equal(lookup.inverse_speed_flat.numpy(), float64_route_tables(speeds, 0.0, 0.001)[1])
    np.testing.assert_array_equal(frozen, speeds, strict=True)  # the map itself is left as it was


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize(("knots", "hold", "width"), [(7, 1, 2), (7, 3, 2), (7, 10, 2), (1, 10, 2), (7, 3, 3)])
def test_held_noise_by_a_broadcast_copy_is_repeat_interleave(knots, hold, width, dtype):
    draws = torch.randn((50, knots, width), generator=torch.Generator().manual_seed(hold), dtype=dtype)
    held = hold_knots(draws, hold)
    assert held.shape == (50, knots * hold, width) and held.dtype == dtype and held.is_contiguous()
    assert torch.equal(held, draws.repeat_interleave(hold, dim=1))
    before = draws.clone()
    held.add_(1.0)  # its own memory (MPPI adds the nominal controls in place), the draws unchanged
    assert torch.equal(held, before.repeat_interleave(hold, dim=1) + 1.0) and torch.equal(draws, before)


def controller(**critics) -> MppiController:
    config = load_controller_config().mppi
    config.critics = {**config.critics, **critics}
    result = MppiController(config, GEOMETRY, seed=7)
    result.set_goal(GOAL)
    return result


def drive(planner: MppiController, steps: int = 8) -> list[tuple[float, float]]:
    """Commands of `steps` ticks from START, moving the start along the commands' rough direction."""
    state = np.array(START)
    commands = []
    for _ in range(steps):
        command = planner.command(state)
        commands.append(command.wheels)
        state = state + np.array([0.05, 0.03, 0.0])
    return commands


def test_rollouts_are_bit_identical_to_the_float64_table_route():
    """A float32 map builds its tables in float32; the same map as float64 takes the old float64 route."""
    speeds = np.clip(awkward_map(5, 0.001), -1.0, S_MAX)
    speeds[~np.isfinite(speeds)] = -1.0
    fast, old_route = controller(), controller()
    fast.set_map(speeds, (0.0, 0.0), RES, S_MAX)
    old_route.set_map(speeds.astype(np.float64), (0.0, 0.0), RES, S_MAX)
    assert drive(fast) == drive(old_route)
    assert np.array_equal(fast.rollout_costs_last(), old_route.rollout_costs_last())


def speed_map_message(hazard_value: float = 0.02) -> tuple[np.ndarray, np.ndarray, np.ndarray, object]:
    rng = np.random.default_rng(11)
    layers = rng.uniform(-1.0, S_MAX, (K, H, W)).astype(np.float32)
    hazard = rng.uniform(0.0, 2 * hazard_value, (K, H, W)).astype(np.float32)
    ood = rng.integers(0, 3, (H, W)).astype(np.uint8)
    return layers, hazard, ood, speed_map_to_msg(layers, S_MAX, (-3.0, 1.5), RES, ood=ood, hazard=hazard)


def test_speed_map_decodes_to_the_values_sent_and_skips_the_hazard_on_request():
    layers, hazard, ood, msg = speed_map_message()
    got, s_max, origin, resolution, got_ood, got_hazard = msg_to_speed_map_with_hazard(msg)
    assert (s_max, origin, resolution) == (S_MAX, (-3.0, 1.5), RES)
    np.testing.assert_array_equal(got, layers, strict=True)
    np.testing.assert_array_equal(got_hazard, hazard, strict=True)
    np.testing.assert_array_equal(got_ood, ood, strict=True)
    assert got.flags.c_contiguous and got.flags.writeable
    skipped = msg_to_speed_map_with_hazard(msg, hazard=False)
    assert skipped[5] is None
    np.testing.assert_array_equal(skipped[0], layers, strict=True)
    plain = msg_to_speed_map(msg)
    assert len(plain) == 5
    np.testing.assert_array_equal(plain[0], layers, strict=True)


def test_layers_packed_otherwise_decode_field_by_field_to_the_same_values():
    layers, _, ood, _ = speed_map_message()
    names = layer_field_names(K, S_MAX)
    float64_layer = {name: layers[k].astype(np.float64) if k == 3 else layers[k] for k, name in enumerate(names)}
    split = dict(zip(names[:4], layers[:4]))
    split["ood"] = ood  # a field between the layers
    split.update(zip(names[4:], layers[4:]))
    for given in (float64_layer, split):
        msg = grid_to_msg(given, (0.0, 0.0), RES)
        got = msg_to_speed_map_with_hazard(msg)[0]
        np.testing.assert_array_equal(got, layers, strict=True)
        by_field, _, _ = msg_to_grid(msg)
        np.testing.assert_array_equal(got, np.stack([by_field[n] for n in names]).astype(np.float32))


def test_bad_hazard_fields_are_rejected_when_read_and_a_wrong_count_always():
    layers, hazard, _, _ = speed_map_message()
    hazard[2, 5, 5] = np.nan
    msg = speed_map_to_msg(layers, S_MAX, (0.0, 0.0), RES, hazard=hazard)
    with pytest.raises(ValueError, match="hazard fields: 10 finite layers like the 10 speed layers expected"):
        msg_to_speed_map_with_hazard(msg)
    assert msg_to_speed_map_with_hazard(msg, hazard=False)[5] is None  # not read, not judged
    fields = {name: layers[k] for k, name in enumerate(layer_field_names(K, S_MAX))}
    fields[hazard_field_names(K, S_MAX)[0]] = hazard[0]
    short = grid_to_msg(fields, (0.0, 0.0), RES)
    for read in (True, False):
        with pytest.raises(ValueError, match="hazard fields: 1 finite layers like the 10 speed layers expected"):
            msg_to_speed_map_with_hazard(short, hazard=read)


def test_only_a_critic_that_reads_the_hazard_makes_the_planner_ask_for_it():
    assert controller().extra_layers_read == frozenset()  # shipped config: stall_hazard weight 0
    assert controller(stall_hazard=1.0).extra_layers_read == frozenset({"stall_hazard"})


@pytest.mark.parametrize("weight", [0.0, 1.0])
def test_decoding_the_hazard_only_when_read_plans_as_decoding_it_always(weight):
    """The node's decode (set_map_from_msg: hazard only if the planner reads it) against every layer given."""
    layers, hazard, _, msg = speed_map_message(hazard_value=0.2)
    layers = np.maximum(layers, 0.5)  # open ground, so the hazard is what differs between rollouts
    msg = speed_map_to_msg(layers, S_MAX, (0.0, 0.0), RES, hazard=hazard)
    lazy, eager = controller(stall_hazard=weight), controller(stall_hazard=weight)
    lazy.set_map_from_msg(msg)  # what the node does
    assert set(lazy.inputs.extra_layers) == ({"stall_hazard"} if weight > 0 else set())
    eager.set_map(layers, (0.0, 0.0), RES, S_MAX, {"stall_hazard": hazard})
    assert drive(lazy) == drive(eager)
    assert np.array_equal(lazy.rollout_costs_last(), eager.rollout_costs_last())


def test_grid_checks_without_numpy_accept_and_refuse_what_they_did():
    """msg_to_cells tests pose and cell size with plain floats, as np.allclose/np.isclose did."""
    _, _, _, msg = speed_map_message()
    for size_y, accepted in ((RES, True), (RES + 1e-7, True), (RES * 1.001, False), (float("nan"), False)):
        msg.cell_size.y = size_y
        assert np.isclose(msg.cell_size.x, msg.cell_size.y) == accepted  # the rule as it was
        if accepted:
            assert msg_to_grid(msg)[2] == pytest.approx(RES)
        else:
            with pytest.raises(ValueError, match="grid cells must be square and positive"):
                msg_to_grid(msg)
    msg.cell_size.y = RES
    for tilt, accepted in ((5e-10, True), (1e-6, False), (float("nan"), False)):
        msg.pose.orientation.z = tilt
        if accepted:
            msg_to_speed_map(msg)
        else:
            with pytest.raises(ValueError, match="grid pose must be axis-aligned"):
                msg_to_speed_map(msg)


def test_goal_activity_in_reach_but_missed_by_all_and_reached_by_some():
    """Rollouts east from the origin, both wheels at 5 rad/s for 5 s: a goal 7 m north is within reach
    and missed by all (all active: the shortcut); one 6 m east is reached on the way by every rollout."""
    wheels = torch.full((3, 100, 2), 5.0, dtype=torch.float64)
    traj = DiffDriveModel(GEOMETRY).rollout(torch.zeros(3, dtype=torch.float64), wheels, 0.05)
    stage, terminal = goal_activity(traj, 0.0, 7.0, 1.0, max_travel=7.5)
    assert bool(stage.all()) and bool(terminal.all()) and stage.shape == (3, 100) and terminal.shape == (3,)
    stage, terminal = goal_activity(traj, 6.0, 0.0, 1.0, max_travel=7.5)
    first_near = int(np.argmax(np.abs(traj.x[0].numpy() - 6.0) <= 1.0))  # index of x_{t+1} within 1 m
    assert stage[0].tolist() == [True] * (first_near + 1) + [False] * (99 - first_near)
    assert not bool(terminal.any())
