"""Messages that decode but are not sane: bounds (pure) and what the module nodes do with them."""

from __future__ import annotations

import math

import numpy as np
import pytest

from stack.control.mission_node import MissionNode
from stack.control.node import ControllerNode
from stack.mapping.node import MappingNode
from stack.msgs import bushwhack_pb2 as bw
from stack.msgs.checks import InsaneMessage, check_speed_layers, stamp_ns
from stack.msgs.geometry import pose_msg
from stack.msgs.grid import grid_to_msg, msg_to_grid
from stack.msgs.layers import layer_field_names
from stack.runtime.client import GraphClient
from stack.runtime.node import Node
from stack.speedmap.model import SpeedModel
from stack.speedmap.node import SpeedMapNode
from tests.conftest import Spinning, wait_until


def _speed_map(value: float = 2.0, resolution: float = 0.4, origin=(-20.0, -20.0)):
    names = layer_field_names(10, 5.0)
    return grid_to_msg({n: np.full((20, 20), value, np.float32) for n in names}, origin, resolution, "odom", 0)


def _huge_label_grid():
    """column_count 10^9 and no data: decodes, and the layout adds up (0 rows of 10^9 one-byte cells)."""
    msg = grid_to_msg({"label": np.zeros((2, 2), np.int8)}, (0.0, 0.0), 0.4, "odom", 0)
    msg.column_count, msg.row_stride, msg.data = 10**9, 10**9, b""
    return msg


def test_grid_bounds_refuse_huge_empty_and_degenerate_grids():
    msg = _huge_label_grid()
    with pytest.raises(InsaneMessage, match="grid of 0×1000000000 cells"):
        msg_to_grid(msg)
    for resolution, text in ((math.inf, "cell_size = inf"), (1e-300, "cell_size = 1e-300")):
        with pytest.raises(InsaneMessage, match=text):
            msg_to_grid(_speed_map(resolution=resolution))
    with pytest.raises(ValueError, match="square and positive"):
        msg_to_grid(_speed_map(resolution=math.nan))
    with pytest.raises(InsaneMessage, match="grid origin x = nan"):
        msg_to_grid(_speed_map(origin=(math.nan, 0.0)))
    fields, origin, resolution = msg_to_grid(_speed_map())
    assert len(fields) == 10 and origin == (-20.0, -20.0) and resolution == pytest.approx(0.4)


def test_speed_layers_and_stamps():
    ok = np.full((2, 3, 3), 1.0, np.float32)
    ok[0, 0, 0] = -1.0  # unknown
    check_speed_layers(ok, 5.0)
    for bad, text in ((math.nan, "non-finite"), (math.inf, "non-finite"), (1e30, "exceeds")):
        layers = ok.copy()
        layers[1, 2, 2] = bad
        with pytest.raises(InsaneMessage, match=text):
            check_speed_layers(layers, 5.0)
    msg = bw.Clock()  # any message with a Timestamp: use a PoseInFrame's
    pose = pose_msg(0.0, 0.0, 0.0, "odom", 0)
    pose.timestamp.seconds = 1 << 40
    with pytest.raises(InsaneMessage, match="out of range"):
        stamp_ns(pose.timestamp)
    pose.timestamp.seconds = 12
    assert stamp_ns(pose.timestamp) == 12 * 10**9 and msg is not None


def test_module_nodes_count_insane_input_and_keep_working(robot, tmp_path):
    """Mapping, speed map, controller and mission reject insane inputs (counted per topic, one warning per
    period, no traceback) and go on with the good ones; a NaN goal request is refused on nav_status."""
    logs: list[str] = []
    statuses: list[bw.NavStatus] = []
    model_path = tmp_path / "model.pt"
    SpeedModel(["dirt", "vegetation"], seed=1).save(model_path)
    mapping = MappingNode(robot=robot + "m")  # a namespace of its own: its maps must not feed the speed map
    speedmap = SpeedMapNode(robot=robot, overrides={"model_path": str(model_path)})
    control = ControllerNode(robot=robot, overrides={"mppi.num_rollouts": 50, "mppi.horizon_steps": 10})
    mission = MissionNode(robot=robot, overrides={"goals": []})  # publishes "no goal" (frame none) meanwhile
    forger = Node("forger", robot=robot)
    forger.subscribe("*/log", lambda m, _: logs.append(m.message), queue="fifo", depth=10000)
    forger.subscribe("mission/nav_status", lambda m, _: statuses.append(m), queue="fifo", depth=10000)
    mapping_forger = Node("forger", robot=robot + "m")
    odom, truth = forger.publisher("sim/odom"), forger.publisher("sim/ground_truth")
    mapping_odom = mapping_forger.publisher("sim/odom")
    speed, semantic, goal = (
        forger.publisher("speedmap/speed_map"),
        forger.publisher("mapping/semantic_map"),
        forger.publisher("mission/goal"),
    )
    nodes = (mapping, speedmap, control, mission, forger, mapping_forger)
    with Spinning(*nodes):
        with GraphClient(robot) as c:
            assert wait_until(lambda: {"speedmap", "control", "mission"} <= set(c.alive(0.3)), 15)
        with GraphClient(robot + "m") as c:
            assert wait_until(lambda: "mapping" in c.alive(0.3), 15)
        future = pose_msg(1.0, 2.0, 0.0, "odom", 0)
        future.timestamp.seconds = 1 << 40
        for _ in range(20):
            odom.publish(future)
            mapping_odom.publish(future)
            truth.publish(pose_msg(math.nan, 0.0, 0.0, "world", 0))
            speed.publish(_speed_map(value=math.nan))
            speed.publish(_speed_map(value=1e30))
            speed.publish(_speed_map(resolution=math.inf))
            semantic.publish(_huge_label_grid())
            goal.publish(bw.Goal(frame_id="world", x=math.nan, y=1.0))
            goal.publish(bw.Goal(frame_id="world", x=1e30, y=1.0))
        with GraphClient(robot) as c:
            reply = c.call("mission", "goal", {"goals": [[float("nan"), 1.0]]}, 5.0)
        assert not reply["ok"] and "finite" in reply["error"]

        expected = [
            (control, "speedmap/speed_map", 60),
            (control, "sim/odom", 20),
            (mapping, "sim/odom", 20),
            (speedmap, "mapping/semantic_map", 20),
            (mission, "sim/ground_truth", 20),
        ]

        def all_rejected() -> bool:  # newest-wins queues may drop some unhandled (and the first ones may be lost
            # in transit while routes form, more of them on a loaded machine): none may get through
            return all(
                1 <= (st := node.stats()[topic])["received"] <= n
                and st["handled"] == 0
                and st["rejected"] >= 1
                and st["rejected"] + st["dropped"] == st["received"]
                for node, topic, n in expected
            )

        assert wait_until(all_rejected, 15), "; ".join(f"{n.name} {t} {n.stats()[t]}" for n, t, _ in expected)
        assert control.stats()["mission/goal"]["rejected"] >= 1  # the mission's own "no goal" ones are handled
        assert control.map_stamp is None and control.pose is None and control.controller.goal is None
        assert wait_until(lambda: any("goal refused" in s.message and "finite" in s.message for s in statuses), 5)
        # then good input is used as before
        odom.publish(pose_msg(1.0, 2.0, 0.0, "odom", control.now_ns()))
        speed.publish(_speed_map())
        with GraphClient(robot) as c:
            assert c.call("mission", "goal", {"goals": [[5.0, 1.0]]}, 5.0)["ok"]
        assert wait_until(
            lambda: (
                control.pose is not None and control.map_stamp is not None and control.controller.goal == (5.0, 1.0)
            ),
            10,
        )
    rejection_lines = [m for m in logs if "rejected message on" in m]
    assert rejection_lines and len(rejection_lines) <= 12  # one per topic per node per period, not one per message
    # newest-wins queues may drop some of them: whichever was handled first is the one logged
    assert any(
        ("speed map has 400" in m or "exceeds the layers' s_max" in m or "cell_size = inf" in m)
        for m in rejection_lines
    )
    assert not any("Traceback" in m for m in logs)
