"""A segmentation network's output, simulated: occluded views, range-dependent correlated errors, probabilities.

    seg = SegmentationSensor(cfg, world, lidar, ray_client, seed)
    scans = seg.scan(stamp_ns, base_position, base_orientation)   # camera view (+ the lidar's hits)

What is seen: pybullet ray batches from a forward camera (a frustum of ground samples, SegmentationConfig)
and, optionally, the lidar's own rays; the first thing a ray hits is the seen point, so the ground behind a
bush or beyond a crest is not seen. What is reported: per point a class-probability vector from the error
model documented in `SegmentationConfig` (sim/config.py): accuracy falling with range, a per-class confusion,
errors decided by a latent world-anchored Gaussian field that is smooth in space and evolves in time (a
region is misread consistently for a while), calibrated or over-confident probabilities. Rigid and soft
bushes look alike (both the bush class). Deterministic in the simulator seed (a random stream of its own).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as p

from sim.config import SegmentationConfig
from sim.readings import SemanticScan
from sim.scene import TERRAIN
from sim.sensors import MAX_RAYS_PER_BATCH, SemanticLidar, ray_cylinder_hits, rotation_matrix, yaw_of
from sim.world import World

MAX_FIELD_CELLS = 1 << 20  # the latent field's resolution coarsens on worlds larger than this many cells

# Φ (the standard normal CDF) by table: numpy has no erf, and the latent field only needs ~1e-6 accuracy
_PHI_X = np.linspace(-8.0, 8.0, 8001)
_PHI_Y = np.array([0.5 * math.erfc(-x / math.sqrt(2.0)) for x in _PHI_X])


def normal_cdf(x: np.ndarray) -> np.ndarray:
    """Φ(x), elementwise (table interpolation, |error| < 1e-6)."""
    return np.interp(x, _PHI_X, _PHI_Y)


@dataclass(frozen=True)
class ErrorModel:
    """The configured error model over a world's classes, as arrays.

    error(r)[i] is P(class i is misread) at horizontal range r; confusion[i, j] is P(read as j | i misread)
    (zero diagonal, rows sum to 1 where the class has somewhere to go).
    """

    accuracy_near: float
    range_near: float
    accuracy_far: float
    range_far: float
    error_scale: np.ndarray  # (C,)
    confusion: np.ndarray  # (C, C)
    calibration: str
    overconfidence: float
    ideal: bool

    @classmethod
    def from_config(cls, cfg: SegmentationConfig, classes: list[str]) -> ErrorModel:
        c = len(classes)
        scale = np.array([float(cfg.error_scale.get(name, 1.0)) for name in classes])
        confusion = np.zeros((c, c))
        for i, name in enumerate(classes):
            row = cfg.confusion.get(name, {})
            weights = np.array([float(row.get(other, 0.0)) if j != i else 0.0 for j, other in enumerate(classes)])
            if weights.sum() <= 0:  # not in the table (or only to classes this world lacks): uniform errors
                weights = np.ones(c)
                weights[i] = 0.0
            total = weights.sum()
            confusion[i] = weights / total if total > 0 else 0.0
        if c == 1:
            scale[:] = 0.0  # one class: nothing to misread it as
        return cls(
            cfg.accuracy_near,
            cfg.range_near,
            cfg.accuracy_far,
            cfg.range_far,
            scale,
            confusion,
            cfg.calibration,
            cfg.overconfidence,
            cfg.ideal,
        )

    @property
    def num_classes(self) -> int:
        return int(self.confusion.shape[0])

    def accuracy(self, range_m: np.ndarray) -> np.ndarray:
        """a(r): linear from accuracy_near at range_near to accuracy_far at range_far, clamped outside."""
        t = np.clip((np.asarray(range_m, dtype=float) - self.range_near) / (self.range_far - self.range_near), 0, 1)
        return self.accuracy_near + t * (self.accuracy_far - self.accuracy_near)

    def error_rate(self, true_class: np.ndarray, range_m: np.ndarray) -> np.ndarray:
        """e_i(r) of each point: P(misread) given its true class and range."""
        if self.ideal:
            return np.zeros(np.shape(range_m))
        return np.minimum(1.0, self.error_scale[true_class] * (1.0 - self.accuracy(range_m)))

    def confusion_at(self, range_m: float) -> np.ndarray:
        """(C, C) P(read as j | true i) at one range: the model's confusion matrix."""
        c = self.num_classes
        err = self.error_rate(np.arange(c), np.full(c, float(range_m)))
        return np.diag(1.0 - err) + err[:, None] * self.confusion

    def probabilities(self, reported: np.ndarray, range_m: np.ndarray) -> np.ndarray:
        """(N, C) float32 class probabilities the network reports for its reading `reported` at `range_m`.

        calibrated: the posterior P(true = i | read j, r) under a uniform class prior, i.e. column j of
        the confusion at r, normalised; over-confident: the mass off the read class shrunk to
        `overconfidence` of that. Ideal: one-hot.
        """
        c, n = self.num_classes, reported.shape[0]
        if self.ideal or c == 1:
            out = np.zeros((n, c), dtype=np.float32)
            out[np.arange(n), reported] = 1.0
            return out
        err = np.minimum(1.0, self.error_scale[None, :] * (1.0 - self.accuracy(range_m))[:, None])  # (N, C): e_i(r)
        likelihood = err * self.confusion[:, reported].T  # (N, C): P(read j | true i), i != j
        likelihood[np.arange(n), reported] = 1.0 - err[np.arange(n), reported]
        posterior = likelihood / np.maximum(likelihood.sum(axis=1, keepdims=True), 1e-12)
        if self.calibration == "overconfident":
            off = posterior.copy()
            off[np.arange(n), reported] = 0.0
            posterior = off * self.overconfidence
            posterior[np.arange(n), reported] = 1.0 - posterior.sum(axis=1)
        return posterior.astype(np.float32)


class CorrelatedErrorField:
    """A latent standard-normal field g(x, y, t) over the world: white noise smoothed by a Gaussian kernel
    (std `length_m`) in space, AR(1) in time (time constant `time_s`). N(0, 1) at every point and time, so
    u = Φ(g) is uniform and "misread iff u < e" happens with probability exactly e, in patches.
    """

    def __init__(
        self, size: tuple[float, float], length_m: float, time_s: float, resolution: float, rng: np.random.Generator
    ):
        margin = 3.0 * length_m
        res = float(resolution)
        while ((size[0] + 2 * margin) / res) * ((size[1] + 2 * margin) / res) > MAX_FIELD_CELLS:
            res *= 2.0
        self.resolution, self.margin = res, margin
        rows = int(math.ceil((size[1] + 2 * margin) / res)) + 1
        cols = int(math.ceil((size[0] + 2 * margin) / res)) + 1
        self.shape = (rows, cols)
        self.time_s, self.rng = float(time_s), rng
        fy = np.fft.fftfreq(rows, d=res)[:, None]
        fx = np.fft.rfftfreq(cols, d=res)[None, :]
        kernel = np.exp(-2.0 * (math.pi * length_m) ** 2 * (fx**2 + fy**2))  # FT of a unit-mass Gaussian
        # the smoothed noise's exact (circular) autocovariance: irfft of |K|²; scale K for unit variance
        acov = np.fft.irfft2(kernel**2, s=self.shape)
        self._kernel = kernel / math.sqrt(float(acov[0, 0]))
        corr = acov / acov[0, 0]
        self._corr_x, self._corr_y, self._corr_xy = float(corr[0, 1]), float(corr[1, 0]), float(corr[1, 1])
        self.values = self._fresh()
        self.t_ns: int | None = None

    def _fresh(self) -> np.ndarray:
        noise = self.rng.standard_normal(self.shape)
        return np.fft.irfft2(np.fft.rfft2(noise) * self._kernel, s=self.shape)

    def advance(self, t_ns: int) -> None:
        """Move the field on to sim time t_ns: g ← ρ g + √(1 − ρ²) g_new, ρ = exp(−Δt / time_s)."""
        if self.t_ns is None:
            self.t_ns = t_ns
            return
        dt = (t_ns - self.t_ns) * 1e-9
        if dt <= 0:
            return
        rho = math.exp(-dt / self.time_s)
        self.values = rho * self.values + math.sqrt(1.0 - rho * rho) * self._fresh()
        self.t_ns = t_ns

    def at(self, xy: np.ndarray) -> np.ndarray:
        """g at world points xy (N, 2): bilinear between field cells, rescaled to unit variance (mixing
        correlated cells lowers the variance by a known amount)."""
        u = np.clip((xy[:, 0] + self.margin) / self.resolution, 0, self.shape[1] - 1 - 1e-9)
        v = np.clip((xy[:, 1] + self.margin) / self.resolution, 0, self.shape[0] - 1 - 1e-9)
        i, j = np.floor(u).astype(np.intp), np.floor(v).astype(np.intp)
        fu, fv = u - i, v - j
        g = self.values
        w00, w10, w01, w11 = (1 - fu) * (1 - fv), fu * (1 - fv), (1 - fu) * fv, fu * fv
        mixed = w00 * g[j, i] + w10 * g[j, i + 1] + w01 * g[j + 1, i] + w11 * g[j + 1, i + 1]
        variance = (
            w00**2
            + w10**2
            + w01**2
            + w11**2
            + 2 * self._corr_x * (w00 * w10 + w01 * w11)
            + 2 * self._corr_y * (w00 * w01 + w10 * w11)
            + 2 * self._corr_xy * (w00 * w11 + w10 * w01)
        )
        return mixed / np.sqrt(variance)


class SegmentationSensor:
    """Camera (+ lidar) segmentation with the configured error model; one SemanticScan per view and scan."""

    def __init__(
        self,
        cfg: SegmentationConfig,
        world: World,
        lidar: SemanticLidar | None,
        ray_client: int,
        rng: np.random.Generator,
    ):
        self.cfg, self.world, self.lidar, self.ray_client = cfg, world, lidar, ray_client
        self.model = ErrorModel.from_config(cfg, list(world.classes))
        self.field = CorrelatedErrorField(
            world.size, cfg.correlation_length_m, cfg.correlation_time_s, cfg.field_resolution, rng
        )
        self.rng = rng  # the sampling jitter: the same stream as the field, so one seed fixes both
        self.mount = np.asarray(cfg.mount, dtype=float)
        b = world.bushes
        self._bush = (b.position, b.radius, b.bottom_z, b.top_z)
        self._rings = self._ring_layout()

    def _ring_layout(self) -> tuple[np.ndarray, np.ndarray]:
        """Ground samples of the frustum as rings: ring k at range min_range + (k + jitter)·spacing with
        ceil(fov·r / spacing) azimuths, so samples lie `spacing` apart along and across the range."""
        cfg = self.cfg
        n_rings = max(1, int(math.ceil((cfg.max_range - cfg.min_range) / cfg.spacing)))
        ring = np.arange(n_rings)
        outer = cfg.min_range + (ring + 1.0) * cfg.spacing
        counts = np.maximum(1, np.ceil(math.radians(cfg.fov_deg) * outer / cfg.spacing)).astype(np.int64)
        return ring, counts

    @property
    def samples_per_scan(self) -> int:
        return int(self._rings[1].sum())

    def camera_targets(self, x: float, y: float, yaw: float) -> np.ndarray:
        """(N, 2) world xy of this scan's ground samples (jittered by a fresh draw per scan)."""
        cfg = self.cfg
        ring, counts = self._rings
        jitter_range, jitter_azimuth = self.rng.random(2)
        ranges = np.minimum(cfg.min_range + (ring + jitter_range) * cfg.spacing, cfg.max_range)
        r = np.repeat(ranges, counts)
        n = np.repeat(counts, counts)
        index = np.arange(r.shape[0]) - np.repeat(np.cumsum(counts) - counts, counts)
        fov = math.radians(cfg.fov_deg)
        azimuth = yaw - fov / 2 + (index + jitter_azimuth) * fov / n
        return np.stack([x + r * np.cos(azimuth), y + r * np.sin(azimuth)], axis=1)

    def _first_hits(self, origin: np.ndarray, ends: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """First hit along each segment origin → ends (N, 3): (hit mask, points (M, 3), bush index (M,) or −1)."""
        delta = ends - origin
        length = np.linalg.norm(delta, axis=1)
        dirs = delta / np.maximum(length, 1e-9)[:, None]
        frm = np.ascontiguousarray(np.broadcast_to(origin, ends.shape))
        ends = np.ascontiguousarray(ends)
        fractions = np.empty(ends.shape[0])
        hit_ground = np.zeros(ends.shape[0], dtype=bool)
        for start in range(0, ends.shape[0], MAX_RAYS_PER_BATCH):
            stop = start + MAX_RAYS_PER_BATCH
            # numpy arrays in, and only (body, fraction) read back: a quarter of the cost of lists and positions
            results = p.rayTestBatch(
                frm[start:stop],
                ends[start:stop],
                numThreads=1,
                collisionFilterMask=TERRAIN,
                physicsClientId=self.ray_client,
            )
            hit_ground[start:stop] = [r[0] >= 0 for r in results]
            fractions[start:stop] = [r[2] for r in results]
        ground_dist = np.where(hit_ground, fractions * length, np.inf)
        ground_pts = origin + dirs * np.where(hit_ground, ground_dist, 0.0)[:, None]
        bush_dist, bush_idx = ray_cylinder_hits(origin, dirs, float(length.max(initial=0.0)), *self._bush)
        bush_dist = np.where(bush_dist <= length, bush_dist, np.inf)
        use_bush = bush_dist < ground_dist
        dist = np.minimum(bush_dist, ground_dist)
        hit = np.isfinite(dist)
        pts = np.where(use_bush[:, None], origin + dirs * np.where(use_bush, bush_dist, 0.0)[:, None], ground_pts)
        return hit, pts[hit], np.where(use_bush, bush_idx, -1)[hit]

    def camera_scan(self, stamp_ns: int, base_position: np.ndarray, base_orientation: np.ndarray) -> SemanticScan:
        """The camera's view now: ground samples of the frustum, each seen where its ray first hits."""
        rot = rotation_matrix(base_orientation)
        origin = base_position + rot @ self.mount
        yaw = yaw_of(base_orientation)
        targets = self.camera_targets(float(base_position[0]), float(base_position[1]), yaw)
        ground = np.concatenate([targets, self.world.height_at(targets)[:, None]], axis=1)
        # aim a little past the ground point, so an unobstructed ray ends on the ground, not short of it
        ends = origin + (ground - origin) * 1.02
        _hit, pts, bush = self._first_hits(origin, ends)
        return self._segment(stamp_ns, "camera", pts, bush, origin, base_position, rot, self.mount)

    def lidar_scan(self, stamp_ns: int, base_position: np.ndarray, base_orientation: np.ndarray) -> SemanticScan:
        """The lidar's hits (its own rays) with segmented classes."""
        assert self.lidar is not None
        raw = self.lidar.scan(stamp_ns, base_position, base_orientation)
        rot = rotation_matrix(base_orientation)
        origin = base_position + rot @ raw.sensor_origin
        return self._segment(
            stamp_ns, "lidar", raw.points_world, raw.bush_index, origin, base_position, rot, raw.sensor_origin
        )

    def _segment(
        self,
        stamp_ns: int,
        view: str,
        pts: np.ndarray,
        bush: np.ndarray,
        origin: np.ndarray,
        base_position: np.ndarray,
        rot: np.ndarray,
        sensor_origin: np.ndarray,
    ) -> SemanticScan:
        """Seen points (world) → the network's reading: classes and probabilities from the error model."""
        true = self.world.class_at(pts[:, :2]).astype(np.int64)
        true[bush >= 0] = self.world.bushes.label
        keep = true >= 0  # off the world: nothing to read
        pts, bush, true = pts[keep], bush[keep], true[keep]
        range_m = np.hypot(pts[:, 0] - origin[0], pts[:, 1] - origin[1])
        self.field.advance(stamp_ns)
        u = normal_cdf(self.field.at(pts[:, :2]))
        err = self.model.error_rate(true, range_m)
        misread = u < err
        reported = true.copy()
        if misread.any():
            # where misread, u / e is uniform on [0, 1): it picks the wrong class by the confusion row
            pick = u[misread] / err[misread]
            cumulative = np.cumsum(self.model.confusion[true[misread]], axis=1)
            reported[misread] = np.minimum((pick[:, None] >= cumulative).sum(axis=1), self.model.num_classes - 1)
        probs = self.model.probabilities(reported, range_m)
        base_pts = (pts - base_position) @ rot
        return SemanticScan(
            stamp_ns,
            "segmentation",
            pts,
            base_pts,
            reported.astype(np.int8),
            bush.astype(np.int32),
            np.asarray(sensor_origin, dtype=float).copy(),
            probabilities=probs,
            true_labels=true.astype(np.int8),
            view=view,
        )

    def scan(self, stamp_ns: int, base_position: np.ndarray, base_orientation: np.ndarray) -> list[SemanticScan]:
        """Every view now: the camera, then the lidar (when `lidar` is on)."""
        scans = [self.camera_scan(stamp_ns, base_position, base_orientation)]
        if self.cfg.lidar and self.lidar is not None:
            scans.append(self.lidar_scan(stamp_ns, base_position, base_orientation))
        return scans
