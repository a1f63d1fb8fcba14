"""Pure helpers for foxglove.SceneUpdate: rollouts and trajectories as line strips, goals and bushes
as shapes, so the 3D panel shows what the planner thinks."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate


def _stamp(entity: SceneEntity, stamp_ns: int) -> None:
    entity.timestamp.FromNanoseconds(int(stamp_ns))


def lines_update(
    entity_id: str,
    frame_id: str,
    paths: Sequence[np.ndarray],
    stamp_ns: int,
    rgba: tuple[float, float, float, float],
    thickness: float = 0.05,
    z: float = 0.2,
) -> SceneUpdate:
    """One entity holding a line strip per path (each an (N, ≥2) array of x, y)."""
    update = SceneUpdate()
    entity = update.entities.add(id=entity_id, frame_id=frame_id)
    _stamp(entity, stamp_ns)
    for path in paths:
        path = np.asarray(path, dtype=np.float64)
        line = entity.lines.add(type=LinePrimitive.LINE_STRIP, thickness=thickness, scale_invariant=False)
        line.pose.orientation.w = 1.0
        line.color.r, line.color.g, line.color.b, line.color.a = rgba
        for x, y in path[:, :2]:
            line.points.add(x=float(x), y=float(y), z=z)
    return update


def discs_update(
    entity_id: str,
    frame_id: str,
    centres: np.ndarray,
    radii: np.ndarray,
    stamp_ns: int,
    rgba: tuple[float, float, float, float],
    height: float = 0.3,
) -> SceneUpdate:
    """Cylinders standing at (x, y) with given radii: goals, bushes."""
    update = SceneUpdate()
    entity = update.entities.add(id=entity_id, frame_id=frame_id)
    _stamp(entity, stamp_ns)
    for (x, y), r in zip(np.asarray(centres).reshape(-1, 2), np.asarray(radii).reshape(-1)):
        c = entity.cylinders.add()
        c.pose.position.x, c.pose.position.y, c.pose.position.z = float(x), float(y), height / 2
        c.pose.orientation.w = 1.0
        c.size.x = c.size.y = 2 * float(r)
        c.size.z = height
        c.bottom_scale = c.top_scale = 1.0
        c.color.r, c.color.g, c.color.b, c.color.a = rgba
    return update
