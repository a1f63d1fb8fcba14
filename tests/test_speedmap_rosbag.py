"""Training from ROS bags: ROS 1 and ROS 2 bags written with rosbags' own writers (not Bushwhack code) from a
scripted drive, read back through the topic-mapping file, aligned, filtered and trained on."""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from stack.speedmap.cli import add_train_parser
from stack.speedmap.config import ModelConfig, TrainConfig
from stack.speedmap.dataset import DatasetError, SpeedDataset
from stack.speedmap.model import SpeedModel
from stack.speedmap.rosbag_dataset import forward_speed_from_poses, load_ros_dataset, load_topics_config
from stack.speedmap.train import train_model

T0_NS = 1_700_000_000 * 1_000_000_000
ODOM_DT_NS = 20_000_000  # 50 Hz odometry
SEGMENT_S = 9.0
# (commanded m/s, class): every segment changes the command, so its first second is a transient
SEGMENTS = [(1.0, 0), (2.0, 1), (3.0, 0), (4.0, 1), (2.0, 0), (1.0, 1), (4.0, 0), (3.0, 1)]
CLASSES = ["dirt", "vegetation"]
VEG_Y = 10.0  # dirt segments drive along y = 0, vegetation along y = 10 (for the maps)


@dataclass
class Drive:
    t_ns: np.ndarray  # [N] odometry stamps
    cmd: np.ndarray  # [N] commanded speed in effect
    realized: np.ndarray  # [N]
    cls: np.ndarray  # [N] class index
    x: np.ndarray
    y: np.ndarray


def scripted_drive(seed: int = 0) -> Drive:
    """Dirt: 0.95 × the command. Vegetation: 0.7 × the command, but stalled (0 m/s) for the last 0.5 s of
    every 2 s, i.e. a quarter of the time after the transient second."""
    rng = np.random.default_rng(seed)
    per = int(SEGMENT_S * 1e9) // ODOM_DT_NS
    cmd = np.repeat([s for s, _ in SEGMENTS], per)
    cls = np.repeat([c for _, c in SEGMENTS], per)
    tau = np.tile(np.arange(per) * ODOM_DT_NS * 1e-9, len(SEGMENTS))
    stalled = (cls == 1) & (np.mod(tau, 2.0) >= 1.5)
    realized = np.where(cls == 0, 0.95 * cmd, np.where(stalled, 0.0, 0.7 * cmd)) + rng.normal(0, 0.02, cmd.shape)
    realized = np.where(stalled, np.abs(realized), realized)
    t = T0_NS + np.arange(cmd.shape[0], dtype=np.int64) * ODOM_DT_NS
    x = np.concatenate([[0.0], np.cumsum(realized[:-1] * ODOM_DT_NS * 1e-9)])
    return Drive(t, cmd, realized, cls, x, np.where(cls == 1, VEG_Y, 0.0))


# ----- rosbags writers (the tests' only way of making bags) ---------------------------------------
def _header(store, ns: int, frame: str):
    T = store.types
    sec, nsec = divmod(int(ns), 1_000_000_000)
    kwargs = {"stamp": T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), "frame_id": frame}
    if "seq" in dict(store.fielddefs["std_msgs/msg/Header"][1]):
        kwargs["seq"] = 0
    return T["std_msgs/msg/Header"](**kwargs)


def _vec(store, x=0.0, y=0.0, z=0.0):
    return store.types["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)


def _twist(store, v: float):
    return store.types["geometry_msgs/msg/Twist"](linear=_vec(store, v), angular=_vec(store))


def _pose(store, x: float, y: float):
    T = store.types
    return T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
        orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
    )


def _odometry(store, ns: int, x: float, y: float, v: float):
    T = store.types
    return T["nav_msgs/msg/Odometry"](
        header=_header(store, ns, "odom"),
        child_frame_id="base_link",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=_pose(store, x, y), covariance=np.zeros(36)),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=_twist(store, v), covariance=np.zeros(36)),
    )


def _occupancy_grid(store, ns: int):
    """Class map in the odom frame: dirt below y = 5 m, vegetation above (0.5 m cells), unknown right of x = 200."""
    T = store.types
    res, width, height = 0.5, 400, 40  # x ∈ [−10, 190), y ∈ [−5, 15)
    rows = (np.arange(height) + 0.5) * res - 5.0
    data = np.where(rows[:, None] < 5.0, 0, 1).astype(np.int8).repeat(width, axis=1)
    info = T["nav_msgs/msg/MapMetaData"](
        map_load_time=_header(store, ns, "").stamp,
        resolution=res,
        width=width,
        height=height,
        origin=_pose(store, -10.0, -5.0),
    )
    return T["nav_msgs/msg/OccupancyGrid"](header=_header(store, ns, "odom"), info=info, data=data.reshape(-1))


def _topics() -> dict[str, str]:
    return {"cmd": "geometry_msgs/msg/Twist", "odom": "nav_msgs/msg/Odometry", "cls": "std_msgs/msg/UInt8"}


def write_ros1_bag(path: Path, drive: Drive, garbage: bool = False) -> None:
    """ROS 1: /cmd_vel Twist at 10 Hz (no header: bag time), /odom Odometry and /terrain UInt8 at 50 Hz."""
    store = get_typestore(Stores.ROS1_NOETIC)
    with Writer1(path) as w:
        cmd = w.add_connection("/cmd_vel", "geometry_msgs/msg/Twist", typestore=store)
        odom = w.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=store)
        cls = w.add_connection("/terrain", "std_msgs/msg/UInt8", typestore=store)
        for i, ns in enumerate(drive.t_ns):
            if i % 10 == 0:
                twist = _twist(store, float(drive.cmd[i]))
                w.write(cmd, int(ns), store.serialize_ros1(twist, "geometry_msgs/msg/Twist"))
            w.write(
                cls,
                int(ns) + 1_000_000,
                store.serialize_ros1(store.types["std_msgs/msg/UInt8"](data=int(drive.cls[i])), "std_msgs/msg/UInt8"),
            )
            w.write(
                odom,
                int(ns) + 3_000_000,
                store.serialize_ros1(
                    _odometry(store, int(ns), float(drive.x[i]), float(drive.y[i]), float(drive.realized[i])),
                    "nav_msgs/msg/Odometry",
                ),
            )
            if garbage and i == 100:
                w.write(odom, int(ns) + 4_000_000, b"\x01\x02")


def write_ros2_bag(path: Path, drive: Drive, with_map: bool = False, zstd_chunks: bool = False) -> None:
    """ROS 2 (MCAP storage, CDR): /cmd_vel TwistStamped at 20 Hz, /odometry/filtered Odometry at 50 Hz,
    /terrain/class String at 50 Hz; with_map: a /semantic_map OccupancyGrid every 5 s."""
    store = get_typestore(Stores.ROS2_HUMBLE)
    T = store.types
    bag = Writer2(path, version=9, storage_plugin=StoragePlugin.MCAP)
    if zstd_chunks:
        bag.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    with bag as w:
        cmd = w.add_connection("/cmd_vel", "geometry_msgs/msg/TwistStamped", typestore=store)
        odom = w.add_connection("/odometry/filtered", "nav_msgs/msg/Odometry", typestore=store)
        cls = w.add_connection("/terrain/class", "std_msgs/msg/String", typestore=store)
        grid = w.add_connection("/semantic_map", "nav_msgs/msg/OccupancyGrid", typestore=store) if with_map else None
        for i, ns in enumerate(drive.t_ns):
            ns = int(ns)
            if i % 250 == 0 and grid is not None:
                w.write(grid, ns, store.serialize_cdr(_occupancy_grid(store, ns), "nav_msgs/msg/OccupancyGrid"))
            w.write(
                cls,
                ns + 1_000_000,
                store.serialize_cdr(T["std_msgs/msg/String"](data=CLASSES[drive.cls[i]]), "std_msgs/msg/String"),
            )
            if i % 5 == 0:
                stamped = T["geometry_msgs/msg/TwistStamped"](
                    header=_header(store, ns, "base_link"), twist=_twist(store, float(drive.cmd[i]))
                )
                w.write(cmd, ns + 2_000_000, store.serialize_cdr(stamped, "geometry_msgs/msg/TwistStamped"))
            w.write(
                odom,
                ns + 3_000_000,
                store.serialize_cdr(
                    _odometry(store, ns, float(drive.x[i]), float(drive.y[i]), float(drive.realized[i])),
                    "nav_msgs/msg/Odometry",
                ),
            )


def topics_file(tmp_path: Path, name: str, mapping: dict) -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(mapping))
    return path


ROS1_TOPICS = {
    "command": {"topic": "/cmd_vel"},
    "realized": {"topic": "/odom"},
    "terrain": {"source": "topic", "topic": "/terrain"},
    "classes": CLASSES,
}
ROS2_TOPICS = {
    "command": {"topic": "/cmd_vel", "type": "geometry_msgs/TwistStamped"},
    "realized": {"topic": "/odometry/filtered", "type": "nav_msgs/msg/Odometry"},
    "terrain": {"source": "topic", "topic": "/terrain/class"},
    "classes": CLASSES,
}


def expected_kept(drive: Drive) -> np.ndarray:
    """Samples the dataset rules keep: all but the first second of each segment (command step)."""
    per = drive.t_ns.shape[0] // len(SEGMENTS)
    tau = np.tile(np.arange(per), len(SEGMENTS)) * ODOM_DT_NS * 1e-9
    return tau >= 1.0 - 1e-9


def pmf_at(model: SpeedModel, cls: str, cmd: float) -> np.ndarray:
    one_hot = np.eye(len(model.class_names), dtype=np.float32)[[model.class_names.index(cls)]]
    return model.pmf(one_hot, np.asarray([cmd], np.float32))[0]


# ----- tests ----------------------------------------------------------------------------------------
@pytest.fixture(autouse=True)
def one_torch_thread() -> Iterator[None]:
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def drive() -> Drive:
    return scripted_drive()


@pytest.fixture(scope="module")
def bags(tmp_path_factory: pytest.TempPathFactory, drive: Drive) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("bags")
    write_ros1_bag(root / "drive.bag", drive)
    write_ros2_bag(root / "drive_ros2", drive, with_map=True)
    return {"ros1": root / "drive.bag", "ros2": root / "drive_ros2"}


@pytest.mark.parametrize("kind", ["ros1", "ros2"])
def test_tuples_from_ros1_and_ros2_bags_follow_the_script(
    kind: str, bags: dict[str, Path], drive: Drive, tmp_path: Path
) -> None:
    topics = load_topics_config(topics_file(tmp_path, "t.yaml", ROS1_TOPICS if kind == "ros1" else ROS2_TOPICS))
    dataset, report = load_ros_dataset([bags[kind]], topics)
    keep = expected_kept(drive)
    assert dataset.class_names == ("dirt", "vegetation")
    assert report.samples == drive.t_ns.shape[0] and report.problems() == []
    assert len(dataset) == int(keep.sum())
    np.testing.assert_allclose(dataset.commanded_speed, drive.cmd[keep], atol=1e-6)
    np.testing.assert_allclose(dataset.realized_speed, np.maximum(drive.realized[keep], 0), atol=1e-6)
    np.testing.assert_array_equal(dataset.class_index, drive.cls[keep])
    assert dataset.stats.transients == int((~keep).sum()) and dataset.stats.kept == len(dataset)
    assert dataset.sources == [bags[kind].name]


def test_learned_pmfs_show_the_scripted_behaviour(bags: dict[str, Path], tmp_path: Path) -> None:
    """One model from both bags; vegetation stalls a quarter of the time → a quarter of its mass in the 0 m/s bin."""
    d1, _ = load_ros_dataset([bags["ros1"]], load_topics_config(topics_file(tmp_path, "t1.yaml", ROS1_TOPICS)))
    d2, _ = load_ros_dataset([bags["ros2"]], load_topics_config(topics_file(tmp_path, "t2.yaml", ROS2_TOPICS)))
    both = SpeedDataset(
        np.concatenate([d1.commanded_speed, d2.commanded_speed]),
        np.concatenate([d1.class_index, d2.class_index]),
        np.concatenate([d1.realized_speed, d2.realized_speed]),
        d1.class_names,
    )
    model = train_model(both, ModelConfig(), TrainConfig(epochs=5, seed=0))
    for cmd in (2.0, 3.0, 4.0):
        veg, dirt = pmf_at(model, "vegetation", cmd), pmf_at(model, "dirt", cmd)
        assert 0.15 < veg[0] < 0.35, (cmd, veg.round(3))
        assert veg[int(0.7 * cmd / 0.5)] > 0.5, (cmd, veg.round(3))  # moving: 0.7 × the command
        assert dirt[0] < 0.03 and int(np.argmax(dirt)) == int(0.95 * cmd / 0.5), (cmd, dirt.round(3))


def test_class_from_a_semantic_map_at_the_pose_matches_the_class_topic(
    bags: dict[str, Path], drive: Drive, tmp_path: Path
) -> None:
    mapping = {**ROS2_TOPICS, "terrain": {"source": "map", "topic": "/semantic_map"}}
    dataset, report = load_ros_dataset([bags["ros2"]], load_topics_config(topics_file(tmp_path, "m.yaml", mapping)))
    keep = expected_kept(drive)
    np.testing.assert_array_equal(dataset.class_index, drive.cls[keep])
    assert report.no_class == 0 and report.frame_mismatch == 0 and report.outside_map == 0


def test_class_from_a_raster_file_and_speed_from_poses(bags: dict[str, Path], drive: Drive, tmp_path: Path) -> None:
    from PIL import Image

    # map_server convention: the first image row is the top (largest y); 1 m cells from (−10, −5)
    rows = np.arange(20) + 0.5 - 5.0  # cell centres along y, bottom to top
    raster = np.where(rows < 5.0, 0, 1).astype(np.uint8)[:, None].repeat(250, axis=1)
    Image.fromarray(raster[::-1]).save(tmp_path / "classes.png")
    mapping = {
        **ROS1_TOPICS,
        "realized": {"topic": "/odom", "from_poses": True},
        "terrain": {
            "source": "raster",
            "file": "classes.png",
            "resolution": 1.0,
            "origin": [-10.0, -5.0],
            "frame_id": "odom",
        },
    }
    dataset, report = load_ros_dataset([bags["ros1"]], load_topics_config(topics_file(tmp_path, "r.yaml", mapping)))
    keep = expected_kept(drive)
    np.testing.assert_array_equal(dataset.class_index, drive.cls[keep])
    # x was integrated from the realized speed, so the forward differences give it back
    np.testing.assert_allclose(dataset.realized_speed[:-1], np.maximum(drive.realized[keep], 0)[:-1], atol=1e-6)
    assert report.problems() == []


def test_forward_speed_from_poses_projects_on_the_heading() -> None:
    t = np.arange(4, dtype=np.int64) * 100_000_000
    yaw = math.pi / 2
    poses = np.asarray([[0, 0, yaw], [0, 0.2, yaw], [0.1, 0.2, yaw], [0.1, 0.1, yaw]])  # 2 m/s, sideways, back
    np.testing.assert_allclose(forward_speed_from_poses(t, poses), [2.0, 0.0, -1.0, -1.0], atol=1e-9)


def test_grid_map_layer_lookup_and_ackermann_commands(tmp_path: Path, drive: Drive) -> None:
    """A GridMap with a 'terrain' layer in grid_map's storage order, and AckermannDriveStamped commands (both
    types registered from their .msg definitions with rosbags)."""
    store = get_typestore(Stores.ROS2_HUMBLE)
    store.register(
        get_types_from_msg(
            "float64 resolution\nfloat64 length_x\nfloat64 length_y\ngeometry_msgs/Pose pose",
            "grid_map_msgs/msg/GridMapInfo",
        )
    )
    store.register(
        get_types_from_msg(
            "std_msgs/Header header\ngrid_map_msgs/GridMapInfo info\nstring[] layers\n"
            "string[] basic_layers\nstd_msgs/Float32MultiArray[] data\n"
            "uint16 outer_start_index\nuint16 inner_start_index",
            "grid_map_msgs/msg/GridMap",
        )
    )
    store.register(
        get_types_from_msg(
            "float32 steering_angle\nfloat32 steering_angle_velocity\nfloat32 speed\n"
            "float32 acceleration\nfloat32 jerk",
            "ackermann_msgs/msg/AckermannDrive",
        )
    )
    store.register(
        get_types_from_msg(
            "std_msgs/Header header\nackermann_msgs/AckermannDrive drive", "ackermann_msgs/msg/AckermannDriveStamped"
        )
    )
    T = store.types
    res, size_x, size_y = 1.0, 200, 20  # centre (90, 5): x ∈ [−10, 190), y ∈ [−5, 15)
    ys = 5.0 + size_y / 2 * res - (np.arange(size_y) + 0.5) * res  # index j runs from +y to −y
    matrix = np.where(ys[None, :] < 5.0, 0.0, 1.0).repeat(size_x, axis=0)  # M[i, j], [size_x, size_y]
    matrix[:, -1] = np.nan  # an unknown row at the bottom edge
    layout = T["std_msgs/msg/MultiArrayLayout"](
        dim=[
            T["std_msgs/msg/MultiArrayDimension"](label="column_index", size=size_y, stride=size_x * size_y),
            T["std_msgs/msg/MultiArrayDimension"](label="row_index", size=size_x, stride=size_x),
        ],
        data_offset=0,
    )
    layer = T["std_msgs/msg/Float32MultiArray"](layout=layout, data=matrix.T.reshape(-1).astype(np.float32))
    info = T["grid_map_msgs/msg/GridMapInfo"](
        resolution=res, length_x=size_x * res, length_y=size_y * res, pose=_pose(store, 90.0, 5.0)
    )
    msg = T["grid_map_msgs/msg/GridMap"](
        header=_header(store, int(drive.t_ns[0]), "odom"),
        info=info,
        layers=["terrain"],
        basic_layers=[],
        data=[layer],
        outer_start_index=0,
        inner_start_index=0,
    )
    bag = tmp_path / "gridmap_bag"
    with Writer2(bag, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        cmd = w.add_connection("/ackermann_cmd", "ackermann_msgs/msg/AckermannDriveStamped", typestore=store)
        odom = w.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=store)
        grid = w.add_connection("/elevation_map", "grid_map_msgs/msg/GridMap", typestore=store)
        w.write(grid, int(drive.t_ns[0]), store.serialize_cdr(msg, "grid_map_msgs/msg/GridMap"))
        for i, ns in enumerate(drive.t_ns):
            drive_cmd = T["ackermann_msgs/msg/AckermannDrive"](
                steering_angle=0.1, steering_angle_velocity=0.0, speed=float(drive.cmd[i]), acceleration=0.0, jerk=0.0
            )
            stamped = T["ackermann_msgs/msg/AckermannDriveStamped"](
                header=_header(store, int(ns), "base_link"), drive=drive_cmd
            )
            w.write(cmd, int(ns), store.serialize_cdr(stamped, "ackermann_msgs/msg/AckermannDriveStamped"))
            y = float(drive.y[i]) if i != 1000 else -4.5  # one sample on the unknown row
            w.write(
                odom,
                int(ns),
                store.serialize_cdr(
                    _odometry(store, int(ns), float(drive.x[i]), y, float(drive.realized[i])), "nav_msgs/msg/Odometry"
                ),
            )
    mapping = {
        "command": {"topic": "/ackermann_cmd"},
        "realized": {"topic": "/odom"},
        "classes": CLASSES,
        "terrain": {"source": "map", "topic": "/elevation_map", "layer": "terrain", "max_map_age_s": 1000},
    }
    dataset, report = load_ros_dataset([bag], load_topics_config(topics_file(tmp_path, "g.yaml", mapping)))
    keep = expected_kept(drive)
    keep_known = keep.copy()
    keep_known[1000] = False
    np.testing.assert_array_equal(dataset.class_index, drive.cls[keep_known])
    np.testing.assert_allclose(dataset.commanded_speed, drive.cmd[keep_known], atol=1e-6)  # float32 speeds
    assert dataset.stats.unknown_class == int(keep[1000]) and report.problems() == []


def test_bad_bags_and_topics_are_reported_by_name_and_count(tmp_path: Path, drive: Drive) -> None:
    write_ros1_bag(tmp_path / "bad.bag", drive, garbage=True)
    mapping = {**ROS1_TOPICS, "terrain": {"source": "topic", "topic": "/no_such_topic"}}
    with pytest.raises(DatasetError, match="bad.bag: topic /no_such_topic not found"):
        load_ros_dataset([tmp_path / "bad.bag"], load_topics_config(topics_file(tmp_path, "x.yaml", mapping)))
    dataset, report = load_ros_dataset(
        [tmp_path / "bad.bag"], load_topics_config(topics_file(tmp_path, "ok.yaml", ROS1_TOPICS))
    )
    assert report.decode_errors == {"/odom": 1}
    assert "topic /odom: 1 message(s) did not decode" in report.problems()
    assert dataset.stats.decode_errors == 1 and len(dataset) == int(expected_kept(drive).sum())
    # a wrong type on the command topic, and a file that is no bag
    wrong = {**ROS1_TOPICS, "command": {"topic": "/odom"}}
    with pytest.raises(DatasetError, match="topic /odom: type nav_msgs/msg/Odometry cannot be the command"):
        load_ros_dataset([tmp_path / "bad.bag"], load_topics_config(topics_file(tmp_path, "w.yaml", wrong)))
    (tmp_path / "junk.bag").write_bytes(b"not a bag at all")
    with pytest.raises(DatasetError, match="junk.bag: cannot read"):
        load_ros_dataset([tmp_path / "junk.bag"], load_topics_config(topics_file(tmp_path, "ok.yaml", ROS1_TOPICS)))


def test_a_decompression_bomb_in_a_ros2_bag_is_refused_within_the_chunk_limit(
    tmp_path: Path, drive: Drive, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    """A chunk of a rosbag2 MCAP file replaced by a zstd frame that declares 32 MiB of zeros (padded with a
    skippable frame to the chunk's length): refused by the chunk limit, the bag reported as damaged."""
    import struct

    from stack.record.reading import CHUNK_LIMIT_ENV, make_reader
    from tests.fakes import zstd_zeros_frame

    write_ros2_bag(tmp_path / "bomb", drive, zstd_chunks=True)
    (mcap,) = (tmp_path / "bomb").glob("*.mcap")
    with open(mcap, "rb") as f:
        index = make_reader(f).get_summary().chunk_indexes[0]
    assert index.compression == "zstd"
    data_at = index.chunk_start_offset + 9 + 8 + 8 + 8 + 4 + 4 + len(index.compression) + 8
    bomb = zstd_zeros_frame(32 << 20)
    pad = index.compressed_size - len(bomb) - 8
    assert pad >= 0
    raw = bytearray(mcap.read_bytes())
    raw[data_at : data_at + index.compressed_size] = bomb + struct.pack("<II", 0x184D2A50, pad) + b"\0" * pad
    mcap.write_bytes(bytes(raw))
    monkeypatch.setenv(CHUNK_LIMIT_ENV, "4")
    topics = load_topics_config(topics_file(tmp_path, "t.yaml", ROS2_TOPICS))
    with caplog.at_level("WARNING"), pytest.raises(DatasetError, match="bomb: damaged"):
        load_ros_dataset([tmp_path / "bomb"], topics)  # (its one chunk was the bomb: nothing else to keep)
    assert "over the 4 MiB chunk limit" in caplog.text, caplog.text


def test_topic_file_errors_name_the_field(tmp_path: Path) -> None:
    from stack.config import ConfigError

    cases = [
        ({"realized": {"topic": "/odom"}}, "command"),
        ({**ROS1_TOPICS, "command": {"topic": "/cmd", "type": "std_msgs/String"}}, "command.type"),
        ({**ROS1_TOPICS, "terrain": {"source": "raster", "file": "x.png"}}, "terrain.resolution"),
        ({**ROS1_TOPICS, "dataset": {"settle_tim": 1.0}}, "dataset.settle_tim"),
        ({**ROS1_TOPICS, "terrain": {"source": "map", "topic": "/m"}, "classes": []}, "classes"),
    ]
    for mapping, field_name in cases:
        with pytest.raises(ConfigError) as e:
            load_topics_config(topics_file(tmp_path, "bad.yaml", mapping))
        assert f"'{field_name}'" in str(e.value) and "bad.yaml" in str(e.value), str(e.value)


def run_cli(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="bushwhack")
    add_train_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return args.func(args)


def test_cli_trains_from_bags_and_records_the_sources(
    bags: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    topics = topics_file(tmp_path, "t.yaml", ROS1_TOPICS)
    model_path = tmp_path / "model.pt"
    assert (
        run_cli(
            [
                "train",
                str(bags["ros1"]),
                str(bags["ros2"] / "drive_ros2.mcap"),
                "--ros",
                "--topics",
                str(topics),
                "-o",
                str(model_path),
                "--epochs",
                "2",
                "--json",
                "--quiet",
            ]
        )
        == 0
    )
    out = capsys.readouterr()  # the ROS 2 bag has other topic names: reported, the ROS 1 bag is used
    assert "bushwhack train: drive_ros2.mcap: topic /odom, /terrain not found" in out.err
    summary = json.loads(out.out)
    assert summary["class_names"] == CLASSES and summary["samples"] == int(expected_kept(scripted_drive()).sum())
    model = SpeedModel.load(model_path)
    assert model.training.sources == ["drive.bag", "drive_ros2.mcap"]
    assert model.training.extraction["rules"]["ros"]["command"]["topic"] == "/cmd_vel"
    assert model.training.extraction["rules"]["ros_report"]["messages"]["/odom"] == scripted_drive().t_ns.shape[0]
    # bad input: one line and exit 2
    assert run_cli(["train", str(bags["ros1"]), "--ros", "-o", str(tmp_path / "m2.pt")]) == 2
    err = capsys.readouterr().err
    assert "--topics" in err and len(err.strip().splitlines()) == 1


def test_the_shipped_topic_files_parse() -> None:
    root = Path(__file__).resolve().parent.parent / "configs" / "ros_topics"
    files = sorted(root.glob("*.yaml"))
    assert {f.name for f in files} >= {"ros2_robot.yaml", "ros1_bag.yaml", "bushwhack_export.yaml"}
    for f in files:
        config = load_topics_config(f)
        assert config.command.topic and config.realized.topic and config.classes == CLASSES, f
