"""Sense what a robot senses: in the navigation stack only the simulator and the mission read ground truth."""

from __future__ import annotations

import importlib
import inspect

from stack.launcher.spec import load_launch
from stack.runtime.node import Node
from stack.speedmap.model import SpeedModel

# what only the simulator knows: the true pose, the true speed and terrain, the true map, the world
# transform built from the true pose, and which bushes are rigid
GROUND_TRUTH = {"sim/ground_truth", "sim/speed", "sim/truth_map", "sim/tf", "sim/scene"}
JUDGES = {"sim", "mission"}  # the simulator itself, and the mission that judges success on the true pose
RECORDERS = {"recorder"}  # records every topic for analysis; drives nothing
# the mapping reads the truth for one diagnostic, mapping/map_quality (tests/test_mapping_node.py shows its
# map does not change with the truth); what is measured against the truth is ground truth too
DIAGNOSTIC_READERS = {"mapping": {"sim/truth_map", "sim/ground_truth"}}
DIAGNOSTICS = {"mapping/map_quality"}


def node_class(module_name: str) -> type[Node]:
    module = importlib.import_module(module_name)
    found = [
        c
        for _, c in inspect.getmembers(module, inspect.isclass)
        if issubclass(c, Node) and c is not Node and c.__module__ == module_name
    ]
    assert len(found) == 1, (module_name, found)
    return found[0]


def test_only_the_simulator_and_the_mission_subscribe_to_ground_truth(robot, tmp_path):
    model = SpeedModel(["dirt", "vegetation"], seed=0).save(tmp_path / "model.pt")
    spec = load_launch("nav.yaml")
    subscriptions: dict[str, set[str]] = {}
    for module in spec.modules:
        if module.id in RECORDERS:
            continue
        overrides = dict(module.set)
        if module.id == "speedmap":
            overrides["model_path"] = str(model)
        if module.id == "mapping":
            overrides["node.diagnostics"] = True  # as the benchmark runs it (stack/experiments/perception.py)
        node = node_class(module.module)(
            name=module.id, robot=robot, params_file=module.params, overrides=overrides, lockstep=False
        )
        try:
            subscriptions[module.id] = set(node.stats())
        finally:
            node.close()
    assert set(subscriptions) == {m.id for m in spec.modules} - RECORDERS
    assert {"estimation", "mapping", "speedmap", "control"} <= set(subscriptions)
    readers = {
        name
        for name, topics in subscriptions.items()
        if (topics & (GROUND_TRUTH | DIAGNOSTICS)) - DIAGNOSTIC_READERS.get(name, set())
    }
    assert readers <= JUDGES, {name: sorted(subscriptions[name] & GROUND_TRUTH) for name in readers - JUDGES}
    assert subscriptions["mapping"] & GROUND_TRUTH == DIAGNOSTIC_READERS["mapping"]  # (diagnostics are on)
    planners = {"estimation", "mapping", "speedmap", "control"}
    assert not any(subscriptions[name] & DIAGNOSTICS for name in planners), "a planning module reads map_quality"
    assert "mapping/map_quality" in subscriptions["mission"]  # the judge averages it into the trial record
    assert "sim/ground_truth" in subscriptions["mission"]  # (the test does look at subscriptions)
    assert {"sim/imu", "sim/wheels"} <= subscriptions["estimation"]
    assert "estimation/pose" in subscriptions["control"] and "estimation/pose" in subscriptions["mapping"]
    assert "estimation/state" in subscriptions["speedmap"]
