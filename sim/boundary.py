"""The world's border: a rigid berm the vehicle cannot drive through, and the check that it never left.

A world spans x in [0, size_x], y in [0, size_y] and its terrain ends there. Before this, a robot that
drove past the edge fell off the heightfield (z = −620 m after 13 s, −67 km after 6 min) and nothing
noticed. Now:
  - `build_boundary` puts four static boxes (the berm) just outside the border, their inner faces on it,
    `BERM_HEIGHT` above the highest terrain and reaching `BERM_DEPTH` below the lowest, the corners
    closed. They collide with the robot only (collision group WALL, mask ROBOT): the lidar's rays and
    the bushes do not see them, so no scan, map or trajectory changes unless the robot touches the
    border. The robot stops against them as against a rigid bush.
  - `exit_reason` says, from a true position, whether the vehicle has left the world anyway (tunnelled
    through, spawned outside, or fallen): more than `OUTSIDE_MARGIN` m past the border, or more than
    `FALL_DEPTH` m below the terrain under it. The sim node publishes it once per run (sim/left_world)
    and the mission ends the run with outcome `left_world`.
"""

from __future__ import annotations

import numpy as np
import pybullet as p

from sim.scene import ROBOT
from sim.world import World

WALL = 32  # collision group of the berm (sim/scene.py keeps 1..16)
BERM_HEIGHT = 2.0  # m above the highest terrain vertex
BERM_DEPTH = 5.0  # m below the lowest
BERM_THICKNESS = 2.0  # m
BERM_FRICTION = 0.05  # lateral friction of the berm's faces
OUTSIDE_MARGIN = 1.0  # m past the border (the berm's inner face is on it): the vehicle is out
FALL_DEPTH = 3.0  # m below the terrain: the vehicle fell


def berm_boxes(world: World) -> list[tuple[tuple[float, float, float], tuple[float, float, float]]]:
    """(centre, half extents) of the four berm boxes, inner faces on the world's border, corners closed."""
    sx, sy = world.size
    t = BERM_THICKNESS
    low, high = float(world.heights.min()) - BERM_DEPTH, float(world.heights.max()) + BERM_HEIGHT
    zc, hz = (low + high) / 2, (high - low) / 2
    return [
        ((-t / 2, sy / 2, zc), (t / 2, sy / 2 + t, hz)),  # west
        ((sx + t / 2, sy / 2, zc), (t / 2, sy / 2 + t, hz)),  # east
        ((sx / 2, -t / 2, zc), (sx / 2, t / 2, hz)),  # south
        ((sx / 2, sy + t / 2, zc), (sx / 2, t / 2, hz)),  # north
    ]


def build_boundary(client: int, world: World) -> list[int]:
    """The berm as four static boxes in `client`; returns their body ids."""
    ids = []
    for centre, half in berm_boxes(world):
        shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=list(half), physicsClientId=client)
        body = p.createMultiBody(0, shape, -1, list(centre), physicsClientId=client)
        # slippery: with grip the wheels climb a vertical face and tip the robot over onto it (measured)
        p.changeDynamics(body, -1, lateralFriction=BERM_FRICTION, restitution=0.0, physicsClientId=client)
        p.setCollisionFilterGroupMask(body, -1, WALL, ROBOT, physicsClientId=client)
        ids.append(body)
    return ids


def exit_reason(world: World, position: np.ndarray) -> str | None:
    """'left_world: ...' when the true base position is outside the world or fallen below the terrain."""
    x, y, z = (float(v) for v in position[:3])
    sx, sy = world.size
    if not np.isfinite([x, y, z]).all():
        return f"left_world: position ({x}, {y}, {z}) is not finite"
    m = OUTSIDE_MARGIN
    if x < -m or y < -m or x > sx + m or y > sy + m:
        return f"left_world: ({x:.1f}, {y:.1f}) is outside the world [0, {sx:g}] x [0, {sy:g}]"
    ground = float(world.height_at(np.array([x, y])))
    if z < ground - FALL_DEPTH:
        return f"left_world: fell to z = {z:.1f} m, {ground - z:.1f} m below the terrain at ({x:.1f}, {y:.1f})"
    return None
