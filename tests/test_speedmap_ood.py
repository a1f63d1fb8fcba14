"""Out-of-distribution terrain: training support from the model file, classes matched by name, the
fallback in the map and the "ood" field — in the pure core and through the speed-map node over Zenoh."""

from __future__ import annotations

import numpy as np
import pytest

from stack.config import ConfigError
from stack.msgs.grid import msg_to_grid
from stack.msgs.layers import OOD_FIELD, parse_layer_fields, speed_layer_names
from stack.runtime.client import GraphClient
from stack.speedmap.mapbuilder import SpeedMapBuilder
from stack.speedmap.model import SpeedModel, TrainingSummary, layer_speeds
from stack.speedmap.node import SpeedMapNode
from stack.speedmap.ood import (
    OOD_CLASS,
    OOD_NONE,
    OOD_SUPPORT,
    fallback_layers,
    layer_support,
    low_support,
    map_classes,
)
from tests.conftest import Spinning, wait_until
from tests.fakes import FakeMapping

EDGES = [float(e) for e in np.linspace(0.0, 5.0, 11)]
# dirt: well supported everywhere but the top commanded-speed bin; vegetation: thin above 3.5 m/s
COUNTS = [[480, 218, 400, 177, 242, 110, 239, 56, 75, 0], [565, 1232, 280, 933, 468, 420, 526, 5, 3, 2]]


def _model(seed: int = 1, counts: list[list[int]] = COUNTS) -> SpeedModel:
    training = TrainingSummary(
        class_counts=[sum(c) for c in counts], commanded_speed_edges=EDGES, class_speed_counts=counts, num_train=8000
    )
    return SpeedModel(["dirt", "vegetation"], seed=seed, training=training)


def test_layer_support_from_the_training_summary():
    training = _model().training
    np.testing.assert_allclose(layer_support(training, 2, 10, 5.0), np.array(COUNTS, float).T)
    # five layers of 1 m/s each cover two training bins each; twenty layers split every bin in halves
    np.testing.assert_allclose(layer_support(training, 2, 5, 5.0)[:, 0], [698, 577, 352, 295, 75])
    np.testing.assert_allclose(layer_support(training, 2, 20, 5.0)[:2, 1], [282.5, 282.5])
    low = low_support(training, 2, 10, 5.0, min_samples=30)
    assert low[:, 0].tolist() == [False] * 9 + [True]  # dirt: only 4.5-5 m/s unsupported
    assert low[:, 1].tolist() == [False] * 7 + [True] * 3  # vegetation: above 3.5 m/s
    assert low_support(training, 2, 10, 5.0, min_samples=0) is None
    assert low_support(TrainingSummary(), 2, 10, 5.0, min_samples=30) is None  # untrained: no check


def test_classes_are_matched_by_name():
    model = ["dirt", "vegetation"]
    assert map_classes(["dirt", "vegetation", "mud"], model, 3).lut.tolist() == [0, 1, 3]
    assert map_classes(["vegetation", "dirt"], model, 3).lut.tolist() == [1, 0]  # order does not matter
    assert map_classes(["dirt"], model, 3).lut.tolist() == [0]  # absent: fine
    mapping = map_classes(["dirt", "vegetation", "mud"], model, 3)
    assert mapping.ood_names == ("mud",) and mapping.aliased == ()
    off = map_classes(["dirt", "vegetation", "mud"], model, 3, enabled=False, unseen_as="vegetation")
    assert off.lut.tolist() == [0, 1, 1] and off.aliased == ("mud",) and off.ood_names == ()
    assert map_classes(["mud"], model, 3, enabled=False).lut.tolist() == [0]  # default: first class
    assert map_classes(["dirt", "vegetation"], model, 3, never_seen=["vegetation"]).lut.tolist() == [0, 3]
    with pytest.raises(ValueError, match="unseen_as.*gravel"):
        map_classes(["mud"], model, 3, unseen_as="gravel")


def test_unseen_class_is_marked_ood_and_gets_the_fallback_speed_and_a_supported_class_does_not():
    model = _model()
    plain = SpeedMapBuilder(model, 0.1, 0.5)
    builder = SpeedMapBuilder(model, 0.1, 0.5)
    low = low_support(model.training, 2, 10, 5.0, min_samples=30)
    speeds = layer_speeds(10, 5.0)
    builder.set_ood(low, fallback_layers(0.5, builder.unknown_value, speeds))
    labels = np.array([[0, 1, 2, -1]] * 3, np.int8)  # dirt, vegetation, mud, unknown
    lut = map_classes(["dirt", "vegetation", "mud"], model.class_names, builder.ood_column).lut
    result = builder.build_from_labels(labels, class_lut=lut)
    reference = plain.build_from_labels(np.array([[0, 1, -1, -1]] * 3, np.int8)).risk_map
    # mud: every layer at the fallback speed, capped at the layer's commanded speed; marked OOD
    np.testing.assert_allclose(result.risk_map[:, :, 2], np.minimum(0.5, speeds)[:, None].repeat(3, 1))
    assert (result.ood[:, 2] == OOD_CLASS).all()
    # dirt: the model's values wherever it has support; only its unsupported top layer falls back
    np.testing.assert_allclose(result.risk_map[:9, :, 0], reference[:9, :, 0])
    assert result.risk_map[9, 0, 0] == pytest.approx(0.5)
    assert (result.ood[:, 0] == OOD_SUPPORT).all()
    # vegetation below 3.5 m/s commanded: the model's values; unknown cells stay unknown, not OOD
    np.testing.assert_allclose(result.risk_map[:7, :, 1], reference[:7, :, 1])
    np.testing.assert_allclose(result.risk_map[7:, :, 1], 0.5)
    assert (result.risk_map[:, :, 3] == builder.unknown_value).all() and (result.ood[:, 3] == OOD_NONE).all()
    assert result.unknown[:, 3].all() and not result.unknown[:, 2].any()
    # default fallback = the unknown-cell policy (negative: 0 m/s to the planner)
    builder.set_ood(low, None)
    assert (builder.build_from_labels(labels, class_lut=lut).risk_map[:, :, 2] == builder.unknown_value).all()


def test_a_well_supported_model_and_map_are_unchanged_by_ood_handling():
    model = _model(counts=[[100] * 10, [50] * 10])
    labels = np.array([[0, 1, 1, 0, -1]] * 4, np.int8)
    plain = SpeedMapBuilder(model, 0.1, 0.6).build_from_labels(labels)
    builder = SpeedMapBuilder(model, 0.1, 0.6)
    builder.set_ood(low_support(model.training, 2, 10, 5.0, min_samples=50), None)  # all pairs have enough
    lut = map_classes(["dirt", "vegetation"], model.class_names, builder.ood_column).lut
    result = builder.build_from_labels(labels, class_lut=lut)
    np.testing.assert_array_equal(result.risk_map, plain.risk_map)
    assert (result.ood == OOD_NONE).all()


def test_speed_map_layers_ignore_annotation_fields():
    names = ["speed@0.00-2.50", "speed@2.50-5.00", OOD_FIELD]
    assert parse_layer_fields(names) == 5.0 and speed_layer_names(names) == names[:2]
    with pytest.raises(ValueError, match="no speed-map layers"):
        parse_layer_fields([OOD_FIELD])


# ----- through the node, over real Zenoh ------------------------------------------------------------
def test_node_maps_classes_by_name_and_marks_ood_cells(robot, tmp_path):
    model_path = tmp_path / "model.pt"
    model = _model()
    model.save(model_path)
    maps: list = []
    node = SpeedMapNode(
        robot=robot,
        overrides={"model_path": str(model_path), "beta": 0.5, "ood.min_samples": 30, "ood.fallback_speed": 0.4},
    )
    fake = FakeMapping(robot=robot)
    fake.subscribe("speedmap/speed_map", lambda m, _: maps.append(m))
    with Spinning(node, fake):
        labels = np.zeros((6, 8), np.int8)
        labels[:, 3:5] = 1
        labels[:, 5:] = 2
        labels[0, 0] = -1
        reference = (
            SpeedMapBuilder(SpeedModel.load(model_path), 0.1, 0.5)
            .build_from_labels(np.where(labels == 2, -1, labels).astype(np.int8))
            .risk_map
        )
        # once dropped (classes differ), now mapped; re-sent until the new peers' routes carry it
        assert wait_until(lambda: maps or fake.send(labels, ["dirt", "vegetation", "mud"], 1), 10, 0.3)
        fields, _, _ = msg_to_grid(maps[-1])
        assert list(fields)[-1] == OOD_FIELD and parse_layer_fields(list(fields)) == 5.0
        layers = np.stack([fields[n] for n in speed_layer_names(list(fields))])
        ood = fields[OOD_FIELD]
        assert (ood[:, 5:] == OOD_CLASS).all() and (ood[:, :3][labels[:, :3] == 0] == OOD_SUPPORT).all()
        np.testing.assert_allclose(
            layers[:, :, 5:], np.minimum(0.4, layer_speeds(10, 5.0))[:, None, None] * np.ones((1, 6, 3))
        )
        np.testing.assert_allclose(layers[:9, 1:, :3], reference[:9, 1:, :3], atol=1e-6)  # dirt, supported layers
        assert ood[0, 0] == OOD_NONE and (layers[:, 0, 0] < 0).all()  # unknown stays unknown
        # the same map with the classes in another order gives the same speeds
        fake.send(
            np.select([labels == 0, labels == 1, labels == 2], [2, 0, 1], -1).astype(np.int8),
            ["vegetation", "mud", "dirt"],
            2,
        )
        assert wait_until(lambda: maps[-1].timestamp.ToNanoseconds() == 2, 5)
        reordered, _, _ = msg_to_grid(maps[-1])
        np.testing.assert_array_equal(reordered[OOD_FIELD], ood)
        # OOD handling off: mud reads as dirt (what a closed-set pipeline does), no "ood" field
        with GraphClient(robot) as c:
            assert c.param_set("speedmap", "ood.enabled", False)["ok"]
            bad = c.param_set("speedmap", "ood.unseen_as", "gravel")
            assert not bad["ok"] and "gravel" in bad["error"]
        fake.send(labels, ["dirt", "vegetation", "mud"], 3)
        assert wait_until(lambda: maps[-1].timestamp.ToNanoseconds() == 3, 5)
        off, _, _ = msg_to_grid(maps[-1])
        assert OOD_FIELD not in off
        off_layers = np.stack([off[n] for n in speed_layer_names(list(off))])
        np.testing.assert_allclose(off_layers[:, :, 5:], off_layers[:, :, 1:2].repeat(3, 2), atol=1e-6)
        assert node.p.ood.unseen_as == ""


def test_bad_unseen_as_fails_at_start_with_the_field(robot, tmp_path):
    model_path = tmp_path / "model.pt"
    _model().save(model_path)
    with pytest.raises(ConfigError, match="unseen_as"):
        SpeedMapNode(robot=robot, overrides={"model_path": str(model_path), "ood.unseen_as": "gravel"})
