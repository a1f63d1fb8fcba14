"""The world as data (pure numpy, no physics): terrain heights, ground classes, bushes, areas.

Everything random is drawn from a numpy Generator seeded from the world seed, in a fixed order, so
one (config, seed) pair always gives the same world. `sim.scene` turns a World into pybullet bodies.

Grid convention (docs/concepts/design.md): row-major (rows = H along y, cols = W along x); `origin` is the world
position of cell (0, 0)'s corner; labels are int8 indices into `classes`, -1 = unknown/outside.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import cast

import numpy as np

from sim.config import UNKNOWN_LABEL, Bounds, RegionConfig, WorldConfig, check_world_config, load_world_config

BUSH_SINK = 0.1  # m a bush cylinder reaches below the terrain (so it stands on slopes without gaps)


@dataclass(frozen=True)
class SemanticGrid:
    """Ground-truth class grid: labels[H, W] int8 (-1 unknown), origin (x, y) of cell (0,0)'s corner."""

    labels: np.ndarray
    origin: tuple[float, float]
    resolution: float
    classes: tuple[str, ...]

    @property
    def shape(self) -> tuple[int, int]:
        return self.labels.shape

    def class_at(self, xy: np.ndarray) -> np.ndarray:
        """Labels at world points xy[..., 2] (nearest cell; -1 outside)."""
        return _lookup(self.labels, self.origin, self.resolution, np.asarray(xy, dtype=float))


@dataclass(frozen=True)
class Bushes:
    """All bushes, one entry per bush (arrays of length N)."""

    position: np.ndarray  # (N, 2) centre x, y (m)
    ground_z: np.ndarray  # (N,) terrain height at the centre (m)
    radius: np.ndarray  # (N,) m
    height: np.ndarray  # (N,) m
    rigid: np.ndarray  # (N,) bool: static obstacle (True) or soft, drag-only (False)
    drag_linear: np.ndarray  # (N,) N per m/s (0 for rigid bushes)
    drag_quadratic: np.ndarray  # (N,) N per (m/s)^2 (0 for rigid bushes)
    label: int  # class index the sensors report for a bush

    @property
    def bottom_z(self) -> np.ndarray:
        """(N,) z of each bush's base (sunk BUSH_SINK below the terrain at its centre)."""
        return self.ground_z - BUSH_SINK

    @property
    def top_z(self) -> np.ndarray:
        """(N,) z of each bush's top."""
        return self.ground_z - BUSH_SINK + self.height

    def __len__(self) -> int:
        return int(self.radius.shape[0])

    @property
    def rigid_count(self) -> int:
        return int(self.rigid.sum())

    def records(self) -> list[dict]:
        """The bush list as plain dicts (x, y, radius, height, rigid), e.g. for JSON export or plots."""
        return [
            dict(x=float(p[0]), y=float(p[1]), radius=float(r), height=float(h), rigid=bool(g))
            for p, r, h, g in zip(self.position, self.radius, self.height, self.rigid)
        ]


def _lookup(labels: np.ndarray, origin: tuple[float, float], resolution: float, xy: np.ndarray) -> np.ndarray:
    col = np.floor((xy[..., 0] - origin[0]) / resolution)
    row = np.floor((xy[..., 1] - origin[1]) / resolution)
    h, w = labels.shape
    inside = (col >= 0) & (col < w) & (row >= 0) & (row < h) & np.isfinite(col) & np.isfinite(row)
    out = np.full(xy.shape[:-1], UNKNOWN_LABEL, dtype=np.int8)
    out[inside] = labels[row[inside].astype(np.intp), col[inside].astype(np.intp)]
    return out


def _smooth_noise(rng: np.random.Generator, shape: tuple[int, int], sigma_cells: float) -> np.ndarray:
    """White noise low-passed with a Gaussian (FFT), zero mean, unit-ish variance."""
    h, w = shape
    pad = int(np.ceil(3 * sigma_cells))
    white = rng.standard_normal((h + 2 * pad, w + 2 * pad))
    fy = np.fft.fftfreq(white.shape[0])[:, None]
    fx = np.fft.rfftfreq(white.shape[1])[None, :]
    kernel = np.exp(-2.0 * (np.pi * sigma_cells) ** 2 * (fx**2 + fy**2))
    field = np.fft.irfft2(np.fft.rfft2(white) * kernel, s=white.shape)[pad : pad + h, pad : pad + w]
    return (field - field.mean()) / (field.std() + 1e-12)


class World:
    """A generated world: `World(config, seed)` or `World.load('worlds/default.yaml', seed)`."""

    def __init__(self, config: WorldConfig, seed: int = 0):
        check_world_config(config)
        self.config = config
        self.seed = int(seed)
        self.classes: tuple[str, ...] = tuple(config.classes)
        self.size = (float(config.size[0]), float(config.size[1]))
        self.areas: dict[str, Bounds] = {k: cast(Bounds, tuple(map(float, v))) for k, v in config.areas.items()}
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, 0x5EED]))
        self.height_resolution = float(config.terrain.resolution)
        self.heights = self._make_heights(rng)
        self.label_resolution = float(config.ground.resolution)
        self.labels = self._make_labels(rng)
        self.bushes = self._make_bushes(rng)
        drag = np.zeros((len(self.classes), 2))
        for name, phys in config.ground_physics.items():
            drag[self.classes.index(name)] = (phys.drag_linear, phys.drag_quadratic)
        self.ground_drag = drag  # (C, 2): linear, quadratic drag per class

    @classmethod
    def load(cls, path: str | Path = "worlds/default.yaml", seed: int = 0) -> World:
        """Load a world config file and generate the world for `seed`."""
        return cls(load_world_config(path), seed)

    # ------------------------------------------------------------------ generation

    def _make_heights(self, rng: np.random.Generator) -> np.ndarray:
        t = self.config.terrain
        nx = int(np.ceil(self.size[0] / t.resolution)) + 1
        ny = int(np.ceil(self.size[1] / t.resolution)) + 1
        x = np.arange(nx) * t.resolution
        y = np.arange(ny) * t.resolution
        k = t.relief_components
        wavelength = t.relief_wavelength * rng.uniform(0.6, 1.6, k)
        direction = rng.uniform(0, 2 * np.pi, k)
        phase = rng.uniform(0, 2 * np.pi, k)
        weight = rng.uniform(0.5, 1.0, k)
        kx = (2 * np.pi / wavelength * np.cos(direction))[:, None, None]
        ky = (2 * np.pi / wavelength * np.sin(direction))[:, None, None]
        waves = weight[:, None, None] * np.sin(kx * x[None, None, :] + ky * y[None, :, None] + phase[:, None, None])
        h = waves.sum(axis=0) if k else np.zeros((ny, nx))
        peak = np.abs(h).max()
        if peak > 0:
            h = h * (t.relief_amplitude / peak)
        return h.astype(np.float64)  # (ny, nx) vertex heights, vertex (0,0) at world (0,0)

    def _region_mask(
        self, region: RegionConfig, rng: np.random.Generator, cx: np.ndarray, cy: np.ndarray
    ) -> np.ndarray:
        if region.shape == "circle":
            assert region.center is not None and region.radius is not None
            return (cx - region.center[0]) ** 2 + (cy - region.center[1]) ** 2 <= region.radius**2
        b = region.bounds if region.bounds is not None else self.areas[region.area]  # type: ignore[index]
        inside = (cx >= b[0]) & (cx < b[2]) & (cy >= b[1]) & (cy < b[3])
        if region.shape == "rect":
            return inside
        # noise: smooth random blobs filling `fraction` of the bounds
        field = _smooth_noise(rng, cx.shape, region.scale / self.label_resolution / 2.0)
        if not inside.any() or region.fraction <= 0:
            return np.zeros_like(inside)
        threshold = np.quantile(field[inside], 1.0 - region.fraction)
        return inside & (field >= threshold)

    def _make_labels(self, rng: np.random.Generator) -> np.ndarray:
        res = self.label_resolution
        w = int(np.ceil(self.size[0] / res))
        h = int(np.ceil(self.size[1] / res))
        cx = (np.arange(w) + 0.5)[None, :] * res * np.ones((h, 1))
        cy = (np.arange(h) + 0.5)[:, None] * res * np.ones((1, w))
        labels = np.full((h, w), self.classes.index(self.config.ground.base), dtype=np.int8)
        for region in self.config.ground.regions:
            labels[self._region_mask(region, rng, cx, cy)] = self.classes.index(region.fill)
        return labels

    def _make_bushes(self, rng: np.random.Generator) -> Bushes:
        b = self.config.bushes
        res = self.label_resolution
        on = np.isin(self.labels, [self.classes.index(c) for c in b.on_classes])
        rows, cols = np.nonzero(on)
        n_candidates = int(round(b.density * rows.size * res * res))
        pick = rng.integers(0, max(rows.size, 1), n_candidates)
        jitter = rng.random((n_candidates, 2))
        xy = np.empty((n_candidates, 2))
        if rows.size:
            xy[:, 0] = (cols[pick] + jitter[:, 0]) * res
            xy[:, 1] = (rows[pick] + jitter[:, 1]) * res
        radius = rng.uniform(b.radius[0], b.radius[1], n_candidates)
        height = rng.uniform(b.height[0], b.height[1], n_candidates)
        # keep the spawn pose and the route endpoints clear
        clear = (
            [self.config.spawn[:2]] + [r.start[:2] for r in self.config.routes] + [r.goal for r in self.config.routes]
        )
        clear_xy = np.asarray(clear, dtype=float).reshape(-1, 2)
        d_clear = np.linalg.norm(xy[:, None, :] - clear_xy[None, :, :], axis=-1) - radius[:, None]
        ok = (d_clear >= b.keep_clear).all(axis=1)
        if b.edge_margin > 0:  # the whole neighbourhood of the bush must be bush ground (8 probes on a circle)
            angles = np.linspace(0.0, 2 * np.pi, 8, endpoint=False)
            ring = np.stack([np.cos(angles), np.sin(angles)], axis=1)
            probes = xy[:, None, :] + (radius + b.edge_margin)[:, None, None] * ring[None]
            on_ids = [self.classes.index(c) for c in b.on_classes]
            ok &= np.isin(_lookup(self.labels, (0.0, 0.0), res, probes), on_ids).all(axis=1)
        # minimum spacing, greedy in draw order (creation-time loop, vectorised inner test)
        keep = np.zeros(n_candidates, dtype=bool)
        for i in np.flatnonzero(ok):
            kept = keep[:i]
            if kept.any():
                gap = np.linalg.norm(xy[:i][kept] - xy[i], axis=1) - radius[:i][kept] - radius[i]
                if (gap < b.min_gap).any():
                    continue
            keep[i] = True
        xy, radius, height = xy[keep], radius[keep], height[keep]
        n = xy.shape[0]
        rigid = np.zeros(n, dtype=bool)
        rigid[rng.permutation(n)[: int(round(b.rigid_fraction * n))]] = True
        drag_linear = np.where(rigid, 0.0, rng.uniform(b.soft_drag_linear[0], b.soft_drag_linear[1], n))
        drag_quadratic = np.where(rigid, 0.0, rng.uniform(b.soft_drag_quadratic[0], b.soft_drag_quadratic[1], n))
        return Bushes(
            position=xy,
            ground_z=self.height_at(xy),
            radius=radius,
            height=height,
            rigid=rigid,
            drag_linear=drag_linear,
            drag_quadratic=drag_quadratic,
            label=self.classes.index(b.label),
        )

    # ------------------------------------------------------------------ queries

    def class_at(self, xy: np.ndarray) -> np.ndarray:
        """Ground class labels (int8, -1 outside the world) at world points xy[..., 2]."""
        return _lookup(self.labels, (0.0, 0.0), self.label_resolution, np.asarray(xy, dtype=float))

    def class_name(self, label: int) -> str:
        """Class name of a label ('unknown' for -1)."""
        return self.classes[label] if 0 <= label < len(self.classes) else "unknown"

    def height_at(self, xy: np.ndarray) -> np.ndarray:
        """Terrain height (m) at world points xy[..., 2], bilinear between vertices (clamped at edges)."""
        xy = np.asarray(xy, dtype=float)
        ny, nx = self.heights.shape
        u = np.clip(xy[..., 0] / self.height_resolution, 0, nx - 1 - 1e-9)
        v = np.clip(xy[..., 1] / self.height_resolution, 0, ny - 1 - 1e-9)
        i, j = np.floor(u).astype(np.intp), np.floor(v).astype(np.intp)
        fu, fv = u - i, v - j
        h = self.heights
        return (
            (1 - fu) * (1 - fv) * h[j, i]
            + fu * (1 - fv) * h[j, i + 1]
            + (1 - fu) * fv * h[j + 1, i]
            + fu * fv * h[j + 1, i + 1]
        )

    def semantic_grid(self, resolution: float | None = None, bounds: Bounds | None = None) -> SemanticGrid:
        """Ground-truth class grid over `bounds` (default: the whole world) at `resolution` (default:
        the world's own ground resolution). Cells take the class at their centre; -1 outside the world."""
        res = float(resolution or self.label_resolution)
        b = bounds or (0.0, 0.0, self.size[0], self.size[1])
        if bounds is None and abs(res - self.label_resolution) < 1e-12:
            return SemanticGrid(self.labels.copy(), (0.0, 0.0), res, self.classes)
        w = int(np.ceil((b[2] - b[0]) / res - 1e-9))
        h = int(np.ceil((b[3] - b[1]) / res - 1e-9))
        xs = b[0] + (np.arange(w) + 0.5) * res
        ys = b[1] + (np.arange(h) + 0.5) * res
        grid = np.stack(np.broadcast_arrays(xs[None, :], ys[:, None]), axis=-1)
        return SemanticGrid(self.class_at(grid), (float(b[0]), float(b[1])), res, self.classes)

    def in_area(self, name: str, xy: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Whether world points xy[..., 2] lie inside area `name` shrunk by `margin` metres."""
        b = self.areas[name]
        xy = np.asarray(xy, dtype=float)
        return (
            (xy[..., 0] >= b[0] + margin)
            & (xy[..., 0] <= b[2] - margin)
            & (xy[..., 1] >= b[1] + margin)
            & (xy[..., 1] <= b[3] - margin)
        )

    def class_fractions(self, area: str | None = None) -> dict[str, float]:
        """Fraction of cells of each class, over the world or one area."""
        labels = self.labels
        if area is not None:
            b = self.areas[area]
            r = self.label_resolution
            labels = labels[int(b[1] / r) : int(np.ceil(b[3] / r)), int(b[0] / r) : int(np.ceil(b[2] / r))]
        counts = np.bincount(labels.ravel().astype(np.intp), minlength=len(self.classes))
        return {name: float(c) / labels.size for name, c in zip(self.classes, counts)}

    def bushes_in(self, area: str) -> np.ndarray:
        """Boolean mask over bushes whose centre lies inside `area`."""
        return self.in_area(area, self.bushes.position)
