"""Mission module: a goal or a sequence of goals (configs/mission.yaml, or `bushwhack goal X Y`) →
mission/goal for the controller; success within the tolerance, failure at the timeout, judged on
the TRUE pose (sim/ground_truth) so that a drifting estimate cannot fake a success; mission/nav_status
with time to goal, distance travelled and average speed. It also averages the mapping's diagnostic
mapping/map_quality over the mission (`map_accuracy`, `seen_fraction` in the result), for trial records;
it judges, so it may read the truth and what is measured against it.

Serving many trials: the `start` service begins a new mission (goals, timeout, result file) from the
next tick on, exactly as a freshly started node would (its ticks count from 1 again); `result`
returns the last mission's outcome once it has ended.
"""

from __future__ import annotations

import json
import math
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any, cast

from stack.control.config import MissionConfig
from stack.control.mission import Mission, MissionState
from stack.msgs import bushwhack_pb2 as bw
from stack.msgs.checks import MAX_COORD_M, InsaneMessage
from stack.msgs.geometry import pose_from_msg
from stack.msgs.trialtime import TrialSeconds
from stack.runtime.main import node_main
from stack.runtime.node import Node, Received

MAX_GOALS = 1000  # a goal request from the network is bounded

_STATE = {
    MissionState.IDLE: bw.NavStatus.IDLE,
    MissionState.ACTIVE: bw.NavStatus.ACTIVE,
    MissionState.SUCCEEDED: bw.NavStatus.SUCCEEDED,
    MissionState.FAILED: bw.NavStatus.FAILED_TIMEOUT,
    MissionState.LEFT_WORLD: bw.NavStatus.ABORTED,
}
MAX_REASON = 300  # characters of a left_world reason kept
EXIT_MATCH_M = 5.0  # a WorldExit must name a place this close to the true pose the mission last had


class MissionNode(Node):
    module = "mission"
    Params = MissionConfig

    def setup(self) -> None:
        self.mission = Mission(self.p)
        self.position: tuple[float, float] | None = None
        self.goal_id = 0
        self.last_state = self.mission.state
        self.seconds = TrialSeconds()  # stamps as the mission's seconds (stack/msgs/trialtime.py)
        self.tick_base: int | None = None  # the tick before this mission's first (ticks count from 1)
        self.tick_now = 0
        self.result_file = self.p.result_file
        self.result: dict | None = None
        self.goal_pub = self.publisher("goal")
        self.status_pub = self.publisher("nav_status")
        self.subscribe("sim/ground_truth", self.on_true_pose)
        self.subscribe("mapping/map_quality", self.on_map_quality)
        self.quality_sums = [0.0, 0.0, 0]  # Σ accuracy, Σ seen fraction, maps: the mission's averages
        self.subscribe("sim/left_world", self.on_left_world)
        self.left_world: str | None = None  # why the simulator says the vehicle left the world
        self.service("goal", self.on_goal_request)
        self.service("start", self.on_start)
        self.service("result", lambda request: {"ok": self.result is not None, **(self.result or {"error": "running"})})
        if not self.lockstep:  # in lockstep the goal goes out on ticks, so runs are reproducible
            self.every(0.5, self.publish_goal)  # late joiners (a swapped controller) learn the goal too
            self.every(0.1, self.update)

    def on_true_pose(self, msg, info: Received) -> None:
        x, y, _ = pose_from_msg(msg)
        if not (math.isfinite(x) and math.isfinite(y)):
            raise InsaneMessage(f"true pose ({x}, {y}) is not finite")
        self.position = (x, y)

    def on_map_quality(self, msg: bw.MapQuality, info: Received) -> None:
        if self.mission.state != MissionState.ACTIVE:
            return
        if not (0.0 <= msg.accuracy <= 1.0 and 0.0 <= msg.seen_fraction <= 1.0):
            raise InsaneMessage(f"map quality accuracy {msg.accuracy} / seen {msg.seen_fraction} outside [0, 1]")
        self.quality_sums[0] += msg.accuracy if msg.cells_known else 0.0
        self.quality_sums[1] += msg.seen_fraction
        self.quality_sums[2] += 1

    def quality_means(self) -> dict[str, float | None]:
        total_accuracy, total_seen, maps = self.quality_sums
        return {
            "map_accuracy": total_accuracy / maps if maps else None,
            "seen_fraction": total_seen / maps if maps else None,
        }

    def on_left_world(self, msg: bw.WorldExit, info: Received) -> None:
        """The simulator's word that the vehicle left the world: the mission ends at its next update. Trusted
        only when it says so in its reason and names a place near the true pose the mission has."""
        if not msg.reason.startswith("left_world"):
            raise InsaneMessage(f"sim/left_world reason {msg.reason[:60]!r} does not start with 'left_world'")
        if not all(math.isfinite(v) for v in (msg.x, msg.y, msg.z)):
            raise InsaneMessage(f"sim/left_world position ({msg.x}, {msg.y}, {msg.z}) is not finite")
        if self.position is None or math.hypot(msg.x - self.position[0], msg.y - self.position[1]) > EXIT_MATCH_M:
            raise InsaneMessage(
                f"sim/left_world at ({msg.x:.1f}, {msg.y:.1f}) is not where the vehicle is ({self.position})"
            )
        if self.left_world is None:
            self.left_world = msg.reason[:MAX_REASON]

    def on_goal_request(self, request: dict) -> dict:
        goals = request.get("goals")
        if not isinstance(goals, list) or not all(isinstance(g, list) and len(g) == 2 for g in goals):
            return {"ok": False, "error": "request needs goals: [[x, y], ...]"}
        try:
            goals = [(float(x), float(y)) for x, y in goals]
        except (TypeError, ValueError):
            return {"ok": False, "error": "goal coordinates must be numbers"}
        if not all(math.isfinite(c) and abs(c) <= MAX_COORD_M for g in goals for c in g):
            return self.refuse(goals, f"goal coordinates must be finite and within ±{MAX_COORD_M:g} m")
        if len(goals) > MAX_GOALS:
            return self.refuse(goals[:3], f"at most {MAX_GOALS} goals, got {len(goals)}")
        self.mission.set_goals(goals)
        self.left_world = None  # new goals: a new mission (after the operator has put the vehicle back)
        self.goal_id += 1
        self.log.info("new goals: %s", goals)
        self.publish_goal()
        return {"ok": True, "goals": goals}

    def on_start(self, request: dict) -> dict:
        """A new mission from the next tick on, as if the node had just started with these settings:
        {"goals": [[x, y], ...], "timeout": s (default: the parameter), "result_file": path or ""}."""
        goals = request.get("goals")
        try:
            goals = [(float(x), float(y)) for x, y in cast(Any, goals)]  # None: the TypeError below
            timeout = float(request.get("timeout", self.p.timeout))
        except (TypeError, ValueError):
            return {"ok": False, "error": "request needs goals: [[x, y], ...] and a numeric timeout"}
        if not all(math.isfinite(c) and abs(c) <= MAX_COORD_M for g in goals for c in g):
            return self.refuse(goals, f"goal coordinates must be finite and within ±{MAX_COORD_M:g} m")
        if not (math.isfinite(timeout) and timeout > 0):
            return {"ok": False, "error": f"timeout must be > 0, got {timeout}"}
        self.mission = Mission(replace(self.p, goals=goals, timeout=timeout))
        self.position = None
        self.left_world = None
        self.goal_id += 1
        self.last_state = self.mission.state
        self.tick_base = None
        self.seconds.reset()
        self.quality_sums = [0.0, 0.0, 0]
        self.result = None
        self.result_file = str(request.get("result_file", self.p.result_file))
        return {"ok": True, "goal_id": self.goal_id * 1000}

    def refuse(self, goals: list, reason: str) -> dict:
        """A refused goal request: the reply says why, and so does mission/nav_status (for whoever watches
        the mission rather than the caller); the current goals stay."""
        text = f"goal refused {[list(g) for g in goals]}: {reason}"
        self.log.warning("%s", text)
        stamp = self.now_ns()
        self.status_pub.publish(
            bw.NavStatus(
                stamp_ns=stamp,
                state=_STATE[self.mission.state],
                goal_id=self.goal_id * 1000 + self.mission.index,
                message=text,
            ),
            stamp,
        )
        return {"ok": False, "error": reason}

    def publish_goal(self, stamp_ns: int | None = None) -> None:
        stamp = self.now_ns() if stamp_ns is None else stamp_ns
        goal = self.mission.current_goal
        msg = bw.Goal(
            stamp_ns=stamp,
            frame_id="world" if goal else "none",
            tolerance=self.p.goal_tolerance,
            goal_id=self.goal_id * 1000 + self.mission.index,
        )
        if goal is not None:
            msg.x, msg.y = goal
        else:
            msg.x = msg.y = math.nan
        self.goal_pub.publish(msg, stamp)

    def update(self, stamp_ns: int | None = None) -> None:
        stamp = self.now_ns() if stamp_ns is None else stamp_ns
        if self.position is None:
            return
        index_before = self.mission.index
        now = self.seconds(stamp)
        if self.left_world is not None:
            self.mission.leave_world(now, self.left_world)
        status = self.mission.update(now, self.position)
        msg = bw.NavStatus(
            stamp_ns=stamp,
            state=_STATE[status.state],
            goal_id=self.goal_id * 1000 + status.goal_index,
            elapsed_s=status.elapsed,
            distance_travelled_m=status.distance_travelled,
            average_speed=status.average_speed,
            distance_to_goal_m=status.distance_to_goal if math.isfinite(status.distance_to_goal) else -1.0,
            message=status.message,
        )
        if status.goal is not None:
            msg.goal_x, msg.goal_y = status.goal
        if status.results and status.state != MissionState.ACTIVE or self.mission.index != index_before:
            last = status.results[-1]
            if last.outcome == "reached":
                msg.time_to_goal_s = last.time
        self.status_pub.publish(msg, stamp)
        if status.state != self.last_state or self.mission.index != index_before:
            self.log.info("mission: %s", status.message)
            self.last_state = status.state
            self.publish_goal(stamp)
            if status.state in (MissionState.SUCCEEDED, MissionState.FAILED, MissionState.LEFT_WORLD):
                self.finish(status)

    def finish(self, status) -> None:
        """The mission has ended: keep (and write) the results, and exit if configured to."""
        results = [
            {
                "goal": list(r.goal),
                "outcome": str(r.outcome),
                "time_s": r.time,
                "distance_m": r.distance,
                "average_speed": r.average_speed,
            }
            for r in status.results
        ]
        self.result = {
            "state": str(status.state),
            "message": status.message,
            "results": results,
            "final_position": list(self.position or ()),
            **self.quality_means(),
            "left_world": status.state == MissionState.LEFT_WORLD,
            "ticks": None if self.tick_base is None else self.tick_now - self.tick_base,
        }
        if self.result_file:
            path = Path(self.result_file)
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(path.suffix + ".tmp")
            tmp.write_text(json.dumps(self.result, indent=2))
            tmp.replace(path)
        if self.p.exit_when_done:
            self.log.info("mission ended (%s): exiting", status.state)
            self.stop()

    def on_tick(self, tick: int, stamp_ns: int) -> None:
        if self.tick_base is None:
            self.tick_base = tick - 1
        self.tick_now = tick
        self.update(stamp_ns)
        own = tick - self.tick_base  # this mission's tick count: the same for a fresh and a reused stack
        if own == 1 or own % 10 == 0:  # from the first tick on, and again for late joiners
            self.publish_goal(stamp_ns)


if __name__ == "__main__":
    sys.exit(node_main(MissionNode))
