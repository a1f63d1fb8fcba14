"""The topic catalog: one table, topic → message type → publishing module.

Key expressions are `bw/<robot>/<module>/<topic>`. Module topics are published under the module's
role name (so a swapped-in replacement, e.g. the MCAP player in place of the simulator, publishes
the same keys); per-node topics (status, log, parameter events, lockstep acks) sit under the node's
own id. Nodes, the recorder and the CLI all read this table.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

Queue = Literal["newest", "fifo"]


@dataclass(frozen=True)
class TopicSpec:
    module: str  # publishing module role, or "*" for per-node topics
    name: str  # topic name under the module
    type: str  # full protobuf type name
    queue: Queue = "fifo"  # subscriber queue policy: newest-wins for state, FIFO for streams
    depth: int = 64  # subscriber queue bound
    actuator: bool = False  # drives the robot: never replayed unless asked
    doc: str = ""
    command_input: bool = False  # a module needs it to act (the goal): a counterfactual replays it with the inputs

    @property
    def path(self) -> str:
        return f"{self.module}/{self.name}"


_T = TopicSpec
CATALOG: dict[str, TopicSpec] = {
    s.path: s
    for s in [
        # simulator (or the MCAP player in its place)
        _T("sim", "clock", "bushwhack.Clock", "fifo", 256, doc="sim time tick, after the tick's sensors"),
        _T("sim", "ground_truth", "foxglove.PoseInFrame", "newest", 4, doc="true pose, world frame"),
        _T("sim", "odom", "foxglove.PoseInFrame", "newest", 4, doc="wheel+gyro odometry, odom frame"),
        _T("sim", "speed", "bushwhack.SpeedSample", "fifo", 256, doc="commanded vs realized speed, terrain"),
        _T("sim", "lidar", "foxglove.PointCloud", "newest", 2, doc="semantic lidar hits (x,y,z,label)"),
        _T("sim", "patch", "foxglove.PointCloud", "newest", 2, doc="ground-truth class cells around the robot"),
        _T(
            "sim",
            "segmentation",
            "foxglove.PointCloud",
            "fifo",
            8,
            doc="segmented points: x,y,z,label,p_<class> (camera and lidar views, errors and occlusion)",
        ),
        _T("sim", "truth_map", "foxglove.Grid", "newest", 1, doc="ground-truth semantic grid of the world"),
        _T("sim", "tf", "foxglove.FrameTransforms", "newest", 4, doc="world → odom → base_link"),
        _T("sim", "scene", "foxglove.SceneUpdate", "newest", 1, doc="bushes (rigid marked in truth view)"),
        _T("sim", "imu", "bushwhack.Imu", "fifo", 256, doc="base_link specific force + angular rate, 100 Hz"),
        _T("sim", "wheels", "bushwhack.WheelSpeeds", "fifo", 256, doc="measured wheel speeds (encoders)"),
        _T("sim", "gnss", "foxglove.LocationFix", "fifo", 64, doc="absolute position fixes (sim.gnss; off by default)"),
        _T("sim", "left_world", "bushwhack.WorldExit", "fifo", 8, doc="the vehicle left the world or fell"),
        # state estimation
        _T("estimation", "pose", "foxglove.PoseInFrame", "newest", 4, doc="wheel odometry + IMU fused pose, odom"),
        _T("estimation", "state", "bushwhack.EstimatorState", "fifo", 256, doc="velocity, slip, stall (speed samples)"),
        _T("estimation", "pose_covariance", "bushwhack.PoseCovariance", "newest", 4, doc="pose covariance, fixes"),
        # mapping
        _T("mapping", "semantic_map", "foxglove.Grid", "newest", 1, doc="label + p_<class> fields, odom"),
        _T("mapping", "semantic_info", "bushwhack.SemanticMapInfo", "newest", 1),
        _T("mapping", "map_quality", "bushwhack.MapQuality", "newest", 1, doc="diagnostic: the map against the truth"),
        # speed map
        _T("speedmap", "speed_map", "foxglove.Grid", "newest", 1, doc="K risk-adjusted speed layers"),
        _T("speedmap", "speed_distribution", "bushwhack.SpeedDistributionMap", "newest", 1),
        _T("speedmap", "risk", "bushwhack.RiskParams", "newest", 1),
        # control
        _T("control", "wheel_cmd", "bushwhack.WheelCommand", "newest", 1, actuator=True),
        _T("control", "trajectory", "foxglove.SceneUpdate", "newest", 1, doc="MPPI optimal trajectory"),
        _T("control", "rollouts", "foxglove.SceneUpdate", "newest", 1, doc="a sample of MPPI rollouts"),
        _T("control", "state", "bushwhack.ControllerStatus", "newest", 4, doc="driving/stopped and why"),
        # mission
        _T("mission", "goal", "bushwhack.Goal", "newest", 4, command_input=True),
        _T("mission", "nav_status", "bushwhack.NavStatus", "fifo", 64),
    ]
}

# Published by every node under its own id: bw/<robot>/<node>/<topic>.
NODE_TOPICS: dict[str, TopicSpec] = {
    s.name: s
    for s in [
        _T("*", "status", "bushwhack.NodeStatus", "newest", 8),
        _T("*", "log", "foxglove.Log", "fifo", 256),
        _T("*", "param_event", "bushwhack.ParamEvent", "fifo", 64),
        _T("*", "node_event", "bushwhack.NodeEvent", "fifo", 256, doc="lifecycle; the launcher's: starts, swaps"),
        _T("*", "ack", "bushwhack.TickAck", "fifo", 1024),
    ]
}

# A module topic must not shadow a per-node topic (a node's id is often its module's name).
assert not {s.name for s in CATALOG.values()} & set(NODE_TOPICS), "catalog topic shadows a per-node topic"

PREFIX = "bw"


def key_expr(robot: str, module: str, topic: str) -> str:
    """bw/<robot>/<module>/<topic>"""
    return f"{PREFIX}/{robot}/{module}/{topic}"


def command_inputs() -> list[str]:
    """Topic paths a module needs besides its sensor inputs before it acts (the mission's goal)."""
    return [path for path, spec in CATALOG.items() if spec.command_input]


def lookup_topic(path: str) -> TopicSpec:
    """'sim/clock' → its spec; per-node topics ('<node>/status') resolve through NODE_TOPICS."""
    spec = CATALOG.get(path)
    if spec is not None:
        return spec
    module, _, name = path.rpartition("/")
    if module and name in NODE_TOPICS:
        node_spec = NODE_TOPICS[name]
        return TopicSpec(
            module, name, node_spec.type, node_spec.queue, node_spec.depth, node_spec.actuator, node_spec.doc
        )
    raise KeyError(f"topic '{path}' is not in the catalog (stack/msgs/catalog.py)")


def split_key(key: str) -> tuple[str, str] | None:
    """'bw/warthog/sim/clock' → ('warthog', 'sim/clock'); None if not a Bushwhack key."""
    parts = key.split("/")
    if len(parts) < 4 or parts[0] != PREFIX or parts[2].startswith("@"):
        return None
    return parts[1], "/".join(parts[2:])
