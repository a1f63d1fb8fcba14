"""Controller and mission parameters (configs/mppi.yaml, configs/mission.yaml) as typed dataclasses.

Pure: no middleware. Load with `load_controller_config` / `load_mission_config`; a bad value fails
with the file, the field and the reason (via `stack.config.load_dataclass`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from stack.config import NonNegFloat, NonNegInt, PosFloat, PosInt, load_dataclass
from stack.control.recovery import RecoveryConfig

DEFAULT_CRITICS: dict[str, float] = {"stage_time": 1.0, "time_to_go": 1.0}


@dataclass
class MppiConfig:
    """MPPI min-time planner (Williams et al. 2017, Alg. 2) with the paper's cost; defaults from the paper."""

    num_rollouts: PosInt = 500  # K sampled control sequences per iteration
    horizon_steps: PosInt = 100  # T steps (5 s at 20 Hz)
    dt: PosFloat = 0.05  # s, Δ: step length of the rollouts (and the control period)
    noise_std: PosFloat = 5.0  # rad/s, std of the Gaussian noise on each wheel speed
    noise_hold_steps: PosInt = 10  # each noise draw is held this many steps (1 = white noise per step)
    temperature: PosFloat = 0.3  # λ, s: lower = greedier weighting of the best rollouts
    control_cost_weight: NonNegFloat = 0.0  # γ/λ: weight of Alg. 2's λ·uᵀΣ⁻¹ε term (0 = off, 1 = textbook)
    s_default: PosFloat = 0.5  # m/s, speed assumed for the time-to-go estimate φ
    goal_tolerance: PosFloat = 1.0  # m, a rollout state this close to the goal counts as "done"
    unknown_speed: NonNegFloat = 0.0  # m/s used for unknown (negative) and out-of-map cells; >0 = optimistic
    speed_eps: PosFloat = 0.001  # m/s, floor on S in q = s·Δ/max(S, eps): large but finite cost
    wheel_speed_min: float | None = None  # rad/s; None = -max_wheel_speed (reverse allowed); 0 = no reverse
    wheel_speed_max: float | None = None  # rad/s; None = the vehicle's max_wheel_speed
    warm_start_fill: Literal["last", "zero"] = "last"  # the new last control after shifting the solution
    include_nominal_rollout: bool = False  # rollout 0 is the noise-free nominal sequence
    include_stop_rollout: bool = False  # one rollout stands still: when every motion is bad, stopping wins
    time_to_go_coarsening: int = 2  # map_time_to_go critic: field on cells this many times coarser
    primitive_grid: NonNegInt = 6  # P: P² rollouts hold constant wheel pairs on a P×P grid (0 = off)
    iterations_per_step: PosInt = 1  # MPPI refinements per control step
    num_visual_rollouts: NonNegInt = 20  # rollouts kept for visualisation (lowest cost first)
    critics: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_CRITICS))  # name → weight
    critic_params: dict[str, dict[str, Any]] = field(default_factory=dict)  # name → the critic's own parameters
    dtype: Literal["float32", "float64"] = "float32"
    device: str = "cpu"

    def validate(self) -> None:
        """Relations between fields, and the critics by name."""
        if self.primitive_grid**2 + 2 > self.num_rollouts:
            raise ValueError("primitive_grid: must have primitive_grid² + 2 <= num_rollouts")
        if (
            self.wheel_speed_min is not None
            and self.wheel_speed_max is not None
            and self.wheel_speed_min >= self.wheel_speed_max
        ):
            raise ValueError("wheel_speed_min: must be < wheel_speed_max")
        from stack.control.critics import known_critics, parse_params  # late import: critics import torch

        known = known_critics()
        for name, weight in self.critics.items():
            if name not in known:
                raise ValueError(f"critics: unknown critic '{name}' (known: {', '.join(sorted(known))})")
            if not math.isfinite(weight):
                raise ValueError(f"critics: weight of '{name}' must be finite")
        for name, params in self.critic_params.items():
            if name not in known:
                raise ValueError(f"critic_params: unknown critic '{name}' (known: {', '.join(sorted(known))})")
            try:
                parse_params(name, params)  # a bad field fails here, at start
            except ValueError as e:
                field_name = getattr(e, "field", None) or f"critic_params.{name}"
                raise ValueError(f"{field_name}: {getattr(e, 'reason', e)}") from None


@dataclass
class AStarConfig:
    """Classic baseline: A* (8-connected) on the risk-adjusted map + pure-pursuit path follower."""

    lookahead: PosFloat = 2.0  # m, pure-pursuit lookahead distance
    max_speed: PosFloat = 5.0  # m/s, cap on the cruise speed
    min_passable_speed: PosFloat = 0.1  # m/s, cells slower than this are obstacles
    inflation_radius: NonNegFloat = 1.5  # m, cells this close to an obstacle are avoided (half width + margin)
    replan_period: PosFloat = 1.0  # s, replan at least this often (and on every new map or goal)
    turn_in_place_angle: PosFloat = 1.2  # rad, heading error beyond which the vehicle turns on the spot
    goal_tolerance: PosFloat = 1.0  # m, stop within this distance of the goal
    unknown_speed: NonNegFloat = 0.0  # m/s for unknown/out-of-map cells (0 = obstacle)


@dataclass
class StaleConfig:
    """Input freshness limits: past them the controller commands zero and says why."""

    pose_timeout: PosFloat = 0.5  # s
    map_timeout: PosFloat = 2.0  # s (the paper's map arrives at 2 Hz)


@dataclass
class ControllerConfig:
    """configs/mppi.yaml: which planner drives, its parameters and the stale-input guard.

    Risk baselines (β = 0: mean speed only, β = 1: CVaR only) are not planner settings: they are the
    speed-map module's `beta`, so the same planner is compared on differently risk-adjusted maps.
    """

    planner: Literal["mppi", "astar"] = "mppi"
    rate_hz: PosFloat = 20.0  # control rate (realtime); lockstep runs once per tick
    visual_rate_hz: NonNegFloat = 2.0  # rate of the trajectory/rollout visualisation; 0 = none (benchmark trials)
    pose_topic: Literal["sim/odom", "estimation/pose"] = "sim/odom"  # the estimated pose to plan from
    stale: StaleConfig = field(default_factory=StaleConfig)
    mppi: MppiConfig = field(default_factory=MppiConfig)
    astar: AStarConfig = field(default_factory=AStarConfig)
    recovery: RecoveryConfig = field(default_factory=RecoveryConfig)  # backing out of a stall


@dataclass
class MissionConfig:
    """configs/mission.yaml: the goals to visit in order, and what counts as success or failure."""

    goals: list[tuple[float, float]] = field(default_factory=list)  # world/odom xy, m
    goal_tolerance: PosFloat = 3.0  # m, success radius
    timeout: PosFloat = 40.0  # s per goal, from the moment it becomes active
    stop_on_failure: bool = True  # False: a timed-out goal is skipped and the next one starts
    exit_when_done: bool = False  # the mission node exits (code 0) once the mission has ended
    result_file: str = ""  # write the final status and per-goal results here (JSON)

    def validate(self) -> None:
        for i, goal in enumerate(self.goals):
            if not all(math.isfinite(c) for c in goal):
                raise ValueError(f"goals: goal {i} must be finite")


def load_controller_config(
    path: str | Path | None = "mppi.yaml", overrides: dict[str, Any] | None = None
) -> ControllerConfig:
    """configs/mppi.yaml (or `path`) plus dotted overrides such as {'mppi.temperature': 0.2}."""
    return load_dataclass(ControllerConfig, path, overrides)


def load_mission_config(
    path: str | Path | None = "mission.yaml", overrides: dict[str, Any] | None = None
) -> MissionConfig:
    """configs/mission.yaml (or `path`) plus dotted overrides such as {'timeout': 60}."""
    return load_dataclass(MissionConfig, path, overrides)
