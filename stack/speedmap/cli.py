"""`bushwhack train LOG... -o MODEL` and `bushwhack model show MODEL` (wired into stack/cli.py).

Each `add_*_parser(subparsers)` adds its subcommand and sets ``func`` (``func(args) -> int``).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from stack.config import ConfigError, parse_override
from stack.speedmap.config import DEFAULT_CONFIG, load_config
from stack.speedmap.dataset import DatasetError, load_dataset
from stack.speedmap.model import ModelFileError, SpeedModel, read_model_file
from stack.speedmap.train import TrainProgress, train_model


def _add_json(parser: argparse.ArgumentParser) -> None:
    if "--json" not in parser._option_string_actions:
        parser.add_argument("--json", action="store_true", help="print the result as JSON")


def add_train_parser(subparsers: Any) -> argparse.ArgumentParser:
    """`bushwhack train LOG... -o MODEL`: learn the speed distribution model from MCAP logs."""
    p = subparsers.add_parser(
        "train",
        help="train the speed-distribution model from MCAP logs or ROS bags",
        description="Extract (commanded speed, terrain class, realized speed) "
        "tuples from the logs' /sim/speed channels (or, with --ros, from ROS "
        "bags through a topic-mapping file) and fit the model.",
    )
    p.add_argument(
        "logs",
        nargs="+",
        metavar="LOG",
        help="MCAP log files (with --ros: ROS 1 .bag files, rosbag2 folders or their .mcap/.db3 files)",
    )
    p.add_argument("--ros", action="store_true", help="the inputs are ROS bags (needs --topics)")
    p.add_argument(
        "--topics",
        metavar="FILE.yaml",
        help="with --ros: which topics hold the command, the realized speed and the terrain (see configs/ros_topics/)",
    )
    p.add_argument("-o", "--output", required=True, metavar="MODEL", help="model file to write")
    p.add_argument("--config", default=DEFAULT_CONFIG, help="speed-map config (default configs/speedmap.yaml)")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config value, e.g. --set training.epochs=20 (repeatable)",
    )
    p.add_argument("--epochs", type=int, help="training epochs (default 10)")
    p.add_argument("--lr", type=float, help="Adam learning rate (default 0.005)")
    p.add_argument("--batch-size", type=int)
    p.add_argument("--seed", type=int)
    p.add_argument("--val-fraction", type=float, help="share held out for validation (default 0.2)")
    p.add_argument("--classes", help="comma-separated class names (default: from the logs)")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    _add_json(p)
    p.set_defaults(func=run_train)
    return p


def add_model_parser(subparsers: Any) -> argparse.ArgumentParser:
    """`bushwhack model show MODEL`: metadata and the learned-map figure."""
    p = subparsers.add_parser("model", help="inspect speed-distribution model files")
    sub = p.add_subparsers(dest="model_command", metavar="COMMAND", required=True)
    show = sub.add_parser("show", help="print a model file's metadata (and, with --figure, its learned-map figure)")
    show.add_argument("model", metavar="MODEL", help="model file")
    show.add_argument(
        "--figure", nargs="?", const="", metavar="PNG", help="write the learned-map figure (default path: MODEL.png)"
    )
    show.add_argument("--no-figure", action="store_true", help="(the default: no figure unless --figure is given)")
    show.add_argument("--layers", type=int, default=10, help="commanded-speed rows of the figure (default 10)")
    _add_json(show)
    show.set_defaults(func=run_model_show)
    ev = sub.add_parser(
        "eval",
        help="judge a model on held-out logs: NLL, CRPS, PIT, reliability, mean and CVaR, against baselines",
        description="Score the model and two baselines fitted on its training data (a Dirichlet-smoothed "
        "histogram and a Gaussian per (class, commanded-speed bin)) on logs NOT used for training, per class "
        "and per commanded-speed layer, with intervals from a bootstrap over time blocks.",
    )
    ev.add_argument("model", metavar="MODEL", help="model file (from `bushwhack train`)")
    ev.add_argument("logs", nargs="+", metavar="LOG", help="held-out MCAP logs")
    ev.add_argument("--plot", metavar="FILE", help="write the calibration figure (PNG/PDF)")
    ev.add_argument("--alpha", type=float, default=0.1, help="CVaR level (default 0.1)")
    ev.add_argument("--layers", type=int, default=10, help="commanded-speed layers over [0, s_max] (default 10)")
    ev.add_argument("--bootstrap", type=int, default=200, help="bootstrap replicates over time blocks (default 200)")
    ev.add_argument("--seed", type=int, default=0, help="bootstrap seed")
    ev.add_argument(
        "--weights",
        choices=["events", "samples"],
        default="events",
        help="held-out samples weigh their event weight (one long stall = one event; default) or 1 each",
    )
    ev.add_argument("--robot", help="use only this robot namespace's bw/<robot>/sim/speed (default: any)")
    ev.add_argument("--config", default=DEFAULT_CONFIG, help="speed-map config (dataset and block rules)")
    _add_json(ev)
    ev.set_defaults(func=run_model_eval)
    return p


class ProgressLine:
    """Training progress on stderr: a tqdm bar over every batch of every epoch on a terminal (train and
    validation NLL beside it); one line per epoch otherwise (a log, not a bar)."""

    def __init__(self, stream: Any = None, width: int = 30):
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.bar: Any = None

    def __call__(self, p: TrainProgress) -> None:
        val = f"  val NLL {p.val_nll:.4f}" if p.val_nll is not None else ""
        line = f"epoch {p.epoch:>3}/{p.epochs} train NLL {p.train_nll:.4f}{val}  {p.seconds:6.1f} s"
        if not self.tty:
            if p.done:
                self.stream.write(line + "\n")
                self.stream.flush()
            return
        if self.bar is None:
            from stack.progress import bar

            self.bar = bar(p.epochs * max(p.num_batches, 1), "train", "batch", enabled=True, file=self.stream)
        self.bar.update((p.epoch - 1) * max(p.num_batches, 1) + p.batch - self.bar.n)
        self.bar.set_postfix_str(f"epoch {p.epoch}/{p.epochs}, train NLL {p.train_nll:.4f}{val}", refresh=False)
        if p.done:
            self.bar.write(line, file=self.stream)
            if p.epoch == p.epochs:
                self.bar.close()


def _overrides(args: argparse.Namespace) -> dict[str, Any]:
    out = dict(parse_override(text) for text in args.set)
    for attr, key in (
        ("epochs", "training.epochs"),
        ("lr", "training.learning_rate"),
        ("batch_size", "training.batch_size"),
        ("seed", "training.seed"),
        ("val_fraction", "training.val_fraction"),
    ):
        value = getattr(args, attr, None)
        if value is not None:
            out[key] = value
    return out


def run_train(args: argparse.Namespace) -> int:
    """Extract, train, save; a summary on stdout (JSON with --json). 2 on bad input."""
    if bool(args.ros) != bool(args.topics):
        print(
            "bushwhack train: --ros and --topics FILE.yaml go together (ROS bags need the topic mapping)",
            file=sys.stderr,
        )
        return 2
    report = None
    try:
        classes = [c.strip() for c in args.classes.split(",") if c.strip()] if args.classes else None
        if args.ros:
            from stack.speedmap.rosbag_dataset import load_ros_dataset, load_topics_config

            topics = load_topics_config(args.topics)
            # the topic file's `dataset:` rules apply over configs/speedmap.yaml, and --set over both
            file_rules = {f"dataset.{key}": value for key, value in topics.dataset.items()}
            config = load_config(args.config, {**file_rules, **_overrides(args)})
            dataset, report = load_ros_dataset(args.logs, topics, classes, config.dataset)
        else:
            config = load_config(args.config, _overrides(args))
            dataset = load_dataset(args.logs, classes, config.dataset)
    except (ConfigError, DatasetError) as e:
        print(f"bushwhack train: {e}", file=sys.stderr)
        return 2
    if report is not None:  # not progress: shown with --quiet too
        for line in report.problems():
            print(f"bushwhack train: {line}", file=sys.stderr)
    stats = asdict(dataset.stats)
    if not args.quiet:
        counts = ", ".join(f"{n} {c}" for n, c in zip(dataset.class_counts(), dataset.class_names, strict=True))
        print(
            f"data set: {len(dataset)} samples ({counts}) from {len(dataset.sources)} log(s); dropped "
            f"{stats['stops']} stops, {stats['transients']} transients, {stats['unknown_class']} unknown "
            f"terrain, {stats['decode_errors']} malformed",
            file=sys.stderr,
        )
    if len(dataset) == 0:
        print("bushwhack train: no usable samples in the logs (see the counts above)", file=sys.stderr)
        return 2
    for line in data_warnings(dataset, config.training):  # not progress: shown with --quiet too
        print(f"bushwhack train: warning: {line}", file=sys.stderr)
    model = train_model(dataset, config.model, config.training, None if args.quiet else ProgressLine())
    if not args.ros:  # the estimator's stalls in the same logs (stack/speedmap/hazard.py)
        from stack.speedmap.hazard import stall_hazard_from_logs

        model.stall_hazard = stall_hazard_from_logs(args.logs, model.class_names, model.edges)
    path = model.save(args.output)
    hazard = model.stall_hazard
    summary = {
        "model": str(path),
        "class_names": list(model.class_names),
        "samples": len(dataset),
        "val_nll": model.training.val_nll,
        "train_nll": model.training.train_nll,
        "extraction": stats,
        "stall_hazard": None
        if hazard is None
        else {"stalls": int(np.sum(hazard.stalls)), "metres": float(np.sum(hazard.metres))},
    }
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        val = f"{model.training.val_nll:.4f}" if model.training.val_nll is not None else "n/a"
        print(
            f"wrote {path}: {len(dataset)} samples, classes {', '.join(model.class_names)}, validation NLL {val} nats"
        )
        print(
            "stall hazard: "
            + (
                "none (no estimation/state in the logs)"
                if hazard is None
                else f"{int(np.sum(hazard.stalls))} stalls over {np.sum(hazard.metres):.0f} m driven"
            )
        )
    return 0


def run_model_show(args: argparse.Namespace) -> int:
    """Print metadata (JSON with --json) and write the learned-map PNG. 2 on a bad model file."""
    try:
        model = SpeedModel.load(args.model)
        payload = read_model_file(args.model)
    except ModelFileError as e:
        print(f"bushwhack model show: {e}", file=sys.stderr)
        return 2
    metadata = {k: v for k, v in payload.items() if k != "state_dict"}
    metadata["parameters"] = int(sum(p.numel() for p in model.net.parameters()))
    figure = None
    if args.figure is not None and not args.no_figure:
        from stack.speedmap.figures import learned_map_figure

        figure = learned_map_figure(model, args.figure or Path(args.model).with_suffix(".png"), args.layers)
        metadata["figure"] = str(figure)
    if args.json:
        print(json.dumps(metadata, indent=2))
        return 0
    t = model.training
    print(f"model      {args.model}  (format {metadata['format']} v{metadata['format_version']})")
    print(f"classes    {', '.join(model.class_names)}")
    shape = (
        f"hidden layers {list(model.hidden_sizes)}; {metadata['parameters']} parameters"
        if model.family == "mlp"
        else f"table {list(model.net.state_dict()['table'].shape)} ({json.dumps(model.family_params)})"
    )
    print(f"speed bins {model.num_bins} over [0, {model.s_max:g}] m/s; family {model.family}: {shape}")
    if t.class_counts:
        counts = ", ".join(f"{c}: {n}" for c, n in zip(model.class_names, t.class_counts, strict=True))
        print(f"trained on {t.num_train} + {t.num_val} validation samples ({counts})")
        fit = (
            f"{t.epochs} epochs (best {t.best_epoch}), lr {t.learning_rate}, batch {t.batch_size}"
            if model.family == "mlp"
            else "fitted from counts"
        )
        print(
            f"sources    {', '.join(t.sources) or '-'}; seed {t.seed}; {fit}; held-out split {t.split} "
            f"({t.blocks} time blocks); stall events {t.stall_events}"
        )
        val = f"{t.val_nll:.4f}" if t.val_nll is not None else "n/a"
        print(
            f"NLL        validation {val}, train {t.train_nll:.4f} (nats)"
            if t.train_nll is not None
            else f"NLL        validation {val}"
        )
    else:
        print("untrained (no training summary)")
    print_stall_hazard(model)
    if figure is not None:
        print(f"figure     {figure}")
    return 0


def print_stall_hazard(model: SpeedModel) -> None:
    """λ(class, commanded speed) per 100 m, with the metres and stalls behind each entry."""
    hazard = model.stall_hazard
    if hazard is None:
        print("stall hazard: none in this model file (train from logs with the estimator's estimation/state)")
        return
    edges = hazard.commanded_speed_edges
    rate = hazard.rate()
    print(
        f"stall hazard (stalls per 100 m; prior {hazard.prior_stalls:g} stalls / {hazard.prior_metres:g} m; "
        f"from {', '.join(hazard.sources) or '-'}):"
    )
    print("  cmd m/s    " + "".join(f"{name:>24}" for name in hazard.class_names))
    for k in range(len(edges) - 1):
        cells = "".join(
            f"{100 * rate[c, k]:>9.3f} ({hazard.stalls[c][k]:>2d}/{hazard.metres[c][k]:>6.0f} m)"
            for c in range(len(hazard.class_names))
        )
        print(f"  {edges[k]:4.1f}-{edges[k + 1]:<4.1f}  {cells}")


def data_warnings(dataset: Any, cfg: Any) -> list[str]:
    """One line per class whose tail the data cannot estimate: too few samples, or no stall events."""
    from stack.speedmap.episodes import find_episodes
    from stack.speedmap.train import episode_rules

    counts = dataset.class_counts()
    stalls = np.bincount(find_episodes(dataset, episode_rules(cfg)).stall_class, minlength=len(dataset.class_names))
    out = []
    for name, n, k in zip(dataset.class_names, counts, stalls, strict=True):
        if n < cfg.min_class_samples:
            out.append(
                f"class {name}: {n} samples (fewer than training.min_class_samples = {cfg.min_class_samples}); "
                "its distribution is mostly the prior"
            )
        elif k == 0:
            out.append(
                f"class {name}: no stall events in {n} samples (realized < {cfg.stall_speed:g} m/s and < "
                f"{cfg.stall_ratio:g} x commanded); its lower tail rests on no stall"
            )
    return out


def run_model_eval(args: argparse.Namespace) -> int:
    """Score MODEL on held-out LOGs against the baselines; table (or JSON), optional figure. 2 on bad input."""
    from stack.speedmap.evaluate import EvalError, EvalOptions, baselines_from_summary, evaluate, load_held_out

    name = "bushwhack model eval"
    try:
        model = SpeedModel.load(args.model)
        config = load_config(args.config)
        data, episodes = load_held_out(args.logs, model, config, args.robot)
        forecasters = {"model": model, **baselines_from_summary(model)}
        options = EvalOptions(args.alpha, args.layers, args.bootstrap, args.seed, args.weights)
        report = evaluate(forecasters, data, episodes, options)
    except (ModelFileError, ConfigError, DatasetError, EvalError) as e:
        print(f"{name}: {e}", file=sys.stderr)
        return 2
    report["model_file"] = str(args.model)
    report["family"] = model.family
    report["logs"] = [str(p) for p in args.logs]
    if args.plot:
        from stack.speedmap.figures import calibration_figure

        report["plot"] = str(calibration_figure(report, args.plot))
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    print(eval_table(report))
    if args.plot:
        print(f"figure     {report['plot']}")
    return 0


def eval_table(report: dict) -> str:
    """The text report: overall and per-class scores of the model and the baselines, and the CVaR per layer."""
    rows = {"model": report["model"], **report["baselines"]}
    names = report["class_names"]
    counts = ", ".join(f"{c} {n}" for c, n in zip(names, report["class_samples"], strict=True))
    stalls = ", ".join(f"{c} {n}" for c, n in zip(names, report["stall_events"], strict=True))
    lines = [
        f"held-out: {report['samples']} samples ({counts}) in {report['blocks']} time blocks; stall events: {stalls}; "
        f"weights: {report['weights']}",
        f"{'forecaster':<12}{'NLL nats [95% CI]':>26}{'CRPS m/s':>10}"
        + "".join(f"{'KS ' + c:>16}" for c in names)
        + f"{'ΔNLL vs model':>16}",
    ]
    for fname, r in rows.items():
        ci = r["nll_ci"]
        diff = r.get("nll_minus_model")
        lines.append(
            f"{fname:<12}{r['nll']:>10.4f} [{_f(ci[0])}, {_f(ci[1])}]{r['crps']:>10.4f}"
            + "".join(f"{_f(r['pit_ks'][c]):>16}" for c in names)
            + (f"{diff:>+16.4f}" if diff is not None else f"{'':>16}")
        )
    alpha = report["alpha"]
    edges = report["layer_edges"]
    for c in names:
        emp = report["empirical"][c]
        lines.append(
            f"{c}: CVaR_{alpha:g} by commanded-speed layer (m/s; empirical [95% CI] | "
            + " | ".join(rows)
            + "; n = held-out samples)"
        )
        for k, cell in enumerate(emp["layers"]):
            if not cell["samples"]:
                continue
            pred = " | ".join(_f(rows[f]["per_class"][c]["layers"][k]["cvar"]) for f in rows)
            lines.append(
                f"  {edges[k]:3.1f}-{edges[k + 1]:<3.1f}  n={cell['samples']:<5d} {_f(cell['cvar'])} "
                f"[{_f(cell['cvar_ci'][0])}, {_f(cell['cvar_ci'][1])}] | {pred}"
            )
    return "\n".join(lines)


def _f(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.3f}"
