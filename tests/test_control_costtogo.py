"""The map time-to-go field: exact shortest times, and an MPPI that goes around slow ground it cannot see
past within its horizon."""

from __future__ import annotations

import heapq
import math

import numpy as np
import torch

from stack.config import load_vehicle_geometry
from stack.control.config import MppiConfig
from stack.control.costtogo import TimeToGoLookup, coarsen_best_speed, time_to_go_field
from stack.control.dynamics import integrate_exact
from stack.control.mppi import MppiController


def _dijkstra(speed: np.ndarray, origin, res, goal, tol, s_default) -> np.ndarray:
    """Reference: heap-based Dijkstra with the same 8-neighbour moves, seeds and edge costs."""
    h, w = speed.shape
    inv = 1.0 / np.maximum(speed, 0.05)
    cx = origin[0] + (np.arange(w) + 0.5) * res
    cy = origin[1] + (np.arange(h) + 0.5) * res
    dist = np.full((h, w), np.inf)
    heap = []
    for r in range(h):
        for c in range(w):
            straight = math.hypot(cx[c] - goal[0], cy[r] - goal[1])
            seed = 0.0 if straight <= tol else (straight / s_default if r in (0, h - 1) or c in (0, w - 1) else None)
            if seed is not None and seed < dist[r, c]:
                dist[r, c] = seed
                heapq.heappush(heap, (seed, r, c))
    while heap:
        d, r, c = heapq.heappop(heap)
        if d > dist[r, c]:
            continue
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                rr, cc = r + dr, c + dc
                if (dr or dc) and 0 <= rr < h and 0 <= cc < w:
                    nd = d + 0.5 * res * math.hypot(dr, dc) * (inv[r, c] + inv[rr, cc])
                    if nd < dist[rr, cc]:
                        dist[rr, cc] = nd
                        heapq.heappush(heap, (nd, rr, cc))
    return dist


def test_field_equals_dijkstra_and_lookup_falls_back_outside():
    rng = np.random.default_rng(3)
    speed = rng.choice([0.0, 0.5, 2.0, 4.0], size=(23, 31), p=[0.1, 0.2, 0.3, 0.4])
    origin, res, goal = (-5.0, -3.0), 0.5, (4.0, 5.0)
    field = time_to_go_field(speed, origin, res, goal, 1.0, 0.5)
    np.testing.assert_allclose(field, _dijkstra(speed, origin, res, goal, 1.0, 0.5), rtol=1e-12)
    lookup = TimeToGoLookup(field, origin, res, goal, 0.5, torch.float64)
    x = torch.tensor([origin[0] + 3.25, 100.0], dtype=torch.float64)
    y = torch.tensor([origin[1] + 2.25, 5.0], dtype=torch.float64)
    values = lookup(x, y)
    assert values[0].item() == field[4, 6] and values[1].item() == (100.0 - 4.0) / 0.5


def test_coarsening_keeps_crossing_time():
    speed = np.ones((1, 4, 4))
    speed[0, :2, :2] = 0.5
    best, factor = coarsen_best_speed(speed, 2)
    assert factor == 2.0 and best.shape == (2, 2)
    assert best[0, 0] == 0.5 and best[1, 1] == 1.0


def _drive(controller: MppiController, start, goal, seconds: float) -> np.ndarray:
    geometry = load_vehicle_geometry()
    state = np.asarray(start, dtype=float)
    controller.set_goal(goal)
    path = [state[:2].copy()]
    for _ in range(int(seconds / 0.05)):
        state = integrate_exact(state, controller.step(state), 0.05, geometry)
        path.append(state[:2].copy())
        if math.hypot(goal[0] - state[0], goal[1] - state[1]) < 1.5:
            break
    return np.array(path)


def test_mppi_with_map_time_to_go_goes_around_a_slow_block_beyond_its_horizon():
    """A 30 m block of slow ground (0.4 m/s) lies between start and goal, a fast dirt lane runs around it.
    With the paper's straight-line time-to-go the robot stalls at the block's edge (every 5 s rollout that
    leaves the straight line ends farther from the goal); with the map time-to-go it takes the lane."""
    geometry = load_vehicle_geometry()
    speed = np.full((10, 125, 125), 4.0, np.float32)  # 50 m × 50 m at 0.4 m, origin (-5, -25)
    speed[:, 20:105, 25:100] = 0.4  # slow block: x 5..35, y -17..17
    paths = {}
    for critic in ("time_to_go", "map_time_to_go"):
        cfg = MppiConfig(critics={"stage_time": 1.0, critic: 1.0})
        mppi = MppiController(cfg, geometry, seed=0)
        mppi.set_map(speed, (-5.0, -25.0), 0.4, 5.0)
        paths[critic] = _drive(mppi, (0.0, 0.0, 0.0), (40.0, 0.0), 60.0)
    inside = lambda p: ((p[:, 0] > 6) & (p[:, 0] < 34) & (np.abs(p[:, 1]) < 16)).mean()  # noqa: E731
    to_goal = {k: float(np.hypot(*(p[-1] - [40.0, 0.0]))) for k, p in paths.items()}
    assert inside(paths["map_time_to_go"]) < 0.05 and to_goal["map_time_to_go"] < 1.5
    assert to_goal["time_to_go"] > 20.0
