"""Turn a World into pybullet bodies: one heightfield terrain, one static cylinder per bush.

Collision groups. pybullet (measured, 3.2.7) lets two bodies collide when A.group & B.mask OR
B.group & A.mask is non-zero, so a pair is kept apart only if both are zero. A ray has group 1
(RAY) and hits a body when body.group & ray_mask AND 1 & body.mask are non-zero.
  robot   group ROBOT,   mask TERRAIN | RIGID   → drives on terrain, stopped by rigid bushes
  terrain group TERRAIN, mask RAY | ROBOT
  rigid   group RIGID,   mask RAY | ROBOT
  soft    group SOFT,    mask RAY               → no contact with the robot, still seen by rays
Lidar rays use collisionFilterMask = TERRAIN | RIGID | SOFT: ground and every bush, never the robot.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as p

from sim.world import World

RAY, ROBOT, TERRAIN, RIGID, SOFT = 1, 2, 4, 8, 16
RAY_MASK = TERRAIN | RIGID | SOFT
BUSH_FRICTION = 0.4
SOFT_COLOUR = (0.35, 0.75, 0.3, 0.6)
RIGID_COLOUR = (0.2, 0.4, 0.15, 1.0)


@dataclass
class SceneBodies:
    """Body ids of the built scene and a lookup from pybullet body id to bush index (-1: not a bush)."""

    terrain_id: int
    bush_ids: np.ndarray  # (N,) body id of each bush (-1: not built, see build_scene)
    body_to_bush: np.ndarray  # (max_id + 1,) bush index per body id, -1 otherwise


def build_terrain(client: int, world: World, gui: bool = False) -> int:
    """Create the heightfield body so that vertex (i, j) sits at world (i*res, j*res, heights[j, i])."""
    h = world.heights
    ny, nx = h.shape
    res = world.height_resolution
    shape = p.createCollisionShape(
        p.GEOM_HEIGHTFIELD,
        meshScale=[res, res, 1.0],
        heightfieldData=h.ravel().tolist(),
        numHeightfieldRows=nx,
        numHeightfieldColumns=ny,
        physicsClientId=client,
    )
    # Bullet centres the heightfield's bounding box on the body origin.
    centre = [(nx - 1) * res / 2.0, (ny - 1) * res / 2.0, (float(h.min()) + float(h.max())) / 2.0]
    body = p.createMultiBody(0, shape, -1, centre, physicsClientId=client)
    p.changeDynamics(body, -1, lateralFriction=world.config.terrain.friction, restitution=0.0, physicsClientId=client)
    p.setCollisionFilterGroupMask(body, -1, TERRAIN, RAY | ROBOT, physicsClientId=client)
    if gui:
        p.changeVisualShape(body, -1, rgbaColor=[0.6, 0.5, 0.35, 1.0], physicsClientId=client)
    return body


def build_terrain_mesh(client: int, world: World) -> int:
    """The terrain as a static triangle mesh (BVH): same surface, much faster ray tests than the
    heightfield shape. Each quad is split along the (i+1, j)-(i, j+1) diagonal, as Bullet's heightfield."""
    h = world.heights
    ny, nx = h.shape
    res = world.height_resolution
    gx, gy = np.meshgrid(np.arange(nx) * res, np.arange(ny) * res)
    vertices = np.stack([gx.ravel(), gy.ravel(), h.ravel()], axis=1)
    i = (np.arange(ny - 1)[:, None] * nx + np.arange(nx - 1)[None, :]).ravel()
    triangles = np.concatenate([np.stack([i, i + 1, i + nx], 1), np.stack([i + 1, i + nx + 1, i + nx], 1)])
    shape = p.createCollisionShape(
        p.GEOM_MESH, vertices=vertices.tolist(), indices=triangles.ravel().tolist(), physicsClientId=client
    )
    body = p.createMultiBody(0, shape, -1, [0.0, 0.0, 0.0], physicsClientId=client)
    p.setCollisionFilterGroupMask(body, -1, TERRAIN, RAY | ROBOT, physicsClientId=client)
    return body


def build_bushes(client: int, world: World, gui: bool = False, soft: bool = True) -> np.ndarray:
    """One static cylinder per bush (creation-time loop; a few ms for hundreds of bushes); with
    soft=False only the rigid ones (soft bushes then have body id -1)."""
    b = world.bushes
    ids = np.full(len(b), -1, dtype=np.int64)
    shapes: dict[tuple[float, float], int] = {}
    for i in range(len(b)):
        if not (soft or b.rigid[i]):
            continue
        key = (round(float(b.radius[i]), 3), round(float(b.height[i]), 3))
        shape = shapes.get(key)
        if shape is None:
            shape = p.createCollisionShape(p.GEOM_CYLINDER, radius=key[0], height=key[1], physicsClientId=client)
            shapes[key] = shape
        visual = -1
        if gui:
            visual = p.createVisualShape(
                p.GEOM_CYLINDER,
                radius=key[0],
                length=key[1],
                rgbaColor=RIGID_COLOUR if b.rigid[i] else SOFT_COLOUR,
                physicsClientId=client,
            )
        z = float(b.bottom_z[i]) + key[1] / 2.0
        body = p.createMultiBody(
            0, shape, visual, [float(b.position[i, 0]), float(b.position[i, 1]), z], physicsClientId=client
        )
        if b.rigid[i]:
            p.changeDynamics(body, -1, lateralFriction=BUSH_FRICTION, physicsClientId=client)
        # filters after changeDynamics (which may reset them)
        if b.rigid[i]:
            p.setCollisionFilterGroupMask(body, -1, RIGID, RAY | ROBOT, physicsClientId=client)
        else:
            p.setCollisionFilterGroupMask(body, -1, SOFT, RAY, physicsClientId=client)
        ids[i] = body
    return ids


def build_scene(client: int, world: World, gui: bool = False, soft_bodies: bool = True) -> SceneBodies:
    """Terrain + bushes, plus the body-id → bush-index lookup used to label lidar hits.

    soft_bodies=False leaves the soft bushes out: they never touch the robot (their drag is computed
    from the bush arrays) and the fast lidar tests rays against the arrays, yet as static multibodies
    they cost Bullet more per physics step than everything else in the scene (measured: 0.45 → 0.18 ms
    per step with the 190 bushes of worlds/default.yaml)."""
    terrain = build_terrain(client, world, gui)
    bush_ids = build_bushes(client, world, gui, soft=soft_bodies)
    top = int(max(terrain, int(bush_ids.max()) if bush_ids.size else 0))
    lookup = np.full(top + 2, -1, dtype=np.int64)
    built = bush_ids >= 0
    lookup[bush_ids[built]] = np.flatnonzero(built)
    return SceneBodies(terrain, bush_ids, lookup)
