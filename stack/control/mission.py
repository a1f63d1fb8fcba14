"""Mission logic (pure): a sequence of goals, success within a tolerance, failure at a timeout.

The mission node feeds `update(now, position)` with the pose and publishes the returned status
(time to goal, distance travelled, average speed) and `current_goal` to the controller.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum

from stack.control.config import MissionConfig


class MissionState(StrEnum):
    IDLE = "idle"  # no goal
    ACTIVE = "active"  # driving to current_goal
    SUCCEEDED = "succeeded"  # every goal reached
    FAILED = "failed"  # a goal timed out (and stop_on_failure)
    LEFT_WORLD = "left_world"  # the vehicle left the world or fell (sim/boundary.py): the run is over


class GoalOutcome(StrEnum):
    REACHED = "reached"
    TIMED_OUT = "timed_out"
    LEFT_WORLD = "left_world"


@dataclass(frozen=True)
class GoalResult:
    """How one goal ended: times in s, distance in m, speed in m/s."""

    index: int
    goal: tuple[float, float]
    outcome: GoalOutcome
    time: float
    distance: float
    average_speed: float


@dataclass(frozen=True)
class MissionStatus:
    """Snapshot for the navigation status message; figures refer to the current (or last) goal."""

    state: MissionState
    goal_index: int
    goal: tuple[float, float] | None
    elapsed: float  # s since the goal became active (the time to goal once reached)
    distance_travelled: float  # m since the goal became active
    average_speed: float  # m/s = distance / elapsed
    distance_to_goal: float  # m (inf without a goal)
    message: str
    results: tuple[GoalResult, ...] = field(default=())


class Mission:
    """Tracks progress through the goals; call `update(now, (x, y))` with every pose (now in s)."""

    def __init__(self, config: MissionConfig):
        self.config = config
        self.results: list[GoalResult] = []
        self.set_goals(config.goals)

    def set_goals(self, goals: list[tuple[float, float]]) -> None:
        """Replace the goal queue (e.g. from `bushwhack goal X Y`); the first goal starts at the next update."""
        self.goals = [(float(g[0]), float(g[1])) for g in goals]
        self.index = 0
        self.results = []
        self.state = MissionState.ACTIVE if self.goals else MissionState.IDLE
        self._message = "driving to goal 0" if self.goals else "no goal"
        self._restart_goal()

    def _restart_goal(self) -> None:
        self._start_time: float | None = None
        self._last_position: tuple[float, float] | None = None
        self._distance = 0.0
        self._elapsed = 0.0

    @property
    def current_goal(self) -> tuple[float, float] | None:
        """The goal the controller should drive to (None when idle or finished)."""
        return self.goals[self.index] if self.state == MissionState.ACTIVE else None

    def update(self, now: float, position: tuple[float, float]) -> MissionStatus:
        """Account for the new position at time `now`; decide success/timeout; return the status."""
        x, y = float(position[0]), float(position[1])
        if self.state == MissionState.ACTIVE:
            if self._start_time is None:
                self._start_time = now
            if self._last_position is not None:
                self._distance += math.hypot(x - self._last_position[0], y - self._last_position[1])
            self._last_position = (x, y)
            self._elapsed = now - self._start_time
            goal = self.goals[self.index]
            if math.hypot(goal[0] - x, goal[1] - y) <= self.config.goal_tolerance:
                self._finish(GoalOutcome.REACHED, (x, y))
            elif self._elapsed >= self.config.timeout:
                self._finish(GoalOutcome.TIMED_OUT, (x, y))
        return self.status((x, y))

    def _finish(self, outcome: GoalOutcome, position: tuple[float, float]) -> None:
        speed = self._distance / self._elapsed if self._elapsed > 0 else 0.0
        result = GoalResult(self.index, self.goals[self.index], outcome, self._elapsed, self._distance, speed)
        self.results.append(result)
        verb = "reached" if outcome == GoalOutcome.REACHED else "timed out on"
        summary = (
            f"{verb} goal {self.index} after {result.time:.1f} s, {result.distance:.1f} m, "
            f"{result.average_speed:.2f} m/s"
        )
        if outcome == GoalOutcome.TIMED_OUT and self.config.stop_on_failure:
            self.state = MissionState.FAILED
            self._message = summary
            return
        if self.index + 1 < len(self.goals):
            self.index += 1
            self._restart_goal()
            self._last_position = position
            self._message = f"{summary}; driving to goal {self.index}"
        else:
            failed = any(r.outcome == GoalOutcome.TIMED_OUT for r in self.results)
            self.state = MissionState.FAILED if failed else MissionState.SUCCEEDED
            self._message = summary

    def leave_world(self, now: float, reason: str) -> None:
        """The vehicle left the world: the current goal ends `left_world`, the mission with it (the goals
        after it are not tried)."""
        if self.state != MissionState.ACTIVE:
            return
        if self._start_time is not None:
            self._elapsed = now - self._start_time
        speed = self._distance / self._elapsed if self._elapsed > 0 else 0.0
        goal = self.goals[self.index]
        self.results.append(GoalResult(self.index, goal, GoalOutcome.LEFT_WORLD, self._elapsed, self._distance, speed))
        self.state = MissionState.LEFT_WORLD
        self._message = f"goal {self.index} ended: {reason}"

    def status(self, position: tuple[float, float] | None = None) -> MissionStatus:
        """The current status (distance to goal needs a position)."""
        goal = self.goals[self.index] if self.goals else None
        to_goal = (
            math.hypot(goal[0] - position[0], goal[1] - position[1])
            if goal is not None and position is not None
            else math.inf
        )
        last = self.results[-1] if self.results and self.state != MissionState.ACTIVE else None
        elapsed = last.time if last else self._elapsed
        distance = last.distance if last else self._distance
        speed = distance / elapsed if elapsed > 0 else 0.0
        return MissionStatus(
            self.state, self.index, goal, elapsed, distance, speed, to_goal, self._message, tuple(self.results)
        )
