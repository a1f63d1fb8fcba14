"""`bushwhack experiment gridworld`: risk-aware min-time planning on a grid of speed distributions.

The paper's first experiment (issue 9 item 1). Each 1 m × 1 m cell is dirt or vegetation, and each
class has a distribution of the speed the robot actually reaches when commanded 1 m/s: dirt is
unimodal (steady, moderately slow), vegetation is bimodal (usually the robot pushes through fast,
sometimes it gets stuck). A best-first (uniform-cost) search over 4-connected moves plans with
stage cost 1/m per entered cell, m = β·CVaR_α + (1 − β)·mean of the cell's speed PMF, for several β.
Each planner's path is then driven many times: every trial draws each cell's speed from its PMF
(common random numbers across planners), and the time to goal is Σ 1 m / max(speed, floor).

The speed floor makes a 'stuck' draw cost a long but finite time: with the default 0.05 m/s, a cell
where the robot bogs down takes up to 20 s, standing for rocking free / backing out and pushing on.

Why the trade-off appears: the mean speed of vegetation is higher than that of dirt, but the
expected crossing TIME of a vegetation cell, E[1/v], is dominated by the stuck mode, so a
mean-speed planner (β = 0) walks into the bushes and is slow and erratic on average; a pure CVaR
planner (β = 1) avoids every bush and takes the long dirt road (steady but long); in between
(β = 0.5) the planner accepts a short overgrown stretch of a dirt trail and is fastest on average.
"""

from __future__ import annotations

import argparse
import heapq
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Annotated, cast

import numpy as np

from stack.config import Fraction, PosInt, each, ge, in_range, load_dataclass
from stack.speedmap import risk

CLASS_NAMES = ("dirt", "vegetation")
DIRT, VEGETATION = 0, 1

# Drawn as seen from above, +y up: the LAST text line is row 0 (grid convention rows = H along y).
# d = dirt, v = vegetation, S/G = start/goal (on dirt). A straight line through a vegetation field;
# just below it a dirt trail with a short overgrown stretch; around the top a long dirt road.
DEFAULT_MAP = """
ddddddddddddddd
dvvvvvvvvvvvvvd
dvvvvvvvvvvvvvd
dvvvvvvvvvvvvvd
SvvvvvvvvvvvvvG
ddddddvvddddddd
vvvvvvvvvvvvvvv
vvvvvvvvvvvvvvv
"""

_CELL_CODES = {"d": DIRT, "v": VEGETATION, "S": DIRT, "G": DIRT}


@dataclass(frozen=True)
class GridWorldConfig:
    """Grid-world experiment parameters (all speeds m/s at the fixed commanded speed)."""

    commanded_speed: float = 1.0
    s_max: float = 1.0  # speed bins cover [0, s_max]
    bins: Annotated[int, ge(2)] = 20  # B speed bins (0.05 m/s wide by default)
    cell_size: float = 1.0  # m
    dirt_mean: float = 0.6  # dirt: one mode, steady
    dirt_std: float = 0.08
    vegetation_stuck_probability: Fraction = 0.15  # vegetation: stuck mode ...
    vegetation_stuck_mean: float = 0.02
    vegetation_stuck_std: float = 0.03
    vegetation_through_mean: float = 0.85  # ... or pushing through
    vegetation_through_std: float = 0.06
    alpha: Annotated[float, in_range(0, 1, open_lo=True)] = 0.1
    betas: Annotated[tuple[float, ...], each(in_range(0, 1))] = (0.0, 0.5, 1.0)
    trials: PosInt = 1000
    speed_floor: float = 0.05  # m/s: a stuck cell costs at most cell_size / speed_floor seconds
    map_text: str = DEFAULT_MAP

    def validate(self) -> None:
        if not 0 < self.speed_floor < self.s_max:
            raise ValueError(f"speed_floor: must be in (0, s_max), got {self.speed_floor}")


@dataclass(frozen=True)
class GridWorld:
    """Class index per cell (H×W int8, row 0 at the bottom) with start and goal cells (row, col)."""

    classes: np.ndarray
    start: tuple[int, int]
    goal: tuple[int, int]


def parse_map(text: str) -> GridWorld:
    """A text map (d/v/S/G, one line per row, top line = highest y) → GridWorld."""
    lines = [line.strip() for line in text.strip().splitlines() if line.strip()]
    if not lines or len({len(line) for line in lines}) != 1:
        raise ValueError("grid-world map must be a non-empty rectangle of characters")
    chars = np.array([list(line) for line in reversed(lines)])
    unknown = sorted(set(chars.ravel()) - set(_CELL_CODES))
    if unknown:
        raise ValueError(f"grid-world map has unknown cell characters {unknown} (use d, v, S, G)")
    starts, goals = np.argwhere(chars == "S"), np.argwhere(chars == "G")
    if len(starts) != 1 or len(goals) != 1:
        raise ValueError("grid-world map needs exactly one S (start) and one G (goal)")
    codes = np.vectorize(_CELL_CODES.__getitem__, otypes=[np.int8])(chars)
    start = cast(tuple[int, int], tuple(int(v) for v in starts[0]))
    goal = cast(tuple[int, int], tuple(int(v) for v in goals[0]))
    return GridWorld(codes, start, goal)


def speed_pmfs(config: GridWorldConfig) -> tuple[np.ndarray, np.ndarray]:
    """Per-class speed PMFs [C, B] over bin edges [B+1] on [0, s_max] (Gaussian modes, binned)."""
    edges = np.linspace(0.0, config.s_max, config.bins + 1)
    centres = risk.bin_centres(edges)

    def mode(mean: float, std: float) -> np.ndarray:
        density = np.exp(-0.5 * ((centres - mean) / std) ** 2)
        return density / density.sum()

    dirt = mode(config.dirt_mean, config.dirt_std)
    stuck = config.vegetation_stuck_probability
    vegetation = stuck * mode(config.vegetation_stuck_mean, config.vegetation_stuck_std) + (1 - stuck) * mode(
        config.vegetation_through_mean, config.vegetation_through_std
    )
    return np.stack([dirt, vegetation]), edges


def plan_min_time(
    cell_cost: np.ndarray, start: tuple[int, int], goal: tuple[int, int]
) -> tuple[list[tuple[int, int]], float]:
    """Uniform-cost (best-first) search over 4-connected moves; entering a cell costs `cell_cost` there.

    Returns the path from start to goal (both included) and its planned cost; ([], inf) if the goal
    cannot be reached. Non-finite or non-positive costs mark impassable cells.
    """
    height, width = cell_cost.shape
    passable = np.isfinite(cell_cost) & (cell_cost > 0)
    best = np.full(cell_cost.shape, np.inf)
    parent = np.full((height, width, 2), -1, dtype=np.int64)
    best[start] = 0.0
    queue: list[tuple[float, int, int]] = [(0.0, *start)]
    while queue:
        cost, row, col = heapq.heappop(queue)
        if (row, col) == goal:
            break
        if cost > best[row, col]:
            continue  # a stale queue entry
        for d_row, d_col in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            r, c = row + d_row, col + d_col
            if 0 <= r < height and 0 <= c < width and passable[r, c]:
                new_cost = cost + float(cell_cost[r, c])
                if new_cost < best[r, c]:
                    best[r, c] = new_cost
                    parent[r, c] = (row, col)
                    heapq.heappush(queue, (new_cost, r, c))
    if not np.isfinite(best[goal]):
        return [], float("inf")
    path = [goal]
    while path[-1] != start:
        path.append(cast(tuple[int, int], tuple(int(v) for v in parent[path[-1]])))
    return path[::-1], float(best[goal])


def sample_speeds(
    pmf: np.ndarray, edges: np.ndarray, classes: np.ndarray, trials: int, rng: np.random.Generator
) -> np.ndarray:
    """trials×H×W realized speeds: per cell a bin drawn from its class PMF, uniform inside the bin."""
    cdf = np.cumsum(pmf, axis=-1)
    cdf[:, -1] = 1.0
    u_bin = rng.random((trials, *classes.shape))
    u_inside = rng.random((trials, *classes.shape))
    bins = np.empty(u_bin.shape, dtype=np.int64)
    for c in range(pmf.shape[0]):  # a loop over the (two) classes, not over cells
        in_class = classes == c
        bins[:, in_class] = np.searchsorted(cdf[c], u_bin[:, in_class], side="right")
    bins = np.minimum(bins, pmf.shape[-1] - 1)
    return edges[bins] + u_inside * (edges[1:] - edges[:-1])[bins]


def crossing_times(speeds: np.ndarray, cell_size: float, speed_floor: float) -> np.ndarray:
    """Time to cross each cell, cell_size / max(speed, floor): a stuck draw costs long but finite time."""
    return cell_size / np.maximum(speeds, speed_floor)


def path_times(cell_times: np.ndarray, path: list[tuple[int, int]]) -> np.ndarray:
    """Time to goal per trial: the crossing times of the entered cells (start excluded), summed."""
    rows, cols = np.array(path[1:], dtype=np.int64).reshape(-1, 2).T
    return cell_times[:, rows, cols].sum(axis=1)


@dataclass
class PlannerResult:
    beta: float
    path: list[tuple[int, int]]
    planned_time_s: float
    vegetation_cells: int
    times_s: np.ndarray = field(repr=False)

    @property
    def summary(self) -> dict:
        return {
            "beta": self.beta,
            "path_cells": len(self.path) - 1,
            "vegetation_cells": self.vegetation_cells,
            "planned_time_s": self.planned_time_s,
            "mean_time_s": float(self.times_s.mean()),
            "std_time_s": float(self.times_s.std(ddof=1)),
            "p95_time_s": float(np.percentile(self.times_s, 95)),
            "max_time_s": float(self.times_s.max()),
        }


def run_experiment(config: GridWorldConfig, seed: int = 0) -> dict:
    """Plan for every β, drive each path `trials` times on common random speed draws; results dict."""
    world = parse_map(config.map_text)
    pmf, edges = speed_pmfs(config)
    speeds = sample_speeds(pmf, edges, world.classes, config.trials, np.random.default_rng(seed))
    cell_times = crossing_times(speeds, config.cell_size, config.speed_floor)  # trials×H×W
    planners = []
    for beta in config.betas:
        class_speed = risk.risk_adjusted(pmf, edges, config.alpha, beta)  # m per class, [C]
        cell_cost = config.cell_size / class_speed[world.classes]
        path, planned = plan_min_time(cell_cost, world.start, world.goal)
        rows, cols = np.array(path).T
        planners.append(
            PlannerResult(
                beta, path, planned, int((world.classes[rows, cols] == VEGETATION).sum()), path_times(cell_times, path)
            )
        )
    means = np.array([p.times_s.mean() for p in planners])
    stds = np.array([p.times_s.std(ddof=1) for p in planners])
    betas = np.array(config.betas)
    best_mean_beta = float(betas[means.argmin()])
    lowest_std_beta = float(betas[stds.argmin()])
    class_stats = {
        name: {
            "mean": float(risk.mean(pmf[k], edges)),
            "cvar": float(risk.cvar(pmf[k], edges, config.alpha)),
            "expected_cell_time_s": float(cell_times[:, world.classes == k].mean()),
        }
        for k, name in enumerate(CLASS_NAMES)
    }
    return {
        "config": {**asdict(config), "map_text": config.map_text.strip()},
        "seed": seed,
        "world": world,
        "pmf": pmf,
        "edges": edges,
        "classes": class_stats,
        "planners": planners,
        "claim": {
            "best_mean_beta": best_mean_beta,
            "lowest_std_beta": lowest_std_beta,
            "holds": bool(0 < best_mean_beta < 1 and lowest_std_beta == 1.0),
            "statement": "β strictly between 0 and 1 gives the best mean time to goal; β = 1 the lowest std",
        },
    }


def result_json(result: dict) -> dict:
    """The JSON-serialisable part of a result."""
    return {
        "experiment": "gridworld",
        "seed": result["seed"],
        "config": result["config"],
        "classes": result["classes"],
        "claim": result["claim"],
        "planners": [{**p.summary, "path": [list(cell) for cell in p.path]} for p in result["planners"]],
    }


PLANNER_COLOURS = {0.0: "tab:red", 0.5: "dimgray", 1.0: "tab:blue"}


def plot_result(result: dict, out_file: Path) -> Path:
    """Figure: the map with each β's path, the class speed PMFs, the time-to-goal distributions."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap

    world: GridWorld = result["world"]
    planners: list[PlannerResult] = result["planners"]
    fig, (ax_map, ax_pmf, ax_time) = plt.subplots(1, 3, figsize=(16, 4.8), gridspec_kw={"width_ratios": [1.5, 1, 1.2]})
    height, width = world.classes.shape
    ax_map.imshow(
        world.classes,
        origin="lower",
        cmap=ListedColormap(["#a0522d", "#3c8d2f"]),
        vmin=0,
        vmax=1,
        extent=(-0.5, width - 0.5, -0.5, height - 0.5),
    )
    offsets = np.linspace(-0.18, 0.18, len(planners))
    for planner, offset in zip(planners, offsets, strict=True):
        rows, cols = np.array(planner.path).T
        colour = PLANNER_COLOURS.get(planner.beta, None)
        ax_map.plot(
            cols + offset,
            rows + offset,
            "-o",
            ms=3,
            lw=2.2,
            color=colour,
            label=f"β={planner.beta:g}: {planner.times_s.mean():.1f} ± {planner.times_s.std(ddof=1):.1f} s",
        )
    ax_map.plot(*world.start[::-1], "k^", ms=11, label="start")
    ax_map.plot(*world.goal[::-1], "k*", ms=14, label="goal")
    ax_map.set_title("grid world (brown: dirt, green: vegetation)")
    ax_map.set_xlabel("x [m]")
    ax_map.set_ylabel("y [m]")
    ax_map.legend(loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2, fontsize=8)

    pmf, edges = result["pmf"], result["edges"]
    widths = np.diff(edges)
    for k, (name, colour) in enumerate(zip(CLASS_NAMES, ("#a0522d", "#3c8d2f"), strict=True)):
        ax_pmf.bar(edges[:-1], pmf[k], width=widths, align="edge", alpha=0.6, color=colour, label=name)
    ax_pmf.set_title(f"speed distributions at {result['config']['commanded_speed']:g} m/s commanded")
    ax_pmf.set_xlabel("realized speed [m/s]")
    ax_pmf.set_ylabel("probability")
    ax_pmf.legend()

    all_times = np.concatenate([p.times_s for p in planners])
    hist_bins = np.linspace(all_times.min(), all_times.max(), 60)
    for planner in planners:
        colour = PLANNER_COLOURS.get(planner.beta, None)
        ax_time.hist(
            planner.times_s, bins=hist_bins, histtype="step", lw=1.8, color=colour, label=f"β={planner.beta:g}"
        )
        ax_time.axvline(planner.times_s.mean(), color=colour, ls="--", lw=1)
    ax_time.set_yscale("log")
    ax_time.set_title(f"time to goal over {len(planners[0].times_s)} trials (dashed: mean)")
    ax_time.set_xlabel("time to goal [s]")
    ax_time.set_ylabel("trials")
    ax_time.legend()
    fig.tight_layout()
    out_file.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_file, dpi=120)
    plt.close(fig)
    return out_file


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of `bushwhack experiment gridworld`."""
    parser.add_argument("--config", default=None, help="YAML file with GridWorldConfig fields (optional)")
    parser.add_argument("--trials", type=int, default=None, help="stochastic traversals per planner (default 1000)")
    parser.add_argument("--betas", type=float, nargs="+", default=None, help="β values (default 0 0.5 1)")
    parser.add_argument("--alpha", type=float, default=None, help="CVaR level α (default 0.1)")
    parser.add_argument("--speed-floor", type=float, default=None, help="m/s; a stuck cell costs 1 m / floor")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="logs/gridworld", help="output folder (default logs/gridworld)")
    parser.add_argument("--no-figure", action="store_true", help="skip the PNG")
    if "--json" not in parser._option_string_actions:  # the CLI may already offer --json globally
        parser.add_argument("--json", action="store_true", help="print the results as JSON")


def run(args: argparse.Namespace) -> int:
    """Run the experiment; write results.json (+ gridworld.png) to --out and print the table (or JSON)."""
    overrides = {
        name: value
        for name, value in (
            ("trials", args.trials),
            ("alpha", args.alpha),
            ("speed_floor", args.speed_floor),
            ("betas", list(args.betas) if args.betas else None),
        )
        if value is not None
    }
    config = load_dataclass(GridWorldConfig, args.config, overrides)
    result = run_experiment(config, seed=args.seed)
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    report = result_json(result)
    (out_dir / "results.json").write_text(json.dumps(report, indent=2))
    figure = None if args.no_figure else plot_result(result, out_dir / "gridworld.png")
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    print(
        f"grid world: {config.trials} traversals per planner, α = {config.alpha:g}, seed {args.seed}, "
        f"speed floor {config.speed_floor:g} m/s (a stuck cell costs ≤ {config.cell_size / config.speed_floor:g} s)"
    )
    for name, stats in result["classes"].items():
        print(
            f"  {name:<11} mean {stats['mean']:.3f} m/s, CVaR {stats['cvar']:.3f} m/s, "
            f"E[time per cell] {stats['expected_cell_time_s']:.2f} s"
        )
    print(f"{'beta':>6}{'cells':>7}{'veg':>5}{'planned s':>11}{'mean s':>9}{'std s':>8}{'p95 s':>8}")
    for planner in result["planners"]:
        s = planner.summary
        print(
            f"{s['beta']:>6g}{s['path_cells']:>7d}{s['vegetation_cells']:>5d}{s['planned_time_s']:>11.2f}"
            f"{s['mean_time_s']:>9.2f}{s['std_time_s']:>8.2f}{s['p95_time_s']:>8.2f}"
        )
    claim = result["claim"]
    print(
        f"claim ({claim['statement']}): {'holds' if claim['holds'] else 'does NOT hold'} "
        f"(best mean at β = {claim['best_mean_beta']:g}, lowest std at β = {claim['lowest_std_beta']:g})"
    )
    print(f"wrote {out_dir / 'results.json'}" + (f" and {figure}" if figure else ""))
    return 0


if __name__ == "__main__":
    _parser = argparse.ArgumentParser(description=__doc__)
    add_arguments(_parser)
    raise SystemExit(run(_parser.parse_args()))
