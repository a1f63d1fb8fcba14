"""`bushwhack model eval` and the training warnings, end to end on real MCAP files (train on one drive,
judge on another seed's), and their bad-input errors."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest
from test_speedmap_episodes import write_terrain_drive

from stack.speedmap.cli import add_model_parser, add_train_parser
from stack.speedmap.dataset import load_dataset
from stack.speedmap.episodes import find_episodes
from stack.speedmap.evaluate import EvalOptions, baselines_from_summary, evaluate
from stack.speedmap.model import SpeedModel


def run(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="bushwhack")
    sub = parser.add_subparsers(dest="command", required=True)
    add_train_parser(sub)
    add_model_parser(sub)
    args = parser.parse_args(argv)
    return int(args.func(args))


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    tmp = tmp_path_factory.mktemp("eval")
    train_log, test_log = tmp / "train.mcap", tmp / "test.mcap"
    write_terrain_drive(train_log, seed=0)
    write_terrain_drive(test_log, seed=1)
    model = tmp / "model.pt"
    assert run(["train", str(train_log), "-o", str(model), "--quiet", "--set", "model.family=kernel"]) == 0
    return {"train": train_log, "test": test_log, "model": model, "tmp": tmp}


def test_eval_json_and_figure(trained: dict[str, Path], capsys: pytest.CaptureFixture[str]) -> None:
    plot = trained["tmp"] / "calibration.png"
    capsys.readouterr()
    code = run(["model", "eval", str(trained["model"]), str(trained["test"]), "--json", "--plot", str(plot)])
    assert code == 0
    report = json.loads(capsys.readouterr().out)
    for key in ("nll", "crps"):
        assert isinstance(report["model"][key], float)
        assert isinstance(report["baselines"]["histogram"][key], float)
        assert isinstance(report["baselines"]["gaussian"][key], float)
    assert set(report["model"]["pit_ks"]) == {"dirt", "vegetation"}
    assert report["class_names"] == ["dirt", "vegetation"]
    assert report["stall_events"] == [0, 2]  # the held-out drive's two known stalls
    lo, hi = report["model"]["nll_ci"]
    assert lo <= report["model"]["nll"] <= hi
    # the histogram baseline's difference to the model is its NLL minus the model's
    h = report["baselines"]["histogram"]
    assert h["nll_minus_model"] == pytest.approx(h["nll"] - report["model"]["nll"], abs=1e-5)
    veg = report["empirical"]["vegetation"]["layers"]
    assert sum(cell["samples"] for cell in veg) == report["class_samples"][1]
    assert plot.stat().st_size > 10_000


def test_eval_scores_match_a_direct_computation(trained: dict[str, Path]) -> None:
    """The report's NLL is the weighted mean of −log p(bin) over the held-out samples."""
    model = SpeedModel.load(trained["model"])
    data = load_dataset([trained["test"]], model.class_names)
    episodes = find_episodes(data)
    report = evaluate({"model": model, **baselines_from_summary(model)}, data, episodes, EvalOptions())
    pmf = model.pmf(np.eye(2, dtype=np.float32)[data.class_index], data.commanded_speed).astype(np.float64)
    bins = np.clip((np.clip(data.realized_speed, 0, 5) / 0.5).astype(int), 0, 9)
    nll = -np.log(pmf[np.arange(len(data)), bins])
    assert report["model"]["nll"] == pytest.approx(float(np.average(nll, weights=episodes.weight)), abs=1e-5)
    unweighted = evaluate({"model": model}, data, episodes, EvalOptions(weights="samples"))
    assert unweighted["model"]["nll"] == pytest.approx(float(nll.mean()), abs=1e-5)
    # dirt drives at 0.95 × the command: its held-out empirical mean in the 1.0–1.5 m/s layer (commanded
    # 1.0 m/s) is ≈ 0.95 m/s
    dirt = report["empirical"]["dirt"]["layers"][2]
    assert dirt["mean"] == pytest.approx(0.95, abs=0.02) and dirt["mean_ci"][0] <= dirt["mean"] <= dirt["mean_ci"][1]
    # the text report names the forecasters
    from stack.speedmap.cli import eval_table

    text = eval_table(report)
    assert "histogram" in text and "gaussian" in text and "vegetation: CVaR_0.1" in text


def test_eval_bad_inputs(trained: dict[str, Path], capsys: pytest.CaptureFixture[str]) -> None:
    tmp = trained["tmp"]
    dirt_only = tmp / "dirt_only.mcap"
    write_terrain_drive(dirt_only, vegetation=False, stall_s=0.0)
    capsys.readouterr()
    assert run(["model", "eval", str(trained["model"]), str(dirt_only)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0
    assert "no usable held-out samples of class vegetation" in err
    assert "(samples per class: dirt 3600, vegetation 0)" in err
    other_classes = tmp / "rock.mcap"
    write_terrain_drive(other_classes, classes=("dirt", "vegetation", "rock"))
    assert run(["model", "eval", str(trained["model"]), str(other_classes)]) == 2
    err = capsys.readouterr().err.strip()
    assert "classes [dirt, vegetation, rock] are not the model's [dirt, vegetation]" in err
    husky = tmp / "husky.mcap"
    write_terrain_drive(husky, robot="husky")
    assert run(["model", "eval", str(trained["model"]), str(husky), "--robot", "warthog"]) == 2
    err = capsys.readouterr().err.strip()
    assert "no topic ending in /warthog/sim/speed; topics: bw/husky/sim/speed" in err
    assert run(["model", "eval", str(tmp / "absent.pt"), str(husky)]) == 2
    assert "file not found" in capsys.readouterr().err


def test_train_warns_about_classes_without_tail_data(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = tmp_path / "dirt_only.mcap"
    write_terrain_drive(log, vegetation=False, stall_s=0.0)
    code = run(["train", str(log), "-o", str(tmp_path / "m.pt"), "--quiet", "--set", "model.family=histogram"])
    assert code == 0
    err = capsys.readouterr().err
    assert "warning: class vegetation: 0 samples (fewer than training.min_class_samples = 300)" in err
    assert "warning: class dirt: no stall events in" in err
