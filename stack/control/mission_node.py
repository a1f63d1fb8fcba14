"""Mission module: a goal or a sequence of goals (configs/mission.yaml, or `bushwhack goal X Y`) →
mission/goal for the controller; success within the tolerance, failure at the timeout, judged on
the TRUE pose (sim/ground_truth) so that a drifting estimate cannot fake a success; mission/nav_status
with time to goal, distance travelled and average speed.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

from stack.control.config import MissionConfig
from stack.control.mission import Mission, MissionState
from stack.msgs import bushwhack_pb2 as bw
from stack.msgs.checks import MAX_COORD_M, InsaneMessage
from stack.msgs.geometry import pose_from_msg
from stack.runtime.main import node_main
from stack.runtime.node import Node, Received

_STATE = {MissionState.IDLE: bw.NavStatus.IDLE, MissionState.ACTIVE: bw.NavStatus.ACTIVE,
          MissionState.SUCCEEDED: bw.NavStatus.SUCCEEDED, MissionState.FAILED: bw.NavStatus.FAILED_TIMEOUT}


class MissionNode(Node):
    module = "mission"
    Params = MissionConfig

    def setup(self) -> None:
        self.mission = Mission(self.p)
        self.position: tuple[float, float] | None = None
        self.goal_id = 0
        self.last_state = self.mission.state
        self.goal_pub = self.publisher("goal")
        self.status_pub = self.publisher("nav_status")
        self.subscribe("sim/ground_truth", self.on_true_pose)
        self.service("goal", self.on_goal_request)
        if not self.lockstep:  # in lockstep the goal goes out on ticks, so runs are reproducible
            self.every(0.5, self.publish_goal)  # late joiners (a swapped controller) learn the goal too
            self.every(0.1, self.update)

    def on_true_pose(self, msg, info: Received) -> None:
        x, y, _ = pose_from_msg(msg)
        if not (math.isfinite(x) and math.isfinite(y)):
            raise InsaneMessage(f"true pose ({x}, {y}) is not finite")
        self.position = (x, y)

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
        self.mission.set_goals(goals)
        self.goal_id += 1
        self.log.info("new goals: %s", goals)
        self.publish_goal()
        return {"ok": True, "goals": goals}

    def refuse(self, goals: list, reason: str) -> dict:
        """A refused goal request: the reply says why, and so does mission/nav_status (for whoever watches
        the mission rather than the caller); the current goals stay."""
        text = f"goal refused {[list(g) for g in goals]}: {reason}"
        self.log.warning("%s", text)
        stamp = self.now_ns()
        self.status_pub.publish(bw.NavStatus(stamp_ns=stamp, state=_STATE[self.mission.state],
                                             goal_id=self.goal_id * 1000 + self.mission.index, message=text), stamp)
        return {"ok": False, "error": reason}

    def publish_goal(self, stamp_ns: int | None = None) -> None:
        stamp = self.now_ns() if stamp_ns is None else stamp_ns
        goal = self.mission.current_goal
        msg = bw.Goal(stamp_ns=stamp, frame_id="world" if goal else "none", tolerance=self.p.goal_tolerance,
                      goal_id=self.goal_id * 1000 + self.mission.index)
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
        status = self.mission.update(stamp * 1e-9, self.position)
        msg = bw.NavStatus(stamp_ns=stamp, state=_STATE[status.state], goal_id=self.goal_id * 1000 + status.goal_index,
                           elapsed_s=status.elapsed, distance_travelled_m=status.distance_travelled,
                           average_speed=status.average_speed,
                           distance_to_goal_m=status.distance_to_goal if math.isfinite(status.distance_to_goal)
                           else -1.0, message=status.message)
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
            if status.state in (MissionState.SUCCEEDED, MissionState.FAILED):
                self.finish(status)

    def finish(self, status) -> None:
        """The mission has ended: write the results, and exit if configured to."""
        if self.p.result_file:
            results = [{"goal": list(r.goal), "outcome": str(r.outcome), "time_s": r.time, "distance_m": r.distance,
                        "average_speed": r.average_speed} for r in status.results]
            path = Path(self.p.result_file)
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(path.suffix + ".tmp")
            tmp.write_text(json.dumps({"state": str(status.state), "message": status.message, "results": results,
                                       "final_position": list(self.position or ())}, indent=2))
            tmp.replace(path)
        if self.p.exit_when_done:
            self.log.info("mission ended (%s): exiting", status.state)
            self.stop()

    def on_tick(self, tick: int, stamp_ns: int) -> None:
        self.update(stamp_ns)
        if tick == 1 or tick % 10 == 0:  # from the first tick on, and again for late joiners
            self.publish_goal(stamp_ns)


if __name__ == "__main__":
    sys.exit(node_main(MissionNode))
