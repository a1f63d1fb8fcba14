"""Generated test worlds: `bushwhack world generate --seed N [--style S] -o FILE`, or `generate_world(N)`.

A generated world is the default world (`configs/worlds/default.yaml`: size, training area, terrain,
ground physics, bushes) with a new test area (x 64–120 m) and new routes, so one speed model learned in
the training area serves every generated world. Deterministic in its seed: the same (seed, style,
options) give the same file byte for byte.

The test area (painted as explicit circles, so its classes do not depend on the simulator's seed —
only the bushes on it do): vegetation blobs at three scales, winding belts (chains of circles), dirt
clearings cut into the vegetation; the rest is open dirt.

Routes are chosen by stated criteria (`RouteCriteria`, checked again on the written file):
- the start is on dirt with a dirt disc of `start_clearance` m around it (the robot stands on dirt);
- a share `goal_in_vegetation` of the goals (default all, as in the paper) lies inside vegetation, at
  `goal_depth` m (min, max) from the nearest dirt; the others on dirt;
- start–goal distance within `length` m;
- straight-line vegetation exposure (fraction of the straight start→goal segment over vegetation)
  spread over `exposure_bands`, routes taken round-robin over the bands;
- a detour: a path into the goal disc (the mission's 3 m) crossing at most half of the straight
  line's vegetation metres. A share `detour_share` of the routes has one (most, not all): without
  it, vegetation cannot be avoided and only the risk of crossing it can be chosen.
Reachability past rigid bushes depends on the bushes, i.e. on the simulator's seed: the benchmark
checks it per trial (`route_reference_time`).

Seed ranges: generator seeds 0–9999 are the development range (look, tune, debug); the benchmark's
headline worlds use seeds from 100000 on (`EVAL_SEED_BASE`), generated at benchmark time and never
committed or tuned on.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, cast

import numpy as np
import yaml

from sim.config import RegionConfig, RouteConfig, WorldConfig, check_world_config, load_world_config
from sim.world import World
from stack.config import Fraction, PosInt, check_config, matches

BASE_WORLD = "worlds/default.yaml"
DEV_SEEDS = range(0, 10_000)  # generator seeds for development: look, tune, debug here
EVAL_SEED_BASE = 100_000  # headline worlds: seeds EVAL_SEED_BASE, +1, ... (never committed)
TEST_AREA = (64.0, 0.0, 120.0, 60.0)
GOAL_KEEP_CLEAR = 1.5  # m bush-free around start and goal (default world: 3 m)
DETOUR_WEIGHT = 1000.0  # cost of a vegetation metre when searching the least-vegetation path


@dataclass(frozen=True)
class Style:
    """How much of each feature the test area gets."""

    large_blobs: tuple[int, int]  # count range; radius 5–9 m
    medium_blobs: tuple[int, int]  # radius 2.5–4.5 m
    small_blobs: tuple[int, int]  # radius 1.2–2.2 m
    belts: tuple[int, int]  # winding chains of circles 1.5–2.5 m, 20–45 m long
    clearings: tuple[int, int]  # dirt circles 1.5–3.5 m cut into vegetation


STYLES: dict[str, Style] = {
    "mixed": Style((5, 7), (7, 10), (10, 16), (2, 4), (2, 4)),
    "blobs": Style((6, 8), (9, 12), (12, 18), (0, 0), (3, 5)),
    "belts": Style((2, 3), (3, 5), (6, 10), (6, 8), (1, 3)),
}


@dataclass(frozen=True)
class RouteCriteria:
    """What a route must satisfy (module docstring)."""

    count: PosInt = 8
    length: Annotated[tuple[float, float], matches(lambda r: 0 < r[0] < r[1], "expected 0 < min < max")] = (20.0, 40.0)
    goal_in_vegetation: Fraction = 1.0
    goal_depth: tuple[float, float] = (3.0, 10.0)
    start_clearance: float = 2.0
    exposure_bands: tuple[tuple[float, float], ...] = ((0.1, 0.4), (0.4, 0.7), (0.7, 1.0))
    detour_share: Fraction = 0.75
    goal_tolerance: float = 3.0  # the mission's success radius (the detour must reach this disc)


@dataclass(frozen=True)
class RouteStats:
    """The measured properties of one route on the world's class map."""

    name: str
    length_m: float
    exposure: float  # fraction of the straight line over vegetation
    goal_class: str
    goal_depth_m: float  # distance from the goal to the nearest dirt (0 on dirt)
    straight_vegetation_m: float  # vegetation metres of the straight line up to the goal disc
    detour_vegetation_m: float  # vegetation metres of the least-vegetation path into the goal disc
    has_detour: bool


@dataclass
class GeneratedWorld:
    config: WorldConfig
    seed: int
    style: str
    criteria: RouteCriteria
    routes: list[RouteStats] = field(default_factory=list)

    def yaml_text(self) -> str:
        return world_yaml(self)


# ------------------------------------------------------------------------------------ class map


def _label_grid(config: WorldConfig) -> tuple[np.ndarray, float]:
    """Labels of the world's ground (seed 0; the test area's circles do not depend on the seed)."""
    world = World(dataclasses.replace(config, bushes=dataclasses.replace(config.bushes, density=0.0)), 0)
    return world.labels, world.label_resolution


def _cell_centres(labels: np.ndarray, res: float) -> tuple[np.ndarray, np.ndarray]:
    h, w = labels.shape
    return (np.arange(w) + 0.5) * res, (np.arange(h) + 0.5) * res


def _lookup(labels: np.ndarray, res: float, xy: np.ndarray) -> np.ndarray:
    col = np.clip(np.floor(xy[..., 0] / res).astype(np.intp), 0, labels.shape[1] - 1)
    row = np.clip(np.floor(xy[..., 1] / res).astype(np.intp), 0, labels.shape[0] - 1)
    return labels[row, col]


def _edge_cells(labels: np.ndarray, res: float, label: int) -> np.ndarray:
    """Centres (M, 2) of the `label` cells next to another class: the nearest `label` cell to any point
    of another class is one of them."""
    on = labels == label
    padded = np.pad(on, 1, mode="edge")
    edge = on & ~(padded[:-2, 1:-1] & padded[2:, 1:-1] & padded[1:-1, :-2] & padded[1:-1, 2:])
    rows, cols = np.nonzero(edge)
    return np.stack([(cols + 0.5) * res, (rows + 0.5) * res], axis=1)


def _distance_to(points: np.ndarray, targets: np.ndarray, chunk: int = 256) -> np.ndarray:
    """Distance from each point (P, 2) to the nearest target (T, 2); inf when there are none."""
    if targets.shape[0] == 0:
        return np.full(points.shape[0], np.inf)
    out = np.empty(points.shape[0])
    for i in range(0, points.shape[0], chunk):
        d = np.linalg.norm(points[i : i + chunk, None, :] - targets[None, :, :], axis=-1)
        out[i : i + chunk] = d.min(axis=1)
    return out


def _segment_fraction(
    labels: np.ndarray, res: float, a: np.ndarray, b: np.ndarray, label: int, stop_short: float = 0.0
) -> tuple[float, float]:
    """(fraction, metres) of the segment a→b (shortened by `stop_short` m at b) lying on `label`."""
    length = float(np.linalg.norm(b - a))
    usable = max(length - stop_short, 0.0)
    n = max(int(usable / (res / 4)), 1)
    t = (np.arange(n) + 0.5) / n * (usable / length if length > 0 else 0.0)
    points = a[None, :] + t[:, None] * (b - a)[None, :]
    on = _lookup(labels, res, points) == label
    return float(on.mean()), float(on.mean() * usable)


DETOUR_RESOLUTION = 1.0  # m, grid of the least-vegetation search (test area only)


def least_cost_field(
    cost_per_m: np.ndarray, origin: tuple[float, float], res: float, goal_xy: tuple[float, float], goal_radius: float
) -> np.ndarray:
    """Least Σ cost·metres (8-neighbour moves) from every cell centre to the disc around the goal (inf
    where unreachable: cost inf = blocked). Vectorised Bellman–Ford: a loop over sweeps, not cells."""
    h, w = cost_per_m.shape
    cx, cy = np.meshgrid(origin[0] + (np.arange(w) + 0.5) * res, origin[1] + (np.arange(h) + 0.5) * res)
    field_ = np.where(np.hypot(cx - goal_xy[0], cy - goal_xy[1]) <= goal_radius, 0.0, np.inf)
    padded_cost = np.pad(cost_per_m, 1, constant_values=np.inf)
    moves = [(dr, dc, res * math.hypot(dr, dc)) for dr in (-1, 0, 1) for dc in (-1, 0, 1) if dr or dc]
    # a move costs half its length at each end cell's cost
    edges = [
        0.5 * length * (cost_per_m + padded_cost[1 + dr : 1 + dr + h, 1 + dc : 1 + dc + w]) for dr, dc, length in moves
    ]
    padded = np.full((h + 2, w + 2), np.inf)
    for _ in range(4 * (h + w)):
        padded[1:-1, 1:-1] = field_
        best = field_.copy()
        for (dr, dc, _), edge in zip(moves, edges):
            np.minimum(best, padded[1 + dr : 1 + dr + h, 1 + dc : 1 + dc + w] + edge, out=best)
        if np.array_equal(best, field_):
            break
        field_ = best
    return field_


def least_vegetation_field(
    labels: np.ndarray, res: float, vegetation: int, goal_xy: tuple[float, float], goal_radius: float
) -> tuple[np.ndarray, float]:
    """Least cost (metres + DETOUR_WEIGHT·vegetation metres) from each cell of a coarse test-area grid
    to the goal disc, and that grid's resolution."""
    x0, y0, x1, y1 = TEST_AREA
    k = max(1, int(round(DETOUR_RESOLUTION / res)))
    r0, r1 = int(y0 / res), int(y1 / res)
    c0, c1 = int(x0 / res), int(x1 / res)
    block = (labels[r0:r1, c0:c1] == vegetation).astype(float)
    h, w = block.shape[0] // k, block.shape[1] // k
    fraction = block[: h * k, : w * k].reshape(h, k, w, k).mean(axis=(1, 3))
    return least_cost_field(1.0 + (DETOUR_WEIGHT - 1.0) * fraction, (x0, y0), res * k, goal_xy, goal_radius), res * k


def _field_at(field_: np.ndarray, field_res: float, xy: np.ndarray) -> float:
    col = int(np.clip((xy[0] - TEST_AREA[0]) // field_res, 0, field_.shape[1] - 1))
    row = int(np.clip((xy[1] - TEST_AREA[1]) // field_res, 0, field_.shape[0] - 1))
    return float(field_[row, col])


# ------------------------------------------------------------------------------------ generation


def _circle(fill: str, x: float, y: float, r: float) -> RegionConfig:
    return RegionConfig(fill=fill, shape="circle", center=(round(x, 2), round(y, 2)), radius=round(r, 2))


def _test_area_regions(rng: np.random.Generator, style: Style) -> list[RegionConfig]:
    x0, y0, x1, y1 = TEST_AREA
    regions: list[RegionConfig] = []

    def blobs(count: tuple[int, int], radius: tuple[float, float]) -> None:
        for _ in range(int(rng.integers(count[0], count[1] + 1))):
            r = float(rng.uniform(*radius))
            # a blob is a core circle with a few satellites: irregular edges, not a disc
            cx, cy = float(rng.uniform(x0 + r + 1, x1)), float(rng.uniform(y0, y1))
            regions.append(_circle("vegetation", cx, cy, r))
            for _ in range(int(rng.integers(2, 5))):
                angle, off = float(rng.uniform(0, 2 * math.pi)), float(rng.uniform(0.5, 1.0)) * r
                sx, sy = cx + off * math.cos(angle), cy + off * math.sin(angle)
                regions.append(_circle("vegetation", max(sx, x0 + 0.6 * r + 0.5), sy, r * float(rng.uniform(0.4, 0.7))))

    blobs(style.large_blobs, (5.0, 9.0))
    blobs(style.medium_blobs, (2.5, 4.5))
    blobs(style.small_blobs, (1.2, 2.2))
    for _ in range(int(rng.integers(style.belts[0], style.belts[1] + 1))):
        length, r = float(rng.uniform(20.0, 45.0)), float(rng.uniform(1.5, 2.5))
        x, y = float(rng.uniform(x0 + 4, x1)), float(rng.uniform(y0, y1))
        heading = float(rng.uniform(0, 2 * math.pi))
        travelled = 0.0
        while travelled < length:  # creation-time loop over a belt's few dozen circles
            if x - r >= x0:
                regions.append(_circle("vegetation", x, y, r * float(rng.uniform(0.85, 1.15))))
            step = 0.7 * r
            heading += float(rng.normal(0.0, 0.25))
            x, y = x + step * math.cos(heading), y + step * math.sin(heading)
            travelled += step
    for _ in range(int(rng.integers(style.clearings[0], style.clearings[1] + 1))):
        r = float(rng.uniform(1.5, 3.5))
        regions.append(_circle("dirt", float(rng.uniform(x0 + r, x1 - r)), float(rng.uniform(y0 + r, y1 - r)), r))
    return regions


def generate_world(
    seed: int, style: str = "mixed", criteria: RouteCriteria | None = None, base: str | Path = BASE_WORLD
) -> GeneratedWorld:
    """Generate (and check) a world for `seed`. Raises ValueError when the seed's layout cannot supply
    the routes the criteria ask for (try another seed or looser criteria)."""
    if style not in STYLES:
        raise ValueError(f"unknown style '{style}' (styles: {sorted(STYLES)})")
    criteria = criteria or RouteCriteria()
    check_config(criteria)
    base_config = load_world_config(base)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x3A7E]))
    train_regions = [r for r in base_config.ground.regions if r.area == "train"]
    regions = train_regions + _test_area_regions(rng, STYLES[style])
    config = dataclasses.replace(
        base_config,
        name=f"generated_{style}_{seed}",
        ground=dataclasses.replace(base_config.ground, regions=regions),
        bushes=dataclasses.replace(base_config.bushes, keep_clear=GOAL_KEEP_CLEAR),
        routes=[],
    )
    labels, res = _label_grid(config)
    routes, stats = _choose_routes(labels, res, config, criteria, rng)
    if len(routes) < criteria.count:
        raise ValueError(
            f"seed {seed}, style {style}: only {len(routes)} of {criteria.count} routes meet the "
            f"criteria (try another seed)"
        )
    config = dataclasses.replace(config, routes=routes)
    check_world_config(config)
    return GeneratedWorld(config, int(seed), style, criteria, stats)


def _choose_routes(
    labels: np.ndarray, res: float, config: WorldConfig, criteria: RouteCriteria, rng: np.random.Generator
) -> tuple[list[RouteConfig], list[RouteStats]]:
    dirt, veg = config.classes.index("dirt"), config.classes.index("vegetation")
    xs, ys = _cell_centres(labels, res)
    cx, cy = np.meshgrid(xs, ys)
    x0, y0, x1, y1 = TEST_AREA
    inside = (cx > x0 + 1.0) & (cx < x1 - 1.0) & (cy > y0 + 1.0) & (cy < y1 - 1.0)
    dirt_xy, veg_xy = _edge_cells(labels, res, dirt), _edge_cells(labels, res, veg)
    # candidate starts: dirt with a dirt disc around; candidate goals: vegetation at the asked depth
    start_pool = np.stack([cx[inside & (labels == dirt)], cy[inside & (labels == dirt)]], axis=1)
    start_pool = start_pool[rng.permutation(len(start_pool))[:600]]
    start_pool = start_pool[_distance_to(start_pool, veg_xy) >= criteria.start_clearance][:60]
    goal_veg = np.stack([cx[inside & (labels == veg)], cy[inside & (labels == veg)]], axis=1)
    goal_veg = goal_veg[rng.permutation(len(goal_veg))[:800]]
    depth = _distance_to(goal_veg, dirt_xy)
    ok_depth = (depth >= criteria.goal_depth[0]) & (depth <= criteria.goal_depth[1])
    goal_veg, depth = goal_veg[ok_depth][:60], depth[ok_depth][:60]
    goal_dirt = start_pool[::-1]
    if len(start_pool) == 0:
        return [], []
    # the least-vegetation cost from every cell to each candidate goal's disc (one field per goal)
    candidates = []  # (band, has_detour, in_vegetation, start, goal, stats-tuple)
    n_veg_goals = int(round(criteria.goal_in_vegetation * criteria.count))
    pools = [(goal_veg, depth, True)] + (
        [(goal_dirt, np.zeros(len(goal_dirt)), False)] if n_veg_goals < criteria.count else []
    )
    for goals, depths, in_veg in pools:
        for goal, goal_depth in zip(goals, depths):
            d = np.linalg.norm(start_pool - goal[None, :], axis=1)
            fit = np.flatnonzero((d >= criteria.length[0]) & (d <= criteria.length[1]))
            if fit.size == 0:
                continue
            field_, field_res = least_vegetation_field(
                labels, res, veg, (float(goal[0]), float(goal[1])), criteria.goal_tolerance
            )
            for i in fit[:8]:
                start = start_pool[i]
                exposure, _ = _segment_fraction(labels, res, start, goal, veg)
                _, straight_veg = _segment_fraction(labels, res, start, goal, veg, criteria.goal_tolerance)
                band = next((k for k, (lo, hi) in enumerate(criteria.exposure_bands) if lo <= exposure <= hi), None)
                least = _field_at(field_, field_res, start)
                if band is None or not least < 1e9:
                    continue
                detour_veg = float(min(least / DETOUR_WEIGHT, straight_veg))  # over by ≤ dirt m / 1000
                has_detour = detour_veg <= 0.5 * straight_veg and straight_veg > 1.0
                candidates.append(
                    (
                        band,
                        has_detour,
                        in_veg,
                        start,
                        goal,
                        float(d[i]),
                        exposure,
                        float(goal_depth),
                        straight_veg,
                        detour_veg,
                    )
                )
    # pick: the asked numbers of vegetation goals and of detour routes, round-robin over bands, distinct
    # goals and starts
    n_detour = int(round(criteria.detour_share * criteria.count))
    want = {(True, True): 0, (True, False): 0, (False, True): 0, (False, False): 0}
    for k in range(criteria.count):
        in_veg = k < n_veg_goals
        # spread the detour / no-detour routes over both goal kinds in proportion
        has_detour = (k * n_detour) // criteria.count != ((k + 1) * n_detour) // criteria.count
        want[(in_veg, has_detour)] += 1
    chosen: list[tuple] = []
    used_goals: list[np.ndarray] = []
    used_starts: list[np.ndarray] = []
    band_turn = 0
    for (in_veg, has_detour), n in want.items():
        for _ in range(n):
            pick = None
            for attempt in range(len(criteria.exposure_bands)):
                band = (band_turn + attempt) % len(criteria.exposure_bands)
                for c in candidates:
                    if c[0] != band or c[1] != has_detour or c[2] != in_veg:
                        continue
                    if any(np.linalg.norm(c[4] - g) < 6.0 for g in used_goals):
                        continue
                    if any(np.linalg.norm(c[3] - s) < 1.0 for s in used_starts) and any(
                        np.linalg.norm(c[4] - g) < 12.0 for g in used_goals
                    ):
                        continue
                    pick = c
                    break
                if pick is not None:
                    break
            band_turn += 1
            if pick is None:
                continue
            chosen.append(pick)
            used_goals.append(pick[4])
            used_starts.append(pick[3])
    routes, stats = [], []
    for k, c in enumerate(sorted(chosen, key=lambda c: (c[0], not c[1], tuple(c[4])))):
        band, has_detour, in_veg, start, goal, length, exposure, goal_depth, straight_veg, detour_veg = c
        yaw = math.atan2(goal[1] - start[1], goal[0] - start[0])
        name = f"r{k}_{'veg' if in_veg else 'dirt'}_e{int(round(100 * exposure)):02d}"
        routes.append(
            RouteConfig(
                name,
                (round(float(start[0]), 2), round(float(start[1]), 2), round(yaw, 3)),
                (round(float(goal[0]), 2), round(float(goal[1]), 2)),
            )
        )
        stats.append(
            RouteStats(
                name,
                round(length, 2),
                round(exposure, 3),
                "vegetation" if in_veg else "dirt",
                round(goal_depth, 2),
                round(straight_veg, 2),
                round(detour_veg, 2),
                bool(has_detour),
            )
        )
    return routes, stats


# ------------------------------------------------------------------------------------ checks + output


def route_stats(config: WorldConfig, criteria: RouteCriteria | None = None) -> list[RouteStats]:
    """Measure every route of a world config on its class map (as the generator does)."""
    criteria = criteria or RouteCriteria()
    labels, res = _label_grid(config)
    dirt, veg = config.classes.index("dirt"), config.classes.index("vegetation")
    xs, ys = _cell_centres(labels, res)
    cx, cy = np.meshgrid(xs, ys)
    dirt_xy = _edge_cells(labels, res, dirt)
    out = []
    for route in config.routes:
        start, goal = np.array(route.start[:2]), np.array(route.goal)
        goal_label = int(_lookup(labels, res, goal))
        exposure, _ = _segment_fraction(labels, res, start, goal, veg)
        _, straight_veg = _segment_fraction(labels, res, start, goal, veg, criteria.goal_tolerance)
        field_, field_res = least_vegetation_field(
            labels, res, veg, (float(goal[0]), float(goal[1])), criteria.goal_tolerance
        )
        least = _field_at(field_, field_res, start)
        detour_veg = float(min(least / DETOUR_WEIGHT, straight_veg)) if least < 1e9 else math.inf
        depth = float(_distance_to(goal[None, :], dirt_xy)[0]) if goal_label == veg else 0.0
        out.append(
            RouteStats(
                route.name,
                round(float(np.linalg.norm(goal - start)), 2),
                round(exposure, 3),
                config.classes[goal_label],
                round(depth, 2),
                round(straight_veg, 2),
                round(detour_veg, 2),
                bool(detour_veg <= 0.5 * straight_veg and straight_veg > 1.0),
            )
        )
    return out


def check_routes(
    config: WorldConfig, criteria: RouteCriteria | None = None, file: str | Path | None = None
) -> list[RouteStats]:
    """Re-measure the routes of a (written) world and raise ConfigError naming the route and the
    criterion it breaks."""
    from stack.config import ConfigError

    criteria = criteria or RouteCriteria()
    labels, res = _label_grid(config)
    dirt = config.classes.index("dirt")
    stats = route_stats(config, criteria)
    for i, (route, s) in enumerate(zip(config.routes, stats)):

        def fail(reason: str, i: int = i, route: RouteConfig = route) -> None:
            raise ConfigError(reason, file=file, field=f"routes[{i}] ({route.name})")

        if int(_lookup(labels, res, np.array(route.start[:2]))) != dirt:
            fail("start is not on dirt")
        if not criteria.length[0] - 0.05 <= s.length_m <= criteria.length[1] + 0.05:
            fail(f"length {s.length_m} m is outside {list(criteria.length)}")
        if s.goal_class == "vegetation" and not (
            criteria.goal_depth[0] - 0.3 <= s.goal_depth_m <= criteria.goal_depth[1] + 0.3
        ):
            fail(f"goal depth {s.goal_depth_m} m in vegetation is outside {list(criteria.goal_depth)}")
        if not math.isfinite(s.detour_vegetation_m):
            fail("goal cannot be reached from the start")
    veg_goals = sum(s.goal_class == "vegetation" for s in stats)
    if stats and veg_goals != round(criteria.goal_in_vegetation * len(stats)):
        raise ConfigError(
            f"{veg_goals} of {len(stats)} goals in vegetation, expected a share of {criteria.goal_in_vegetation}",
            file=file,
            field="routes",
        )
    return stats


def _plain(value: object) -> object:
    """Dataclass values as YAML-safe plain types (tuples → lists, None fields dropped)."""
    if dataclasses.is_dataclass(value):
        return {k: _plain(v) for k, v in dataclasses.asdict(cast(Any, value)).items() if v is not None}
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items() if v is not None}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def _region_plain(region: RegionConfig) -> dict:
    if region.shape == "circle":
        assert region.center is not None  # checked by RegionConfig
        return {"fill": region.fill, "shape": "circle", "center": list(region.center), "radius": region.radius}
    return _plain(region)  # type: ignore[return-value]


def world_yaml(world: GeneratedWorld) -> str:
    """The world file: a header saying how it was made and what its routes measure, then the config."""
    c = world.config
    cr = world.criteria
    head = [
        f"# Generated by `bushwhack world generate --seed {world.seed} --style {world.style}` (sim/worldgen.py).",
        "# The default world's size, training area, terrain, ground physics and bushes;",
        "# a generated test area and routes.",
        f"# Route criteria: {cr.count} routes, {cr.length[0]:g}-{cr.length[1]:g} m, starts on dirt, "
        f"{cr.goal_in_vegetation:.0%} of goals in vegetation {cr.goal_depth[0]:g}-{cr.goal_depth[1]:g} m deep,",
        f"#   exposure bands {[list(b) for b in cr.exposure_bands]}, detour share {cr.detour_share:.0%} "
        f"(detour = at most half the straight line's vegetation metres).",
        "# route: length m, straight-line vegetation exposure, goal class and depth m, vegetation metres "
        "straight / least-vegetation path, detour",
    ]
    for s in world.routes:
        head.append(
            f"#   {s.name}: {s.length_m:.1f} m, exposure {s.exposure:.2f}, goal {s.goal_class} "
            f"{s.goal_depth_m:.1f} m deep, vegetation {s.straight_vegetation_m:.1f} / "
            f"{s.detour_vegetation_m:.1f} m, detour {'yes' if s.has_detour else 'no'}"
        )
    data = {
        "name": c.name,
        "size": list(c.size),
        "classes": list(c.classes),
        "areas": {k: list(v) for k, v in c.areas.items()},
        "spawn": list(c.spawn),
        "terrain": _plain(c.terrain),
        "ground": {
            "resolution": c.ground.resolution,
            "base": c.ground.base,
            "regions": [_region_plain(r) for r in c.ground.regions],
        },
        "ground_physics": _plain(c.ground_physics),
        "bushes": _plain(c.bushes),
        "routes": [{"name": r.name, "start": list(r.start), "goal": list(r.goal)} for r in c.routes],
    }
    body = yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=120)
    return "\n".join(head) + "\n" + body


def write_world(world: GeneratedWorld, path: str | Path) -> list[RouteStats]:
    """Write the world file, then load it back through the world loader and re-check every route."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(world.yaml_text())
    loaded = load_world_config(path.resolve())
    return check_routes(loaded, world.criteria, path)


# ------------------------------------------------------------------------------------ reference time

ROBOT_HALF_WIDTH = 0.75  # m: rigid bushes are inflated by this much for the reference path


def route_reference_time(
    world: World,
    start: tuple[float, float],
    goal: tuple[float, float],
    goal_tolerance: float = 3.0,
    speed: float | None = None,
) -> float:
    """t_ref for SCT: the shortest path on the true map from the start into the goal disc that keeps the
    robot's half-width off every rigid bush (soft bushes and vegetation are passable), driven at the
    vehicle's top speed. inf when the rigid bushes of this seed wall the goal off."""
    speed = float(speed or _top_speed())
    res = world.label_resolution
    h, w = world.labels.shape
    xs, ys = (np.arange(w) + 0.5) * res, (np.arange(h) + 0.5) * res
    # only the box around start and goal (+ a detour margin) is searched
    margin = 15.0
    x0, x1 = max(min(start[0], goal[0]) - margin, 0.0), min(max(start[0], goal[0]) + margin, world.size[0])
    y0, y1 = max(min(start[1], goal[1]) - margin, 0.0), min(max(start[1], goal[1]) + margin, world.size[1])
    c0, c1 = int(x0 / res), int(np.ceil(x1 / res))
    r0, r1 = int(y0 / res), int(np.ceil(y1 / res))
    cx, cy = np.meshgrid(xs[c0:c1], ys[r0:r1])
    blocked = np.zeros(cx.shape, dtype=bool)
    b = world.bushes
    for i in np.flatnonzero(b.rigid):  # a few dozen rigid bushes at most
        blocked |= np.hypot(cx - b.position[i, 0], cy - b.position[i, 1]) <= b.radius[i] + ROBOT_HALF_WIDTH
    cost = np.where(blocked, np.inf, 1.0)
    field_ = least_cost_field(cost, (c0 * res, r0 * res), res, goal, goal_tolerance)
    col, row = int(start[0] / res) - c0, int(start[1] / res) - r0
    return float(field_[row, col]) / speed


def _top_speed() -> float:
    from sim.config import load_vehicle_config

    return load_vehicle_config().max_speed
