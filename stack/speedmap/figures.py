"""The paper's learned speed-distribution figure: per class, rows = commanded-speed bins, columns = PMF."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from stack.speedmap.model import SpeedModel, layer_speeds


def learned_map_figure(model: SpeedModel, path: str | Path, num_layers: int = 10, dpi: int = 120) -> Path:
    """Write a PNG with one panel per class: the PMF over realized speed (x) for each of `num_layers`
    commanded-speed bins (y, at their centre speeds), colour = probability mass."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    table = model.pmf_table(layer_speeds(num_layers, model.s_max))  # [K, C, B]
    c = model.num_classes
    fig = Figure(figsize=(3.2 * c + 0.8, 3.4), dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    axes = np.atleast_1d(fig.subplots(1, c, sharey=True))
    vmax = float(table.max())
    image = None
    for k, (ax, name) in enumerate(zip(axes, model.class_names, strict=True)):
        image = ax.imshow(
            table[:, k, :],
            origin="lower",
            aspect="auto",
            cmap="viridis",
            vmin=0,
            vmax=vmax,
            extent=(0, model.s_max, 0, model.s_max),
            interpolation="nearest",
        )
        ax.plot([0, model.s_max], [0, model.s_max], color="white", lw=0.6, ls="--", alpha=0.6)
        ax.set_title(name)
        ax.set_xlabel("realized speed (m/s)")
    axes[0].set_ylabel("commanded speed (m/s)")
    assert image is not None  # at least one class
    fig.colorbar(image, ax=list(axes), label="probability mass", shrink=0.9)
    fig.savefig(path)
    return path


def calibration_figure(report: dict, path: str | Path, dpi: int = 150) -> Path:
    """The `bushwhack model eval` figure (PNG or PDF by suffix): one row per class — PIT histogram,
    reliability diagram, and mean and CVaR_α by commanded-speed layer (held-out data with 95 % block-
    bootstrap intervals against each forecaster) — with class names, units and sample counts."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    rows = {"model": report["model"], **report["baselines"]}
    names = report["class_names"]
    colours = {"model": "tab:blue", "histogram": "tab:orange", "gaussian": "tab:green"}
    fig = Figure(figsize=(13, 3.4 * len(names)), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(names), 3, squeeze=False)
    edges = np.asarray(report["layer_edges"])
    centres = 0.5 * (edges[1:] + edges[:-1])
    alpha = report["alpha"]
    for i, c in enumerate(names):
        n, stalls = report["class_samples"][i], report["stall_events"][i]
        ax = axes[i, 0]
        for f, r in rows.items():
            hist = np.asarray([np.nan if v is None else v for v in r["per_class"][c]["pit_histogram"]]) * 10
            ks = r["pit_ks"][c]
            ax.step(
                np.linspace(0, 1, 11),
                np.append(hist, hist[-1]),
                where="post",
                color=colours.get(f),
                label=f"{f} (KS {ks:.3f})" if ks is not None else f,
            )
        ax.axhline(1.0, color="k", lw=0.8, ls=":")
        ax.set(xlim=(0, 1), xlabel="PIT", ylabel="density", title=f"{c}: PIT histogram (n = {n}, {stalls} stalls)")
        ax.legend(fontsize=8)
        ax = axes[i, 1]
        for f, r in rows.items():
            rel = r["per_class"][c]["reliability"]
            levels = [float(t) for t in rel]
            ax.plot(levels, [rel[t] for t in rel], "o-", color=colours.get(f), label=f, ms=3)
        ax.plot([0, 1], [0, 1], "k:", lw=0.8)
        ax.set(
            xlim=(0, 1),
            ylim=(0, 1),
            xlabel="forecast quantile level τ",
            ylabel="share of held-out speeds ≤ quantile",
            title=f"{c}: reliability",
        )
        ax.legend(fontsize=8)
        ax = axes[i, 2]
        emp = report["empirical"][c]["layers"]
        have = np.asarray([cell["samples"] > 0 for cell in emp])
        for key, marker, label in (("mean", "s", "mean"), ("cvar", "o", f"CVaR$_{{{alpha:g}}}$")):
            val = np.asarray([np.nan if cell[key] is None else cell[key] for cell in emp])
            lo = np.asarray([np.nan if cell[key + "_ci"][0] is None else cell[key + "_ci"][0] for cell in emp])
            hi = np.asarray([np.nan if cell[key + "_ci"][1] is None else cell[key + "_ci"][1] for cell in emp])
            ax.errorbar(
                centres[have],
                val[have],
                yerr=[(val - lo)[have], (hi - val)[have]],
                fmt=marker,
                color="k",
                capsize=2,
                ms=4,
                label=f"held-out {label} (95 % CI)",
            )
            for f, r in rows.items():
                pred = np.asarray([np.nan if x[key] is None else x[key] for x in r["per_class"][c]["layers"]])
                ax.plot(
                    centres[have],
                    pred[have],
                    "-" if key == "cvar" else "--",
                    color=colours.get(f),
                    label=f"{f} {label}",
                )
        for k in np.flatnonzero(have):
            ax.annotate(str(emp[k]["samples"]), (centres[k], 0), fontsize=6, ha="center", va="bottom")
        ax.set(
            xlim=(0, edges[-1]),
            ylim=(0, edges[-1]),
            xlabel="commanded speed (m/s)",
            ylabel="realized speed (m/s)",
            title=f"{c}: mean, CVaR by layer (n per layer)",
        )
        ax.legend(fontsize=6, ncol=2)
    fig.suptitle(
        f"Held-out calibration: {report['samples']} samples in {report['blocks']} time blocks "
        f"(weights: {report['weights']})"
    )
    fig.savefig(path, dpi=dpi)
    return path
