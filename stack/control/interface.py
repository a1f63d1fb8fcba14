"""What every planner (MPPI and the baselines) shares: status, command, stale-input guard, base class.

A node is a thin adapter over a `ControllerBase`: `set_map(...)` on each speed map, `set_goal(xy)` on
each goal, and per tick `command(state, now, pose_stamp, map_stamp)` → Command (wheels + status).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from enum import StrEnum

import numpy as np
from foxglove_schemas_protobuf.Grid_pb2 import Grid

from stack.control.critics.stall_hazard import HAZARD_LAYER
from stack.msgs.checks import check_speed_layers
from stack.msgs.layers import msg_to_speed_map_with_hazard


class ControlStatus(StrEnum):
    """Why the controller commands what it commands (the node publishes it as the status)."""

    OK = "ok"
    NO_MAP = "no_map"
    NO_GOAL = "no_goal"
    NO_POSE = "no_pose"
    STALE_POSE = "stale_pose"
    STALE_MAP = "stale_map"
    GOAL_REACHED = "goal_reached"
    NO_PATH = "no_path"
    RECOVERING = "recovering"  # backing out of a stall (stack/control/recovery.py)


@dataclass(frozen=True)
class Command:
    """Wheel command (rad/s) with its status and a human-readable reason."""

    left: float
    right: float
    status: ControlStatus
    reason: str = ""

    @property
    def wheels(self) -> tuple[float, float]:
        return self.left, self.right

    @property
    def is_stop(self) -> bool:
        return self.left == 0.0 and self.right == 0.0


def stop(status: ControlStatus, reason: str) -> Command:
    """A zero wheel command that says why."""
    return Command(0.0, 0.0, status, reason)


class StaleGuard:
    """Decides whether the inputs are fresh enough to drive on (times in seconds, any common clock)."""

    def __init__(self, pose_timeout: float, map_timeout: float):
        self.pose_timeout = float(pose_timeout)
        self.map_timeout = float(map_timeout)

    def check(self, now: float, pose_stamp: float | None, map_stamp: float | None) -> Command | None:
        """A stop Command if the pose or map is missing or older than its timeout, else None."""
        if pose_stamp is None:
            return stop(ControlStatus.NO_POSE, "no pose received yet")
        if map_stamp is None:
            return stop(ControlStatus.NO_MAP, "no speed map received yet")
        pose_age = now - pose_stamp
        if pose_age > self.pose_timeout:
            return stop(ControlStatus.STALE_POSE, f"pose is {pose_age:.2f} s old (timeout {self.pose_timeout:.2f} s)")
        map_age = now - map_stamp
        if map_age > self.map_timeout:
            return stop(ControlStatus.STALE_MAP, f"speed map is {map_age:.2f} s old (timeout {self.map_timeout:.2f} s)")
        return None


class ControllerBase(ABC):
    """Common front end: goal and map bookkeeping, goal-reached and stale checks, then `_plan`."""

    def __init__(self, pose_timeout: float, map_timeout: float, goal_tolerance: float):
        self.guard = StaleGuard(pose_timeout, map_timeout)
        self.goal_tolerance = float(goal_tolerance)
        self.goal: tuple[float, float] | None = None
        self.has_map = False
        self.extra_layers_read: frozenset[str] = frozenset()  # set_map's extra layers it uses (decode only those)
        self.last_command: Command = stop(ControlStatus.NO_MAP, "not started")

    @abstractmethod
    def set_map(
        self,
        speed_map: np.ndarray,
        origin_xy: tuple[float, float],
        resolution: float,
        s_max: float,
        extra_layers: dict[str, np.ndarray] | None = None,
    ) -> None:
        """Use a new K×H×W risk-adjusted speed map (m/s; negative = unknown)."""

    def set_map_from_msg(self, msg: Grid) -> None:
        """Decode and check a speedmap/speed_map grid, then `set_map` it; its hazard layers are decoded
        only when the planner reads them (decoding is most of a map update's work).

        ValueError (or InsaneMessage) for a map that does not decode or fails its checks."""
        with_hazard = HAZARD_LAYER in self.extra_layers_read
        layers, s_max, origin, resolution, _ood, hazard = msg_to_speed_map_with_hazard(msg, hazard=with_hazard)
        check_speed_layers(layers, s_max)
        self.set_map(layers, origin, resolution, s_max, extra_layers={} if hazard is None else {HAZARD_LAYER: hazard})

    @abstractmethod
    def _plan(self, state: np.ndarray) -> Command:
        """One control step with a map and a goal present and the goal not yet reached."""

    @abstractmethod
    def reset(self) -> None:
        """Forget the warm start / current plan (e.g. between trials)."""

    @abstractmethod
    def optimal_trajectory(self) -> np.ndarray | None:
        """The currently planned trajectory as (N, 3) states (x, y, yaw), or None before the first plan."""

    def rollouts(self, count: int | None = None) -> np.ndarray | None:
        """A sample of the last iteration's rollouts as (n, T+1, 2) positions (planners without samples: None)."""
        return None

    def set_goal(self, goal_xy: tuple[float, float] | None) -> None:
        """Drive to this world/odom xy (m); None clears the goal and the vehicle stops."""
        self.goal = None if goal_xy is None else (float(goal_xy[0]), float(goal_xy[1]))

    def distance_to_goal(self, state: np.ndarray) -> float:
        """Euclidean distance (m) from the state's position to the goal (inf without a goal)."""
        if self.goal is None:
            return float("inf")
        return float(np.hypot(self.goal[0] - state[0], self.goal[1] - state[1]))

    def command(
        self,
        state: np.ndarray | tuple[float, float, float],
        now: float | None = None,
        pose_stamp: float | None = None,
        map_stamp: float | None = None,
    ) -> Command:
        """Wheel command for state (x, y, yaw); with `now` given, stale or missing inputs stop the vehicle."""
        state = np.asarray(state, dtype=np.float64).reshape(3)
        result = self.guard.check(now, pose_stamp, map_stamp) if now is not None else None
        if result is None:
            if not self.has_map:
                result = stop(ControlStatus.NO_MAP, "no speed map received yet")
            elif self.goal is None:
                result = stop(ControlStatus.NO_GOAL, "no goal set")
            elif self.distance_to_goal(state) <= self.goal_tolerance:
                result = stop(ControlStatus.GOAL_REACHED, f"within {self.goal_tolerance:.2f} m of the goal")
            else:
                result = self._plan(state)
        self.last_command = result
        return result

    def step(self, state: np.ndarray | tuple[float, float, float]) -> tuple[float, float]:
        """(ω_left, ω_right) in rad/s for state (x, y, yaw); zero without a map or goal, or at the goal."""
        return self.command(state).wheels
