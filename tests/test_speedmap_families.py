"""Table model families and baselines (stack/speedmap/families.py, TableNet): against counts, through the
model file, and trained on a log with one long stall."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from test_speedmap_episodes import write_terrain_drive

from stack.speedmap import families
from stack.speedmap.config import ModelConfig, TrainConfig
from stack.speedmap.dataset import load_dataset
from stack.speedmap.model import ModelFileError, SpeedModel, TableNet, bin_edges
from stack.speedmap.train import train_model

EDGES = bin_edges(5.0, 10)


def test_histogram_baseline_is_the_smoothed_counts() -> None:
    cmd = np.array([0.2, 0.3, 0.3, 4.9, 4.9])
    cls = np.array([0, 0, 0, 1, 1])
    real = np.array([0.1, 0.1, 0.7, 4.4, 9.0])  # 9 m/s counts in the last bin
    counts = families.speed_counts(cmd, cls, real, np.ones(5), 2, families.commanded_edges(5.0, 10), EDGES)
    assert counts.shape == (2, 10, 10) and counts.sum() == 5
    assert counts[0, 0, 0] == 2 and counts[0, 0, 1] == 1 and counts[1, 9, 8] == 1 and counts[1, 9, 9] == 1
    table = families.histogram_table(counts, 0.5)
    np.testing.assert_allclose(table[0, 0], (counts[0, 0] + 0.5) / (3 + 5.0))
    np.testing.assert_allclose(table[0, 5], np.full(10, 0.1))  # no data: uniform
    # weights count as fractional samples
    w = np.array([0.25, 0.25, 1.0, 1.0, 1.0])
    weighted = families.speed_counts(cmd, cls, real, w, 2, families.commanded_edges(5.0, 10), EDGES)
    assert weighted[0, 0, 0] == 0.5


def test_gaussian_baseline_integrates_the_normal_over_the_bins() -> None:
    cmd = np.full(4, 2.2)
    real = np.array([1.8, 2.0, 2.2, 2.4])
    moments = families.speed_moments(cmd, np.zeros(4, int), real, np.ones(4), 1, families.commanded_edges(5.0, 10), 5.0)
    table = families.gaussian_table(moments, EDGES)
    mu, sd = real.mean(), real.std()
    cdf = [0.5 * (1 + math.erf((e - mu) / (sd * math.sqrt(2)))) for e in EDGES[1:-1]]
    want = np.diff(np.concatenate([[0.0], cdf, [1.0]]))
    np.testing.assert_allclose(table[0, 4], want / want.sum(), atol=1e-8)
    # an empty cell borrows its class's pooled moments
    np.testing.assert_allclose(table[0, 0], table[0, 4])


def test_ratio_table_moves_with_the_command() -> None:
    """A kernel table in ratio space: 'drives at 0.7 of the command' puts the mass at 0.7 × s."""
    table = torch.zeros(1, 2, 24)
    table[0, :, 14] = 1.0  # ratio bin [0.70, 0.75)
    net = TableNet(table, torch.tensor([0.25, 0.75]), True, ratio_max=1.2, num_bins=10)
    model = SpeedModel(["veg"], 5.0, 10, (), net=net, family="kernel")
    pmf = model.pmf(np.ones((3, 1)), np.array([1.0, 3.0, 5.0]))
    # speeds [0.70, 0.75)·s: 0.70–0.75 (bin 1), 2.10–2.25 (bin 4), 3.50–3.75 (bin 7)
    np.testing.assert_allclose(pmf.argmax(1), [1, 4, 7])
    np.testing.assert_allclose(pmf.max(1), 1.0, atol=1e-5)
    # at 0.7 m/s the ratio bin covers 0.490–0.525 m/s: (0.5 − 0.49)/0.035 of it below the 0.5 m/s edge
    straddling = model.pmf(np.ones((1, 1)), np.array([0.7]))[0]
    np.testing.assert_allclose(straddling[:2], [0.01 / 0.035, 0.025 / 0.035], atol=1e-5)
    # at a crawl the ratio's scale is one speed bin (0.5 m/s), not the command: 0.35–0.375 m/s at 0.2 m/s
    crawl = model.pmf(np.ones((1, 1)), np.array([0.2]))[0]
    assert crawl[0] == pytest.approx(1.0, abs=1e-5)


def test_table_models_round_trip_and_bad_tables_fail(tmp_path: Path) -> None:
    path = tmp_path / "drive.mcap"
    write_terrain_drive(path, stall_s=0.0, short_stall_s=0.0)
    data = load_dataset([path])
    for family in ("histogram", "kernel"):
        model = train_model(data, ModelConfig(family=family), TrainConfig(seed=0))
        saved = model.save(tmp_path / f"{family}.pt")
        loaded = SpeedModel.load(saved, expected_class_names=["dirt", "vegetation"])
        assert loaded.family == family and loaded.family_params == model.family_params
        speeds = np.linspace(0.2, 4.8, 7)
        np.testing.assert_allclose(loaded.pmf_table(speeds), model.pmf_table(speeds), atol=1e-7)
        assert model.training.split == "blocks" and model.training.speed_counts
    payload = torch.load(saved, weights_only=True)
    payload["state_dict"]["table"] = -payload["state_dict"]["table"]
    torch.save(payload, tmp_path / "bad.pt")
    with pytest.raises(ModelFileError, match="not PMFs"):
        SpeedModel.load(tmp_path / "bad.pt")
    payload["family"] = "forest"
    torch.save(payload, tmp_path / "bad.pt")
    with pytest.raises(ModelFileError, match="family 'forest' is not one of mlp, histogram, kernel"):
        SpeedModel.load(tmp_path / "bad.pt")


@pytest.mark.parametrize("family", ["kernel", "mlp"])
def test_one_long_stall_stays_where_it_happened(tmp_path: Path, family: str) -> None:
    """A 20 s stall at 3.2 m/s commanded: at commanded speeds where the log never stalled the model puts
    at most a few per cent of vegetation's mass on 'stuck' (the first speed bin)."""
    path = tmp_path / "drive.mcap"
    write_terrain_drive(path, stall_s=20.0, stall_cmd=3.2, short_stall_s=0.0)
    data = load_dataset([path])
    model = train_model(data, ModelConfig(family=family), TrainConfig(seed=0, epochs=10))
    veg = np.array([[0.0, 1.0]] * 4, np.float32)
    stuck = model.pmf(veg, np.array([1.0, 1.5, 4.0, 4.5]))[:, 0]
    assert np.all(stuck < 0.05), stuck.round(3)
