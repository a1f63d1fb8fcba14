"""Model file: round trip with metadata; missing, corrupt and mismatched files fail with the reason."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from stack.speedmap.model import FORMAT_VERSION, ModelFileError, SpeedModel, TrainingSummary

CLASSES = ("dirt", "vegetation")


def saved(tmp_path: Path, **changes: object) -> Path:
    """A valid model file, then with top-level keys changed (None = removed)."""
    model = SpeedModel(
        CLASSES,
        hidden_sizes=(16, 8),
        seed=2,
        training=TrainingSummary(class_counts=[3, 4], sources=["a.mcap"], seed=2, val_nll=1.5),
    )
    path = model.save(tmp_path / "model.pt")
    if changes:
        payload = torch.load(path, weights_only=True)
        for key, value in changes.items():
            if value is None:
                payload.pop(key)
            else:
                payload[key] = value
        torch.save(payload, path)
    return path


def test_round_trip_keeps_weights_and_metadata(tmp_path: Path) -> None:
    model = SpeedModel(CLASSES, hidden_sizes=(16, 8), seed=2)
    model.training = TrainingSummary(
        class_counts=[3, 4], class_speed_counts=[[1, 2], [3, 1]], sources=["a.mcap"], seed=2, val_nll=1.5
    )
    path = model.save(tmp_path / "sub" / "model.pt")
    loaded = SpeedModel.load(path, expected_class_names=list(CLASSES))
    assert loaded.class_names == CLASSES and loaded.hidden_sizes == (16, 8) and loaded.s_max == 5.0
    np.testing.assert_allclose(loaded.edges, np.linspace(0, 5, 11))
    assert loaded.training.sources == ["a.mcap"] and loaded.training.val_nll == 1.5
    assert loaded.training.class_speed_counts == [[1, 2], [3, 1]]
    speeds = np.array([0.25, 2.75])
    np.testing.assert_array_equal(loaded.pmf_table(speeds), model.pmf_table(speeds))
    assert loaded.metadata()["format_version"] == FORMAT_VERSION
    np.testing.assert_allclose(model.pmf_table(speeds).sum(-1), 1.0, atol=1e-6)


@pytest.mark.parametrize(
    ("changes", "reason"),
    [
        ({"format_version": 99}, "format version 99 is not supported"),
        ({"class_names": None}, "missing metadata: class_names"),
        ({"format": "something else"}, "not a Bushwhack speed-map model"),
        ({"bin_edges": [0.0, 1.0, 7.0]}, "bin_edges are not equal bins"),
        ({"hidden_sizes": [32, 8]}, "weights do not fit"),
        ({"class_names": ["dirt", "dirt"]}, "unique"),
        ({"s_max": -1.0}, "s_max must be a positive number"),
    ],
)
def test_mismatched_file_names_the_reason(tmp_path: Path, changes: dict, reason: str) -> None:
    path = saved(tmp_path, **changes)
    with pytest.raises(ModelFileError, match=reason) as info:
        SpeedModel.load(path)
    assert str(path) in str(info.value) and info.value.path == path


def test_expected_values_are_checked(tmp_path: Path) -> None:
    path = saved(tmp_path)
    with pytest.raises(ModelFileError, match=r"class names \['dirt', 'vegetation'\] do not match"):
        SpeedModel.load(path, expected_class_names=["dirt", "grass"])
    with pytest.raises(ModelFileError, match="s_max"):
        SpeedModel.load(path, expected_s_max=4.0)
    with pytest.raises(ModelFileError, match="speed bins"):
        SpeedModel.load(path, expected_num_bins=20)


def test_missing_corrupt_and_nan_files(tmp_path: Path) -> None:
    with pytest.raises(ModelFileError, match="file not found"):
        SpeedModel.load(tmp_path / "absent.pt")
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(saved(tmp_path).read_bytes()[:200])
    with pytest.raises(ModelFileError, match="corrupt"):
        SpeedModel.load(corrupt)
    path = saved(tmp_path)
    payload = torch.load(path, weights_only=True)
    first = next(iter(payload["state_dict"]))
    payload["state_dict"][first][0] = float("nan")
    torch.save(payload, path)
    with pytest.raises(ModelFileError, match="NaN"):
        SpeedModel.load(path)
