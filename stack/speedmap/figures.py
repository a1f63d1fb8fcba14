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
