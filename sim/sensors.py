"""Sensor models: wheel odometry + gyro, semantic lidar (pybullet ray batches), semantic patch.

The lidar and patch return `SemanticScan`s with the same layout, so the mapping module can consume
either. All noise comes from the numpy Generator handed in by the simulator.
"""

from __future__ import annotations

import math

import numpy as np
import pybullet as p

from sim.config import LidarConfig, PatchConfig
from sim.readings import SemanticScan
from sim.scene import RAY_MASK, TERRAIN, SceneBodies
from sim.world import World

MAX_RAYS_PER_BATCH = 16384  # pybullet's limit per rayTestBatch call


def rotation_matrix(q: np.ndarray | tuple[float, ...]) -> np.ndarray:
    """3x3 rotation matrix of a quaternion (x, y, z, w)."""
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def yaw_of(q: np.ndarray | tuple[float, ...]) -> float:
    """Heading (rad) of a quaternion (x, y, z, w)."""
    x, y, z, w = q
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def wrap_angle(a: float) -> float:
    """Angle wrapped to [-pi, pi)."""
    return (a + math.pi) % (2 * math.pi) - math.pi


class WheelOdometry:
    """Dead reckoning from measured wheel speeds (forward speed) and a noisy gyro (yaw rate).

    Integrated every physics step, so wheel slip (spinning against a rigid bush) turns straight into
    pose drift, as on the real robot.
    """

    def __init__(self, wheel_radius: float, rng: np.random.Generator, noise_std: float, bias_std: float, dt: float):
        self.wheel_radius, self.dt = wheel_radius, dt
        self.rng, self.noise_std = rng, noise_std
        self.bias = float(rng.normal(0.0, bias_std)) if bias_std > 0 else 0.0
        self._noise = np.zeros(0)
        self._k = 0
        self.x = self.y = self.yaw = 0.0
        self.forward_speed = self.yaw_rate = 0.0
        self.wheel_speeds = [0.0] * 4

    def reset(self, x: float, y: float, yaw: float) -> None:
        """Start the estimate at (x, y, yaw) (the odom frame coincides with the world at reset)."""
        self.x, self.y, self.yaw = float(x), float(y), float(yaw)
        self.forward_speed = self.yaw_rate = 0.0

    def _next_noise(self) -> float:
        if self._k >= self._noise.shape[0]:
            self._noise = self.rng.normal(0.0, self.noise_std, 4096) if self.noise_std > 0 else np.zeros(4096)
            self._k = 0
        v = float(self._noise[self._k])
        self._k += 1
        return v

    def update(self, wheel_speeds: list[float], true_yaw_rate: float) -> None:
        """Integrate one physics step from the measured wheel speeds and the true body yaw rate."""
        v = self.wheel_radius * (wheel_speeds[0] + wheel_speeds[1] + wheel_speeds[2] + wheel_speeds[3]) / 4.0
        w = true_yaw_rate + self.bias + self._next_noise()
        mid = self.yaw + 0.5 * w * self.dt
        self.x += v * math.cos(mid) * self.dt
        self.y += v * math.sin(mid) * self.dt
        self.yaw = wrap_angle(self.yaw + w * self.dt)
        self.forward_speed, self.yaw_rate, self.wheel_speeds = v, w, wheel_speeds


def lidar_directions(cfg: LidarConfig) -> np.ndarray:
    """Unit ray directions in the sensor frame, (elevations x azimuths, 3), elevation-major."""
    az = np.arange(cfg.azimuth_count) * (2 * np.pi / cfg.azimuth_count)
    el = np.radians(np.asarray(cfg.elevations_deg, dtype=float))
    ce, se = np.cos(el)[:, None], np.sin(el)[:, None]
    d = np.stack(np.broadcast_arrays(ce * np.cos(az)[None, :], ce * np.sin(az)[None, :], se), axis=-1)
    return d.reshape(-1, 3)


def ray_cylinder_hits(
    origin: np.ndarray,
    directions: np.ndarray,
    max_range: float,
    centres: np.ndarray,
    radii: np.ndarray,
    bottoms: np.ndarray,
    tops: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """First hit of each ray with a set of vertical cylinders (side or top cap), vectorised.

    Rays start at `origin` (3,) along unit `directions` (N, 3). Only (ray, cylinder) pairs whose
    azimuths overlap are tested: rays are sorted by azimuth once, each cylinder takes the azimuth
    window it subtends. Cylinders containing the origin's xy are ignored. Returns (distance (N,) with
    inf for no hit, cylinder index (N,) with -1 for no hit).
    """
    n = directions.shape[0]
    best = np.full(n, np.inf)
    which = np.full(n, -1, dtype=np.int64)
    if centres.shape[0] == 0 or n == 0:
        return best, which
    rel = centres - origin[:2]
    dist = np.hypot(rel[:, 0], rel[:, 1])
    near = np.flatnonzero((dist > radii) & (dist - radii < max_range))
    if near.size == 0:
        return best, which
    theta = np.arctan2(rel[near, 1], rel[near, 0])
    half = np.arcsin(np.clip(radii[near] / dist[near], 0.0, 1.0)) + 1e-9
    phi = np.arctan2(directions[:, 1], directions[:, 0])
    order = np.argsort(phi, kind="stable")
    phi_sorted = phi[order]
    two_pi = 2.0 * np.pi
    phi_ext = np.concatenate([phi_sorted - two_pi, phi_sorted, phi_sorted + two_pi])
    order_ext = np.concatenate([order, order, order])
    lo = np.searchsorted(phi_ext, theta - half, side="left")
    hi = np.searchsorted(phi_ext, theta + half, side="right")
    counts = np.minimum(hi - lo, n)
    total = int(counts.sum())
    if total == 0:
        return best, which
    cyl = np.repeat(near, counts)
    start = np.repeat(lo, counts)
    offset = np.arange(total) - np.repeat(np.cumsum(counts) - counts, counts)
    ray = order_ext[start + offset]
    d = directions[ray]
    ox = origin[0] - centres[cyl, 0]
    oy = origin[1] - centres[cyl, 1]
    r = radii[cyl]
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    b = ox * d[:, 0] + oy * d[:, 1]
    c = ox * ox + oy * oy - r * r
    disc = b * b - a * c
    with np.errstate(invalid="ignore", divide="ignore"):
        t_side = (-b - np.sqrt(np.maximum(disc, 0.0))) / a
        z_side = origin[2] + t_side * d[:, 2]
        side_ok = (disc > 0) & (a > 1e-12) & (t_side >= 0) & (z_side >= bottoms[cyl]) & (z_side <= tops[cyl])
        t_cap = (tops[cyl] - origin[2]) / d[:, 2]
        px, py = ox + t_cap * d[:, 0], oy + t_cap * d[:, 1]
        cap_ok = (d[:, 2] < 0) & (origin[2] > tops[cyl]) & (px * px + py * py <= r * r)
    t = np.minimum(np.where(side_ok, t_side, np.inf), np.where(cap_ok, t_cap, np.inf))
    t[t > max_range] = np.inf
    np.minimum.at(best, ray, t)
    winner = np.isfinite(t) & (t == best[ray])
    which[ray[winner]] = cyl[winner]
    return best, which


class SemanticLidar:
    """Ray-cast lidar: each hit gets the ground class at the hit point, or the bush's class.

    backend `fast`: ground hits from pybullet rayTestBatch in `ray_client` (a pybullet client that holds
    only the terrain), bush hits from the exact vectorised ray/cylinder test above; the nearer wins.
    Bullet's own convex ray test costs ~15 us per ray with a few hundred cylinders (45 ms per 3072-ray
    scan, measured), even for bodies excluded by the ray mask, so the bushes are kept out of its way.
    backend `bullet`: one rayTestBatch against the full physics scene (same result, slow; validation).
    """

    def __init__(self, client: int, cfg: LidarConfig, world: World, scene: SceneBodies, ray_client: int | None = None):
        self.client, self.cfg, self.world, self.scene = client, cfg, world, scene
        self.ray_client = client if ray_client is None else ray_client
        self.directions = lidar_directions(cfg)
        self.mount = np.asarray(cfg.mount, dtype=float)
        b = world.bushes
        self._bush = (b.position, b.radius, b.bottom_z, b.top_z)

    @property
    def ray_count(self) -> int:
        return int(self.directions.shape[0])

    def _bullet_rays(
        self, client: int, origin: np.ndarray, dirs: np.ndarray, mask: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        to = np.ascontiguousarray(origin + dirs * self.cfg.max_range)
        frm = np.ascontiguousarray(np.broadcast_to(origin, to.shape))
        results: list = []
        for start in range(0, to.shape[0], MAX_RAYS_PER_BATCH):
            stop = start + MAX_RAYS_PER_BATCH
            results += p.rayTestBatch(  # numpy arrays in: the same rays, a quarter cheaper than lists
                frm[start:stop],
                to[start:stop],
                numThreads=self.cfg.threads,
                collisionFilterMask=mask,
                physicsClientId=client,
            )
        ids, _links, fractions, positions, _normals = zip(*results)
        return (
            np.asarray(ids, dtype=np.int64),
            np.asarray(fractions, dtype=float) * self.cfg.max_range,
            np.asarray(positions, dtype=float).reshape(-1, 3),
        )

    def scan(self, stamp_ns: int, base_position: np.ndarray, base_orientation: np.ndarray) -> SemanticScan:
        """Cast all rays from the sensor at the given true base pose."""
        rot = rotation_matrix(base_orientation)
        origin = base_position + rot @ self.mount
        dirs = self.directions @ rot.T
        if self.cfg.backend == "bullet":
            body, _dist, pts = self._bullet_rays(self.ray_client, origin, dirs, RAY_MASK)
            hit = body >= 0
            body, pts = body[hit], pts[hit]
            lookup = self.scene.body_to_bush
            bush = np.where(body < lookup.shape[0], lookup[np.minimum(body, lookup.shape[0] - 1)], -1)
        else:
            body, ground_dist, ground_pts = self._bullet_rays(self.ray_client, origin, dirs, TERRAIN)
            ground_dist = np.where(body >= 0, ground_dist, np.inf)
            bush_dist, bush_idx = ray_cylinder_hits(origin, dirs, self.cfg.max_range, *self._bush)
            use_bush = bush_dist < ground_dist
            dist = np.minimum(bush_dist, ground_dist)
            hit = np.isfinite(dist)
            pts = np.where(use_bush[:, None], origin + dirs * np.where(use_bush, bush_dist, 0.0)[:, None], ground_pts)[
                hit
            ]
            bush = np.where(use_bush, bush_idx, -1)[hit]
        labels = self.world.class_at(pts[:, :2])
        labels[bush >= 0] = self.world.bushes.label
        base_pts = (pts - base_position) @ rot
        return SemanticScan(
            stamp_ns, "lidar", pts, base_pts, labels.astype(np.int8), bush.astype(np.int32), self.mount.copy()
        )


def semantic_patch(
    world: World, cfg: PatchConfig, stamp_ns: int, base_position: np.ndarray, base_orientation: np.ndarray
) -> SemanticScan:
    """Ground-truth classes of the cells of a world-aligned square window around the robot.

    One point per cell centre (on the terrain surface); cells outside the world are left out.
    """
    res, hs = cfg.resolution, cfg.half_size
    px, py = float(base_position[0]), float(base_position[1])
    xs = (np.arange(math.floor((px - hs) / res), math.ceil((px + hs) / res)) + 0.5) * res
    ys = (np.arange(math.floor((py - hs) / res), math.ceil((py + hs) / res)) + 0.5) * res
    xs = xs[(xs >= 0) & (xs <= world.size[0])]
    ys = ys[(ys >= 0) & (ys <= world.size[1])]
    gx, gy = np.meshgrid(xs, ys)
    xy = np.stack([gx.ravel(), gy.ravel()], axis=-1)
    labels = world.class_at(xy)
    keep = labels >= 0
    xy, labels = xy[keep], labels[keep]
    pts = np.concatenate([xy, world.height_at(xy)[:, None]], axis=1)
    rot = rotation_matrix(base_orientation)
    base_pts = (pts - base_position) @ rot
    return SemanticScan(
        stamp_ns, "patch", pts, base_pts, labels, np.full(labels.shape, -1, dtype=np.int32), np.zeros(3)
    )
