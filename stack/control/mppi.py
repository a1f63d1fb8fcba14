"""MPPI min-time controller (Williams et al. 2017, Algorithm 2) on a risk-adjusted speed map. Pure torch.

One iteration, all rollouts and time steps in one batch:
  1. sample ε ~ N(0, σ²) of shape (K, T, 2); controls V = clamp(U + ε) to the wheel limits;
  2. roll out the diff-drive model with cumulative sums (dynamics.DiffDriveModel.rollout);
  3. cost every rollout with the configured critics (stack/control/critics/: the paper's stage time +
     time-to-go, and any others the config names);
  4. weights w = softmax(−C/λ); U ← clamp(U + Σ_k w_k ε_k).
The first control is applied and U is shifted one step as the next warm start.

Sampling extras (configs/mppi.yaml): `noise_hold_steps` holds each draw for several steps (same per-step
σ, more coherent exploration); `primitive_grid` replaces a few samples by constant forward wheel pairs
(straights and arcs), which pull the solution out of the standing-still local minimum of the min-time
cost; `include_nominal_rollout` / `include_stop_rollout` add the noise-free and the zero sequence.
With all of them off (hold 1, grid 0) this is plain Algorithm 2 with white noise.
"""

from __future__ import annotations

import numpy as np
import torch

from stack.config import VehicleGeometry
from stack.control.config import MppiConfig, StaleConfig
from stack.control.costs import RolloutBatch, SpeedMapLookup, goal_activity
from stack.control.critics import CriticSet, PlanningInputs
from stack.control.dynamics import DiffDriveModel, Trajectories
from stack.control.interface import Command, ControllerBase, ControlStatus

# A (left, right) draw seen as one element twice as wide, so a held copy moves whole draws: torch's
# broadcast copy over rows of two floats is about ten times slower (0.1 vs 1.1 ms CPU for 500 × 100 steps).
_PAIR_DTYPE = {torch.float32: torch.int64, torch.float64: torch.complex128}


def hold_knots(knots: torch.Tensor, hold: int) -> torch.Tensor:
    """(N, M, 2) draws → (N, M·hold, 2) in new memory, each draw repeated `hold` times along the steps.

    The values (the bits) of `knots.repeat_interleave(hold, dim=1)`, from one broadcast copy."""
    count, knot_count, width = knots.shape
    pair = _PAIR_DTYPE.get(knots.dtype)
    if width == 2 and pair is not None and knots.is_contiguous():
        words = knots.view(pair).expand(count, knot_count, hold).clone(memory_format=torch.contiguous_format)
        return words.view(knots.dtype).view(count, knot_count * hold, width)
    held = knots.new_empty((count, knot_count * hold, width))
    held.view(count, knot_count, hold, width).copy_(knots.unsqueeze(2))
    return held


class MppiController(ControllerBase):
    """Sampling MPC over wheel speeds minimising time to goal on the risk-adjusted speed map.

    controller = MppiController(config, geometry, seed)
    controller.set_map(speed_map_KxHxW, origin_xy, resolution, s_max); controller.set_goal((x, y))
    left, right = controller.step((x, y, yaw))            # rad/s
    controller.optimal_trajectory()  -> (T+1, 3);  controller.rollouts(n) -> (n, T+1, 2)
    """

    def __init__(self, config: MppiConfig, geometry: VehicleGeometry, seed: int = 0, stale: StaleConfig | None = None):
        stale = stale or StaleConfig()
        super().__init__(stale.pose_timeout, stale.map_timeout, config.goal_tolerance)
        self.config = config
        self.geometry = geometry
        self.model = DiffDriveModel(geometry)
        self.device = torch.device(config.device)
        self.dtype = torch.float32 if config.dtype == "float32" else torch.float64
        self.wheel_max = float(
            geometry.max_wheel_speed
            if config.wheel_speed_max is None
            else min(config.wheel_speed_max, geometry.max_wheel_speed)
        )
        self.wheel_min = float(
            -geometry.max_wheel_speed
            if config.wheel_speed_min is None
            else max(config.wheel_speed_min, -geometry.max_wheel_speed)
        )
        if self.wheel_min >= self.wheel_max:
            raise ValueError(f"wheel limits are empty: [{self.wheel_min}, {self.wheel_max}] rad/s")
        self.seed = int(seed)
        self.generator = torch.Generator(device=self.device)
        self.generator.manual_seed(self.seed)
        self.critics = CriticSet(config, self.dtype, self.device)
        self.extra_layers_read = self.critics.layers_read()
        self.speed_map: SpeedMapLookup | None = None
        self.inputs: PlanningInputs | None = None
        self.nominal = self._initial_controls()
        self.primitives = self._primitive_controls()
        self._plan_controls: torch.Tensor | None = None
        self._plan_state: torch.Tensor | None = None
        self._last_traj: Trajectories | None = None
        self._last_costs: torch.Tensor | None = None

    # ---- inputs -------------------------------------------------------------------------------
    def set_map(
        self,
        speed_map: np.ndarray | torch.Tensor,
        origin_xy: tuple[float, float],
        resolution: float,
        s_max: float,
        extra_layers: dict[str, np.ndarray] | None = None,
    ) -> None:
        """Use a K×H×W (or H×W) risk-adjusted speed map in m/s; negative cells are unknown.

        `extra_layers` are further K×H×W layers on the same grid for the critics (e.g. 'stall_hazard')."""
        self.speed_map = SpeedMapLookup(
            speed_map,
            origin_xy,
            resolution,
            s_max,
            unknown_speed=self.config.unknown_speed,
            speed_eps=self.config.speed_eps,
            dtype=self.dtype,
            device=self.device,
        )
        layers = np.asarray(speed_map)
        self.inputs = PlanningInputs(
            self.speed_map,
            layers if layers.ndim == 3 else layers[None],
            (float(origin_xy[0]), float(origin_xy[1])),
            float(resolution),
            float(s_max),
            self.goal,
            dict(extra_layers or {}),
        )
        self.critics.update(self.inputs)
        self.has_map = True

    def set_goal(self, goal_xy: tuple[float, float] | None) -> None:
        super().set_goal(goal_xy)
        if self.inputs is not None:
            self.inputs.goal = self.goal
            self.critics.update(self.inputs)

    def reset(self, seed: int | None = None) -> None:
        """Forget the warm start and the visualisation state; reseed if `seed` is given."""
        if seed is not None:
            self.seed = int(seed)
            self.generator.manual_seed(self.seed)
        self.nominal = self._initial_controls()
        self._plan_controls = self._plan_state = None
        self._last_traj = self._last_costs = None

    # ---- the algorithm ------------------------------------------------------------------------
    def _initial_controls(self) -> torch.Tensor:
        zero = min(max(0.0, self.wheel_min), self.wheel_max)
        return torch.full((self.config.horizon_steps, 2), zero, dtype=self.dtype, device=self.device)

    def _primitive_controls(self) -> torch.Tensor | None:
        """(N, T, 2) constant forward-driving wheel pairs from a P×P grid over the limits (straights, arcs)."""
        count = self.config.primitive_grid
        if count < 2:
            return None
        levels = torch.linspace(self.wheel_min, self.wheel_max, count, dtype=self.dtype, device=self.device)
        pairs = torch.cartesian_prod(levels, levels)  # (P², 2)
        pairs = pairs[pairs.sum(dim=1) > 0]  # forward only
        return pairs[:, None, :].expand(-1, self.config.horizon_steps, -1).contiguous()

    def _plan(self, state: np.ndarray) -> Command:
        state_t = torch.as_tensor(state, dtype=self.dtype, device=self.device)
        for _ in range(self.config.iterations_per_step):
            self.iterate(state_t)
        first = self.nominal[0].tolist()
        self._plan_controls = self.nominal.clone()
        self._plan_state = state_t
        self._shift()
        return Command(float(first[0]), float(first[1]), ControlStatus.OK)

    def iterate(self, state: torch.Tensor) -> torch.Tensor:
        """One MPPI update of the nominal controls U (T, 2) from state (3,); returns the rollout costs (K,)."""
        cfg = self.config
        assert self.speed_map is not None and self.goal is not None
        hold = cfg.noise_hold_steps
        knots = -(-cfg.horizon_steps // hold)
        noise = torch.empty((cfg.num_rollouts, knots, 2), dtype=self.dtype, device=self.device)
        noise.normal_(0.0, cfg.noise_std, generator=self.generator)
        if hold > 1:  # zero-order hold: each draw lasts `hold` steps (same per-step std, coherent exploration)
            noise = hold_knots(noise, hold)[:, : cfg.horizon_steps]
        wheels = noise.add_(self.nominal).clamp_(self.wheel_min, self.wheel_max)
        first = 0
        if cfg.include_nominal_rollout:
            wheels[first] = self.nominal
            first += 1
        if cfg.include_stop_rollout:
            wheels[first] = min(max(0.0, self.wheel_min), self.wheel_max)
            first += 1
        if self.primitives is not None:
            wheels[first : first + self.primitives.shape[0]] = self.primitives
        effective_noise = (wheels - self.nominal).reshape(cfg.num_rollouts, -1)  # (K, T·2)
        traj = self.model.rollout(state, wheels, cfg.dt)
        costs = self.rollout_costs(traj, wheels)
        if cfg.control_cost_weight > 0:
            gain = cfg.control_cost_weight * cfg.temperature / (cfg.noise_std**2)
            costs.add_(torch.mv(effective_noise, self.nominal.reshape(-1)), alpha=gain)
        weights = torch.softmax(costs * (-1.0 / cfg.temperature), dim=0)
        update = torch.mv(effective_noise.t(), weights).reshape(cfg.horizon_steps, 2)
        self.nominal.add_(update).clamp_(self.wheel_min, self.wheel_max)
        self._last_traj, self._last_costs = traj, costs
        return costs

    def rollout_costs(self, traj: Trajectories, wheels: torch.Tensor) -> torch.Tensor:
        """Cost (N,) of rollouts `traj` driven by `wheels` (N, T, 2) under the configured critics."""
        cfg = self.config
        assert self.speed_map is not None and self.goal is not None
        max_travel = (
            float(traj.speed.shape[1])
            * cfg.dt
            * self.geometry.wheel_radius
            * max(abs(self.wheel_min), abs(self.wheel_max))
        )
        stage_active, terminal_active = goal_activity(traj, self.goal[0], self.goal[1], cfg.goal_tolerance, max_travel)
        batch = RolloutBatch(
            traj=traj,
            wheels=wheels,
            dt=cfg.dt,
            goal_x=self.goal[0],
            goal_y=self.goal[1],
            stage_active=stage_active,
            terminal_active=terminal_active,
            speed_map=self.speed_map,
            s_default=cfg.s_default,
        )
        return self.critics.cost(batch)

    def _shift(self) -> None:
        """Warm start: drop the applied control, fill the end per `warm_start_fill`."""
        self.nominal = torch.roll(self.nominal, -1, dims=0)
        if self.config.warm_start_fill == "zero":
            self.nominal[-1] = min(max(0.0, self.wheel_min), self.wheel_max)
        else:
            self.nominal[-1] = self.nominal[-2]

    # ---- outputs for visualisation --------------------------------------------------------------
    def optimal_trajectory(self) -> np.ndarray | None:
        """(T+1, 3) states (x, y, yaw) of the last optimised control sequence from the last state."""
        if self._plan_controls is None or self._plan_state is None:
            return None
        traj = self.model.rollout(self._plan_state, self._plan_controls.unsqueeze(0), self.config.dt)
        return traj.states()[0].cpu().double().numpy()

    def planned_controls(self) -> np.ndarray | None:
        """(T, 2) wheel speeds (rad/s) of the last optimised control sequence."""
        return None if self._plan_controls is None else self._plan_controls.cpu().double().numpy()

    def rollouts(self, count: int | None = None) -> np.ndarray | None:
        """The `count` (default num_visual_rollouts) lowest-cost rollouts as (n, T+1, 2) positions."""
        if self._last_traj is None or self._last_costs is None:
            return None
        count = self.config.num_visual_rollouts if count is None else count
        count = min(int(count), self._last_costs.shape[0])
        best = torch.topk(self._last_costs, count, largest=False).indices
        traj = self._last_traj
        start = traj.start[:2].reshape(1, 1, 2).expand(count, 1, 2)
        xy = torch.cat([start, torch.stack([traj.x[best], traj.y[best]], dim=-1)], dim=1)
        return xy.cpu().double().numpy()

    def rollout_costs_last(self) -> np.ndarray | None:
        """(K,) costs of the last iteration's rollouts (s)."""
        return None if self._last_costs is None else self._last_costs.cpu().double().numpy()
