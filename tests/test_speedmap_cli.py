"""`bushwhack train`, `bushwhack model show` and `bushwhack bench speedmap` through their parsers."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest
from test_speedmap_dataset import write_drive

from stack.experiments import bench_speedmap
from stack.speedmap.cli import add_model_parser, add_train_parser
from stack.speedmap.model import SpeedModel


def run(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="bushwhack")
    sub = parser.add_subparsers(dest="command", required=True)
    add_train_parser(sub)
    add_model_parser(sub)
    args = parser.parse_args(argv)
    return args.func(args)


def test_train_then_show(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = tmp_path / "drive.mcap"
    write_drive(log)
    model_path = tmp_path / "models" / "m.pt"
    argv = ["train", str(log), "-o", str(model_path), "--epochs", "2", "--seed", "4", "--json"]
    assert run([*argv, "--set", "model.family=mlp"]) == 0
    out = capsys.readouterr()
    summary = json.loads(out.out)
    assert summary["samples"] == 245 and summary["extraction"]["transients"] == 200
    assert "epoch   2/2" in out.err and "val NLL" in out.err
    model = SpeedModel.load(model_path, expected_class_names=["dirt", "vegetation", "rock"])
    assert model.training.seed == 4 and model.training.sources == ["drive.mcap"] and model.training.epochs == 2

    assert run(["model", "show", str(model_path), "--json"]) == 0
    assert not model_path.with_suffix(".png").exists()  # no figure unless asked for
    assert run(["model", "show", str(model_path), "--json", "--figure"]) == 0
    meta = json.loads(capsys.readouterr().out.split("\n}\n", 1)[1])
    assert meta["class_names"] == ["dirt", "vegetation", "rock"] and meta["format_version"] == 1
    assert meta["training"]["class_counts"] == [145, 50, 50]
    figure = Path(meta["figure"])
    assert figure == model_path.with_suffix(".png") and figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    assert run(["model", "show", str(model_path), "--no-figure"]) == 0
    assert "validation" in capsys.readouterr().out


def test_bad_inputs_exit_2_with_reason(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert run(["model", "show", str(tmp_path / "none.pt")]) == 2
    assert "file not found" in capsys.readouterr().err
    assert run(["train", str(tmp_path / "none.mcap"), "-o", str(tmp_path / "m.pt")]) == 2
    assert "not found" in capsys.readouterr().err
    log = tmp_path / "drive.mcap"
    write_drive(log)
    assert run(["train", str(log), "-o", str(tmp_path / "m.pt"), "--set", "training.epochs=0"]) == 2
    assert "training.epochs" in capsys.readouterr().err


def test_bench_prints_json(capsys: pytest.CaptureFixture[str]) -> None:
    parser = argparse.ArgumentParser()
    bench_speedmap.add_arguments(parser)
    args = parser.parse_args(["--size", "12", "--layers", "3", "--repeats", "2", "--naive-repeats", "1", "--json"])
    assert bench_speedmap.run(args) == 0
    report = json.loads(capsys.readouterr().out)
    results = report["results"]
    assert set(results) >= {"labels_cached", "labels_naive", "probs_mixture", "probs_naive_mixture"}
    assert results["labels_cached"]["max_abs_diff_vs_naive"] < 1e-5
    assert results["probs_mixture"]["max_abs_diff_vs_naive"] < 1e-5
