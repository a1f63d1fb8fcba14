"""The speed-map module over real Zenoh: semantic grid in, risk-adjusted speed layers out; β and the
model file change at runtime."""

from __future__ import annotations

import numpy as np
import pytest

from stack.config import ConfigError
from stack.msgs.grid import msg_to_grid
from stack.msgs.layers import parse_layer_fields
from stack.runtime.client import GraphClient
from stack.speedmap.mapbuilder import SpeedMapBuilder
from stack.speedmap.model import SpeedModel
from stack.speedmap.node import SpeedMapNode
from tests.conftest import Spinning, wait_until
from tests.fakes import TWO_CLASSES, FakeMapping, half_dirt_labels


def test_speed_map_layers_and_runtime_beta_and_model_swap(robot, tmp_path):
    model_path = tmp_path / "model.pt"
    SpeedModel(["dirt", "vegetation"], seed=1).save(model_path)
    maps = []
    node = SpeedMapNode(robot=robot, overrides={"model_path": str(model_path), "beta": 0.0, "alpha": 0.1})
    fake = FakeMapping(robot=robot)
    fake.subscribe("speedmap/speed_map", lambda m, _: maps.append(m))
    with Spinning(node, fake):
        labels = half_dirt_labels()
        # the first map is re-sent until the new peers' routes carry it (Zenoh drops what goes out before)
        assert wait_until(lambda: maps or fake.send(labels, TWO_CLASSES, 1), 10, 0.3)
        fields, origin, res = msg_to_grid(maps[-1])
        assert origin == (-6.0, -4.0) and res == 0.4 and len(fields) == 10
        assert parse_layer_fields(list(fields)) == 5.0
        layers = np.stack(list(fields.values()))
        expected = SpeedMapBuilder(SpeedModel.load(model_path), 0.1, 0.0).build_from_labels(labels).risk_map
        np.testing.assert_allclose(layers, expected, atol=1e-6)
        assert (layers[:, :3, :3] < 0).all() and (layers[:, 5:, 5:] >= 0).all()
        with GraphClient(robot) as c:
            assert c.param_set("speedmap", "beta", 1.0)["ok"]
            fake.send(labels, TWO_CLASSES, 2)
            assert wait_until(lambda: maps[-1].timestamp.ToNanoseconds() == 2, 5)
            cvar_layers = np.stack(list(msg_to_grid(maps[-1])[0].values()))
            known = layers >= 0
            assert (cvar_layers[known] <= layers[known] + 1e-6).all() and (cvar_layers[known] < layers[known]).any()
            bad = c.param_set("speedmap", "beta", 1.5)
            assert not bad["ok"] and "beta" in bad["error"]
            missing = c.param_set("speedmap", "model_path", str(tmp_path / "nope.pt"))
            assert not missing["ok"] and "nope.pt" in missing["error"]
            other = tmp_path / "other.pt"
            SpeedModel(["dirt", "vegetation"], seed=7).save(other)
            assert c.param_set("speedmap", "model_path", str(other))["ok"]
            fake.send(labels, TWO_CLASSES, 3)
            assert wait_until(lambda: maps[-1].timestamp.ToNanoseconds() == 3, 5)
            swapped = np.stack(list(msg_to_grid(maps[-1])[0].values()))
            assert not np.allclose(swapped, cvar_layers)


def test_missing_model_fails_at_start_with_reason(robot, tmp_path):
    with pytest.raises(ConfigError, match="model_path.*(no such|not found|does not exist|missing)"):
        SpeedMapNode(robot=robot, overrides={"model_path": str(tmp_path / "absent.pt")})


def test_speed_map_from_the_class_posterior(robot, tmp_path):
    """input: probabilities builds each cell from the map's posterior (the exact mixture); labels builds it
    from the most likely class; the model's classes in another order than the map's are matched by name."""
    model_path = tmp_path / "model.pt"
    SpeedModel(["vegetation", "dirt"], seed=1).save(model_path)  # the other order than the map's
    maps = []
    node = SpeedMapNode(
        robot=robot, overrides={"model_path": str(model_path), "beta": 0.5, "alpha": 0.1, "input": "probabilities"}
    )
    fake = FakeMapping(robot=robot)
    fake.subscribe("speedmap/speed_map", lambda m, _: maps.append(m))
    with Spinning(node, fake):
        labels = half_dirt_labels()
        probs = np.zeros((2, *labels.shape), dtype=np.float32)
        probs[0] = np.where(labels == 0, 0.7, 0.2)  # dirt
        probs[1] = 1.0 - probs[0]
        probs[:, labels < 0] = 0.0
        assert wait_until(lambda: maps or fake.send(labels, TWO_CLASSES, 1, probs=probs), 10, 0.3)
        layers = np.stack(list(msg_to_grid(maps[-1])[0].values())[:10])
        builder = SpeedMapBuilder(SpeedModel.load(model_path), 0.1, 0.5)
        expected = builder.build_from_probs(probs[::-1], unknown_mask=labels < 0).risk_map  # model order
        np.testing.assert_allclose(layers, expected, atol=1e-5)
        by_label = builder.build_from_labels(np.where(labels >= 0, 1 - labels, -1)).risk_map
        assert not np.allclose(layers, by_label)  # a 0.7/0.3 posterior is not the label's map
        assert (layers[:, :3, :3] < 0).all()
