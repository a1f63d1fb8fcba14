"""`bushwhack bench mppi`: one MPPI iteration, ours vs pytorch_mppi 0.9.1, on the identical problem.

Identical problem: the same diff-drive Euler model on wheel speeds, the same paper cost (stage time
s·Δ/S(M, p, s) and time-to-go ‖p_goal − p_T‖/s_default, both latched off once the goal is reached),
the same K×H×W speed map and lookup, the same Gaussian noise (σ = 5 rad/s per wheel, white), the same
wheel limits, temperature and Williams' λ·uᵀΣ⁻¹ε term. pytorch_mppi steps time in a Python loop
(its design); ours integrates the horizon with cumulative sums in one batch. The benchmark first checks
that both compute the same rollout costs for the same sampled controls, then times `command()` of each
(one iteration incl. sampling, rollout, cost, update and shift) and reports medians and the ratio.
A last column times what the control node does on a new speed map, then one iteration, with the
shipped config: decode the map message (K speed and K stall-hazard layers), check it, set_map, command.

pytorch_mppi is not a project dependency: `pip install pytorch_mppi==0.9.1` to compare; without it
only our controller is timed.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Callable
from dataclasses import replace
from types import ModuleType
from typing import Any

import numpy as np
import torch

from stack.config import VehicleGeometry, load_vehicle_geometry
from stack.control.config import MppiConfig, load_controller_config
from stack.control.costs import SpeedMapLookup
from stack.control.dynamics import DiffDriveModel
from stack.control.mppi import MppiController
from stack.msgs.layers import speed_map_to_msg

INSTALL_HINT = "pip install pytorch_mppi==0.9.1"
MAP_LAYERS, MAP_CELLS, MAP_RESOLUTION, MAP_S_MAX = 10, 100, 0.4, 5.0  # the paper's 10-layer 100×100 map
START = (5.0, 5.0, 0.3)
GOAL = (20.0, 14.0)  # 17.5 m away: within the 5 s reach, so the goal latch is exercised


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of `bushwhack bench mppi`."""
    parser.add_argument(
        "--sizes", default="500x100,2000x56", help="comma-separated ROLLOUTSxSTEPS problem sizes (default: paper, Nav2)"
    )
    parser.add_argument("--repeats", type=int, default=30, help="timed iterations per size and solver")
    parser.add_argument("--warmup", type=int, default=3, help="untimed iterations first")
    parser.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch intra-op threads (0 = leave as is); 1 suits these sizes and leaves the "
        "other core to the rest of the stack",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--config", default="mppi.yaml", help="controller config (its mppi section)")
    parser.add_argument("--no-reference", action="store_true", help="time ours only, skip pytorch_mppi")
    parser.add_argument("--json", action="store_true", help="print the results as JSON")


def benchmark_map(seed: int) -> np.ndarray:
    """A K×H×W risk-adjusted map: dirt with vegetation patches, a few zero-speed and unknown cells."""
    rng = np.random.default_rng(seed)
    commanded = (np.arange(MAP_LAYERS) + 0.5) / MAP_LAYERS * MAP_S_MAX
    patches = rng.random((MAP_CELLS // 10, MAP_CELLS // 10)).repeat(10, 0).repeat(10, 1)
    factor = np.where(patches < 0.6, 0.8, 0.35)  # dirt vs vegetation
    speed_map = (commanded[:, None, None] * factor[None]).astype(np.float32)
    speed_map[:, rng.random((MAP_CELLS, MAP_CELLS)) < 0.02] = 0.0
    speed_map[:, rng.random((MAP_CELLS, MAP_CELLS)) < 0.02] = -1.0
    return speed_map


def reference_problem(
    config: MppiConfig, geometry: VehicleGeometry, lookup: SpeedMapLookup, goal: tuple[float, float]
) -> tuple[Callable, Callable, Callable]:
    """pytorch_mppi callbacks for the same problem; state (x, y, yaw, done) with done = done(x_{0:t})."""
    model = DiffDriveModel(geometry)
    dt, tolerance_sq = config.dt, config.goal_tolerance**2
    gx, gy = goal

    def dynamics(state: torch.Tensor, wheels: torch.Tensor) -> torch.Tensor:
        x, y, yaw, done = state[:, 0], state[:, 1], state[:, 2], state[:, 3]
        v, omega = model.body_velocity(wheels)
        near = ((x - gx) ** 2 + (y - gy) ** 2 <= tolerance_sq).to(state.dtype)
        return torch.stack(
            [x + v * torch.cos(yaw) * dt, y + v * torch.sin(yaw) * dt, yaw + omega * dt, torch.maximum(done, near)],
            dim=1,
        )

    def running_cost(next_state: torch.Tensor, wheels: torch.Tensor) -> torch.Tensor:
        v, _ = model.body_velocity(wheels)
        speed = v.abs()
        inverse = lookup.inverse_speed(next_state[:, 0], next_state[:, 1], speed)
        return speed * dt * inverse * (1.0 - next_state[:, 3])

    def terminal_cost(states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        last = states[..., -1, :]
        near = ((last[..., 0] - gx) ** 2 + (last[..., 1] - gy) ** 2 <= tolerance_sq).to(last.dtype)
        active = 1.0 - torch.maximum(last[..., 3], near)
        return torch.hypot(last[..., 0] - gx, last[..., 1] - gy) / config.s_default * active

    return dynamics, running_cost, terminal_cost


def _time_interleaved(solvers: dict[str, Callable[[], Any]], repeats: int, warmup: int) -> dict[str, dict]:
    """Median and min (ms) per solver, calls interleaved so background load hits every solver alike."""
    for _ in range(warmup):
        for fn in solvers.values():
            fn()
    samples: dict[str, list[float]] = {name: [] for name in solvers}
    for _ in range(repeats):
        for name, fn in solvers.items():
            start = time.perf_counter()
            fn()
            samples[name].append((time.perf_counter() - start) * 1e3)
    return {name: {"median_ms": statistics.median(v), "min_ms": min(v)} for name, v in samples.items()}


def run_size(rollouts: int, steps: int, args: argparse.Namespace, reference: Any | None) -> dict[str, Any]:
    """Time ours (identical problem, and the shipped sampling extras) and pytorch_mppi at one size."""
    geometry = load_vehicle_geometry()
    shipped = replace(load_controller_config(args.config).mppi, num_rollouts=rollouts, horizon_steps=steps)
    same = replace(
        shipped,
        noise_hold_steps=1,
        primitive_grid=0,
        include_nominal_rollout=False,
        include_stop_rollout=False,
        control_cost_weight=1.0,
        critics={"stage_time": 1.0, "time_to_go": 1.0},
        iterations_per_step=1,
    )
    speed_map = benchmark_map(args.seed)
    state = np.array(START)
    result: dict[str, Any] = {"rollouts": rollouts, "steps": steps}

    def ours(config: MppiConfig) -> MppiController:
        controller = MppiController(config, geometry, seed=args.seed)
        controller.set_map(speed_map, (0.0, 0.0), MAP_RESOLUTION, MAP_S_MAX)
        controller.set_goal(GOAL)
        return controller

    controller = ours(same)
    extras = ours(shipped)
    remapped = ours(shipped)
    hazard = np.full(speed_map.shape, 0.01, dtype=np.float32)  # stalls per m, as a model with a hazard sends
    map_msg = speed_map_to_msg(speed_map, MAP_S_MAX, (0.0, 0.0), MAP_RESOLUTION, hazard=hazard)

    def new_map_and_iteration() -> None:
        remapped.set_map_from_msg(map_msg)
        remapped.command(state)

    solvers: dict[str, Callable[[], Any]] = {
        "ours": lambda: controller.command(state),
        "ours_shipped_config": lambda: extras.command(state),
        "ours_new_map": new_map_and_iteration,
    }
    if reference is not None:
        assert controller.speed_map is not None
        dynamics, running_cost, terminal_cost = reference_problem(same, geometry, controller.speed_map, GOAL)
        sigma = torch.eye(2, dtype=controller.dtype) * same.noise_std**2
        torch.manual_seed(args.seed)
        limits = {
            name: torch.full((2,), value, dtype=controller.dtype)
            for name, value in (("u_min", controller.wheel_min), ("u_max", controller.wheel_max))
        }
        solver = reference.MPPI(
            dynamics,
            running_cost,
            nx=4,
            noise_sigma=sigma,
            num_samples=rollouts,
            horizon=steps,
            device="cpu",
            terminal_state_cost=terminal_cost,
            lambda_=same.temperature,
            U_init=torch.zeros((steps, 2), dtype=controller.dtype),
            **limits,
        )
        reference_state = torch.tensor([*START, 0.0], dtype=controller.dtype)
        # Same problem check: both cost functions on the same sampled controls.
        generator = torch.Generator().manual_seed(1)
        wheels = (
            torch.randn((rollouts, steps, 2), generator=generator, dtype=controller.dtype) * same.noise_std + 6.0
        ).clamp(controller.wheel_min, controller.wheel_max)
        start = torch.tensor(START, dtype=controller.dtype)
        ours_cost = controller.rollout_costs(controller.model.rollout(start, wheels, same.dt), wheels)
        solver.state = reference_state
        reference_cost, _, _ = solver._compute_rollout_costs(wheels)
        difference = (ours_cost - reference_cost).abs() / reference_cost.abs().clamp_min(1.0)
        result["cost_max_rel_diff"] = float(difference.max())
        solvers["pytorch_mppi"] = lambda: solver.command(reference_state)
    for name, timing in _time_interleaved(solvers, args.repeats, args.warmup).items():
        result[f"{name}_ms"] = timing["median_ms"]
        result[f"{name}_min_ms"] = timing["min_ms"]
    if reference is not None:
        result["speedup"] = result["pytorch_mppi_ms"] / result["ours_ms"]
    return result


def _parse_sizes(text: str) -> list[tuple[int, int]]:
    sizes = []
    for item in text.split(","):
        rollouts, _, steps = item.strip().lower().partition("x")
        if not rollouts.isdigit() or not steps.isdigit():
            raise ValueError(f"--sizes: '{item}' is not ROLLOUTSxSTEPS")
        sizes.append((int(rollouts), int(steps)))
    return sizes


def run(args: argparse.Namespace) -> int:
    """Run the benchmark; print a table (or JSON). Returns the process exit code."""
    try:
        sizes = _parse_sizes(args.sizes)
    except ValueError as e:
        print(f"error: {e}")
        return 2
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    reference: ModuleType | None = None
    note = ""
    if not args.no_reference:
        try:
            import pytorch_mppi

            reference = pytorch_mppi
        except ImportError:
            note = f"pytorch_mppi not installed: timing ours only (to compare: {INSTALL_HINT})"
    results = [run_size(rollouts, steps, args, reference) for rollouts, steps in sizes]
    meta = {
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "repeats": args.repeats,
        "reference": getattr(reference, "__version__", "0.9.1" if reference else None),
        "note": note,
    }
    if args.json:
        print(json.dumps({"meta": meta, "results": results}, indent=2))
        return 0
    print(f"MPPI iteration, median of {args.repeats} (torch {meta['torch']}, {meta['threads']} threads)")
    header = (
        f"{'rollouts x steps':>17} {'ours ms':>9} {'pytorch_mppi ms':>16} {'speedup':>8} "
        f"{'cost rel diff':>14} {'ours shipped cfg ms':>20} {'new map + iteration ms':>23}"
    )
    print(header)
    for r in results:
        ref = (
            f"{r['pytorch_mppi_ms']:16.2f} {r['speedup']:7.1f}x {r['cost_max_rel_diff']:14.1e}"
            if "pytorch_mppi_ms" in r
            else f"{'-':>16} {'-':>8} {'-':>14}"
        )
        print(
            f"{r['rollouts']:>8} x {r['steps']:<6} {r['ours_ms']:9.2f} {ref} {r['ours_shipped_config_ms']:20.2f} "
            f"{r['ours_new_map_ms']:23.2f}"
        )
    if note:
        print(note)
    print(
        "ours: identical problem (white noise, paper cost, Williams control term); "
        "shipped cfg: configs/mppi.yaml sampling (held noise, primitives); new map: the control node's "
        "decode + check + set_map of a 10-layer map with hazard layers, then one shipped-config iteration"
    )
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args())


if __name__ == "__main__":
    raise SystemExit(main())
