"""`bushwhack model eval`: a speed model judged as a probabilistic forecaster on held-out logs, next to
two baselines fitted on the same training data.

Forecasters: the model, and from its file's training summary (the training split's event-weighted
realized-speed counts and moments per (class, commanded-speed bin), stack/speedmap/train.py) a
Dirichlet-smoothed histogram and a Gaussian per (class, commanded-speed bin)
(stack/speedmap/families.py). Every forecaster is scored on the same held-out samples with the scores
of stack/speedmap/scores.py, overall, per class and per (class, commanded-speed layer); the held-out
samples weigh their event weights (one long stall is one event, stack/speedmap/episodes.py) unless
``weights="samples"``.

Intervals: the held-out logs are cut into time blocks ("episodes"); a bootstrap resamples whole blocks
with replacement (`num_bootstrap` replicates, seeded) and reports the 2.5–97.5 % range of the empirical
mean and CVaR_α per cell and of each forecaster's NLL and its NLL difference to the model.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch
from mcap.records import Channel

from stack.record.reading import StreamReader
from stack.speedmap import families, risk, scores
from stack.speedmap.config import SpeedMapConfig
from stack.speedmap.dataset import SpeedDataset, load_dataset, observed_class_names, read_speed_samples
from stack.speedmap.episodes import Episodes, find_episodes
from stack.speedmap.model import SpeedModel, TableNet
from stack.speedmap.train import episode_rules


class EvalError(ValueError):
    """Evaluation cannot run (no baselines in the model file, no held-out samples of a class, ...)."""


@dataclass(frozen=True)
class EvalOptions:
    alpha: float = 0.1  # CVaR level
    num_layers: int = 10  # commanded-speed layers over [0, s_max]
    num_bootstrap: int = 200  # bootstrap replicates over blocks
    seed: int = 0
    weights: str = "events"  # "events" (event weights) | "samples" (every sample weighs 1)
    min_cell_samples: int = 30  # a (class, layer) cell with fewer held-out samples is reported, not scored


def baselines_from_summary(model: SpeedModel, concentration: float = 0.5) -> dict[str, SpeedModel]:
    """The histogram and Gaussian baselines from the model file's training counts."""
    t = model.training
    if not t.speed_counts or not t.speed_moments:
        raise EvalError(
            "the model file has no training counts (trained before `bushwhack model eval` existed); "
            "retrain it with `bushwhack train`"
        )
    counts, moments = np.asarray(t.speed_counts, np.float64), np.asarray(t.speed_moments, np.float64)
    kc = counts.shape[1]
    knots = torch.as_tensor(families.knot_centres(model.s_max, kc) / model.s_max)
    out = {}
    for name, table in (
        ("histogram", families.histogram_table(counts, concentration)),
        ("gaussian", families.gaussian_table(moments, model.edges)),
    ):
        net = TableNet(torch.as_tensor(table, dtype=torch.float32), knots, False)
        out[name] = SpeedModel(model.class_names, model.s_max, model.num_bins, (), net=net, family="histogram")
    return out


def forecast(model: SpeedModel, data: SpeedDataset) -> np.ndarray:
    """[N, B] the model's PMF for each sample (its class one-hot and commanded speed)."""
    one_hot = np.eye(model.num_classes, dtype=np.float32)[data.class_index]
    return model.pmf(one_hot, np.asarray(data.commanded_speed, np.float32)).astype(np.float64)


def _interval(replicates: np.ndarray) -> list[float | None]:
    """[2.5 %, 97.5 %] over axis 0, None where undefined."""
    lo, hi = np.nanpercentile(replicates, [2.5, 97.5], axis=0) if np.isfinite(replicates).any() else (np.nan,) * 2
    return [_num(lo), _num(hi)]


def _num(x: float) -> float | None:
    x = float(x)
    return None if not np.isfinite(x) else round(x, 6)


def evaluate(
    forecasters: Mapping[str, SpeedModel], data: SpeedDataset, episodes: Episodes, options: EvalOptions | None = None
) -> dict:
    """The report (JSON-ready dict): per forecaster overall/per-class/per-layer scores, and the held-out
    data's empirical mean and CVaR with bootstrap intervals (see the module docstring)."""
    opt = options or EvalOptions()
    names = list(data.class_names)
    c, n = len(names), len(data)
    first = next(iter(forecasters.values()))
    edges, s_max = first.edges, first.s_max
    weight = episodes.weight if opt.weights == "events" else np.ones(n)
    layer_edges = np.linspace(0.0, s_max, opt.num_layers + 1)
    layer = families.bin_of(data.commanded_speed, layer_edges)
    cls = np.asarray(data.class_index, np.int64)
    cell = cls * opt.num_layers + layer  # [N] (class, layer) cell
    num_cells = c * opt.num_layers
    real = np.clip(np.asarray(data.realized_speed, np.float64), 0.0, s_max)
    rng = np.random.default_rng(opt.seed)
    nb = episodes.num_blocks
    multiplicity = rng.multinomial(nb, np.full(nb, 1.0 / nb), size=opt.num_bootstrap).astype(np.float64)  # [R, nb]
    block = episodes.block

    # empirical statistics of the held-out data, with block-bootstrap intervals
    def stats(w: np.ndarray) -> tuple[np.ndarray, ...]:
        return (
            scores.group_mean(real, cls, w, c),
            scores.group_cvar(real, cls, w, c, opt.alpha),
            scores.group_mean(real, cell, w, num_cells),
            scores.group_cvar(real, cell, w, num_cells, opt.alpha),
        )

    point = stats(weight)
    boot = [stats(weight * m[block]) for m in multiplicity]  # one vectorised pass per replicate
    reps = [np.stack([b[i] for b in boot]) for i in range(4)]
    cell_samples = np.bincount(cell, minlength=num_cells)
    class_samples = np.bincount(cls, minlength=c)
    report: dict = {
        "samples": n,
        "blocks": nb,
        "class_names": names,
        "class_samples": class_samples.tolist(),
        "stall_events": np.bincount(episodes.stall_class, minlength=c).tolist(),
        "alpha": opt.alpha,
        "weights": opt.weights,
        "bootstrap": {"replicates": opt.num_bootstrap, "unit": "time block", "seed": opt.seed},
        "layer_edges": [float(e) for e in layer_edges],
        "empirical": {
            name: {
                "samples": int(class_samples[i]),
                "mean": _num(point[0][i]),
                "mean_ci": _interval(reps[0][:, i]),
                "cvar": _num(point[1][i]),
                "cvar_ci": _interval(reps[1][:, i]),
                "layers": [
                    {
                        "samples": int(cell_samples[i * opt.num_layers + k]),
                        "mean": _num(point[2][i * opt.num_layers + k]),
                        "mean_ci": _interval(reps[2][:, i * opt.num_layers + k]),
                        "cvar": _num(point[3][i * opt.num_layers + k]),
                        "cvar_ci": _interval(reps[3][:, i * opt.num_layers + k]),
                    }
                    for k in range(opt.num_layers)
                ],
            }
            for i, name in enumerate(names)
        },
    }
    per_sample_nll: dict[str, np.ndarray] = {}
    results: dict[str, dict] = {}
    for fname, model in forecasters.items():
        pmf = forecast(model, data)
        nll = scores.nll(pmf, real, edges)
        crps = scores.crps(pmf, real, edges)
        per_sample_nll[fname] = nll
        results[fname] = _forecaster_report(pmf, nll, crps, real, cls, cell, weight, names, opt, cell_samples, edges)
    # NLL intervals (and differences to the first forecaster, the model) from per-block sums
    w_block = np.bincount(block, weights=weight, minlength=nb)
    boot_mass = multiplicity @ w_block
    base = next(iter(per_sample_nll))
    for fname, nll in per_sample_nll.items():
        sums = np.bincount(block, weights=nll * weight, minlength=nb)
        results[fname]["nll_ci"] = _interval((multiplicity @ sums) / boot_mass)
        if fname != base:
            diff = np.bincount(block, weights=(nll - per_sample_nll[base]) * weight, minlength=nb)
            results[fname]["nll_minus_model"] = _num(float(diff.sum() / w_block.sum()))
            results[fname]["nll_minus_model_ci"] = _interval((multiplicity @ diff) / boot_mass)
    names_list = list(forecasters)
    report["model"] = results[names_list[0]]
    report["baselines"] = {k: results[k] for k in names_list[1:]}
    return report


def _forecaster_report(
    pmf: np.ndarray,
    nll: np.ndarray,
    crps: np.ndarray,
    real: np.ndarray,
    cls: np.ndarray,
    cell: np.ndarray,
    weight: np.ndarray,
    names: list[str],
    opt: EvalOptions,
    cell_samples: np.ndarray,
    edges: np.ndarray,
) -> dict:
    c, k = len(names), opt.num_layers
    num_cells = c * k
    mass = np.bincount(cell, weights=weight, minlength=num_cells)
    class_mass = np.bincount(cls, weights=weight, minlength=c)
    # the forecast of a cell's pooled distribution: the weighted mixture of its samples' PMFs
    cell_pmf: np.ndarray = np.stack(
        [np.bincount(cell, weights=pmf[:, b] * weight, minlength=num_cells) for b in range(pmf.shape[1])], -1
    ).astype(np.float64)
    class_pmf = cell_pmf.reshape(c, k, -1).sum(1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cell_pmf = cell_pmf / mass[:, None]
        class_pmf = class_pmf / class_mass[:, None]
    cell_ok = mass > 0
    cell_mean = np.where(cell_ok, risk.mean(np.where(cell_ok[:, None], cell_pmf, 1.0), edges), np.nan)
    cell_cvar = np.where(cell_ok, risk.cvar(np.where(cell_ok[:, None], cell_pmf, 1.0), edges, opt.alpha), np.nan)
    class_ok = class_mass > 0
    class_mean = np.where(class_ok, risk.mean(np.where(class_ok[:, None], class_pmf, 1.0), edges), np.nan)
    class_cvar = np.where(class_ok, risk.cvar(np.where(class_ok[:, None], class_pmf, 1.0), edges, opt.alpha), np.nan)
    cell_nll = scores.group_mean(nll, cell, weight, num_cells)
    cell_crps = scores.group_mean(crps, cell, weight, num_cells)
    class_nll = scores.group_mean(nll, cls, weight, c)
    class_crps = scores.group_mean(crps, cls, weight, c)
    per_class, pit_ks = {}, {}
    for i, name in enumerate(names):
        rows = cls == i
        cdf = scores.pit_cdf(pmf[rows], real[rows], edges, weight[rows])
        pit_ks[name] = _num(scores.ks_distance(cdf))
        per_class[name] = {
            "nll": _num(class_nll[i]),
            "crps": _num(class_crps[i]),
            "pit_ks": pit_ks[name],
            "pit_histogram": [_num(x) for x in scores.pit_histogram(cdf)],
            "reliability": {
                f"{tau:g}": _num(v) for tau, v in zip(scores.RELIABILITY_LEVELS, scores.reliability(cdf), strict=True)
            },
            "mean": _num(class_mean[i]),
            "cvar": _num(class_cvar[i]),
            "layers": [
                {
                    "nll": _num(cell_nll[i * k + j]),
                    "crps": _num(cell_crps[i * k + j]),
                    "mean": _num(cell_mean[i * k + j]),
                    "cvar": _num(cell_cvar[i * k + j]),
                    "scored": bool(cell_samples[i * k + j] >= opt.min_cell_samples),
                }
                for j in range(k)
            ],
        }
    w_sum = weight.sum()
    return {
        "nll": _num(float((nll * weight).sum() / w_sum)),
        "crps": _num(float((crps * weight).sum() / w_sum)),
        "pit_ks": pit_ks,
        "per_class": per_class,
    }


def log_topics(path: str | Path) -> list[str]:
    """The topics of an MCAP log's channels (what was found, for error messages)."""
    topics: list[str] = []
    try:
        with Path(path).open("rb") as f:
            for record in StreamReader(f).records:
                if isinstance(record, Channel) and record.topic not in topics:
                    topics.append(record.topic)
    except Exception:  # noqa: BLE001 - a damaged tail still lists the topics before it
        pass
    return topics


def load_held_out(
    paths: Sequence[str | Path], model: SpeedModel, config: SpeedMapConfig, robot: str | None = None
) -> tuple[SpeedDataset, Episodes]:
    """The held-out samples of the logs (the training extraction rules) and their blocks and event weights;
    EvalError names what is missing and what was found (topics, classes, samples per class)."""
    suffix = f"/{robot}{config.dataset.topic_suffix}" if robot else config.dataset.topic_suffix
    for path in paths:
        if not Path(path).is_file():
            raise EvalError(f"log {path}: file not found")
        topics = log_topics(path)
        if not any(t.endswith(suffix) for t in topics):
            raise EvalError(f"log {path}: no topic ending in {suffix}; topics: {', '.join(topics) or 'none'}")
        raw = read_speed_samples(path, suffix)
        found = observed_class_names([raw])
        if found and set(found) != set(model.class_names):
            raise EvalError(
                f"log {path}: classes [{', '.join(found)}] are not the model's [{', '.join(model.class_names)}]"
            )
    dataset = load_dataset(paths, model.class_names, replace(config.dataset, topic_suffix=suffix))
    counts = dataset.class_counts()
    missing = [c for c, n in zip(model.class_names, counts, strict=True) if n == 0]
    if missing:
        found_text = ", ".join(f"{c} {n}" for c, n in zip(model.class_names, counts, strict=True))
        raise EvalError(
            f"logs {', '.join(Path(p).name for p in paths)}: no usable held-out samples of class "
            f"{', '.join(missing)} (samples per class: {found_text})"
        )
    episodes = find_episodes(dataset, episode_rules(config.training))
    return dataset, episodes
