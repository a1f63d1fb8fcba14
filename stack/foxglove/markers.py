"""Scene entities the Foxglove bridge adds for the 3D panel (pure protobuf + numpy).

The mission publishes its goal as a bushwhack.Goal (a point and a tolerance), which a 3D panel does
not draw; the bridge turns it into a foxglove.SceneUpdate: a disc of the success radius, a pole
and a label, or a deletion when the mission has no goal.
"""

from __future__ import annotations

import numpy as np
from foxglove_schemas_protobuf.SceneEntityDeletion_pb2 import SceneEntityDeletion
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

from stack.msgs import bushwhack_pb2 as bw
from stack.msgs.scene import discs_update

GOAL_ENTITY = "mission_goal"
GOAL_RGBA = (1.0, 0.75, 0.0, 0.35)  # amber, see-through: the map under it stays readable
POLE_RGBA = (1.0, 0.75, 0.0, 1.0)


def goal_marker(goal: bw.Goal) -> SceneUpdate:
    """The goal as a SceneUpdate in its own frame; a deletion when there is no goal (frame 'none')."""
    stamp = int(goal.stamp_ns)
    update = SceneUpdate()
    if goal.frame_id in ("", "none") or not (np.isfinite(goal.x) and np.isfinite(goal.y)):
        deletion = update.deletions.add(type=SceneEntityDeletion.MATCHING_ID, id=GOAL_ENTITY)
        deletion.timestamp.FromNanoseconds(stamp)
        return update
    radius = max(float(goal.tolerance), 0.2)
    centre = np.array([[goal.x, goal.y]])
    update.MergeFrom(discs_update(GOAL_ENTITY, goal.frame_id, centre, np.array([radius]), stamp, GOAL_RGBA, 0.05))
    entity = update.entities[0]
    entity.frame_locked = True
    pole = discs_update(GOAL_ENTITY, goal.frame_id, centre, np.array([0.08]), stamp, POLE_RGBA, 2.0)
    entity.cylinders.extend(pole.entities[0].cylinders)
    text = entity.texts.add(billboard=True, font_size=14.0, scale_invariant=True, text=f"goal {goal.goal_id}")
    text.pose.position.x, text.pose.position.y, text.pose.position.z = float(goal.x), float(goal.y), 2.3
    text.pose.orientation.w = 1.0
    text.color.r, text.color.g, text.color.b, text.color.a = POLE_RGBA
    return update
