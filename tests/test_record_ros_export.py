"""`bushwhack log export --ros2`: a real collection run (simulator + recorder in lockstep) exported to rosbag2,
read back with rosbags and with mcap-ros2-support's decoder, and imported again for training (round trip);
maps and wheel commands from a log written with the recorder's own writer."""

from __future__ import annotations

import argparse
import json
import math
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Reader as Rosbag2Reader

from stack.experiments.trial import LaunchRun
from stack.msgs import bushwhack_pb2 as bw
from stack.msgs import encoding_for
from stack.msgs.geometry import pose_msg
from stack.msgs.grid import grid_to_msg
from stack.msgs.ros_types import ros2_typestore
from stack.record.cli import add_log
from stack.record.loginfo import summarise
from stack.record.reading import read_index
from stack.record.ros.export import export_ros2
from stack.record.writer import LogWriter
from stack.runtime.wire import Header
from stack.speedmap.config import ModelConfig, TrainConfig
from stack.speedmap.dataset import DatasetError, load_dataset
from stack.speedmap.rosbag_dataset import load_ros_dataset, load_topics_config
from stack.speedmap.train import evaluate_nll, train_model

ROBOT = "rosx"
EXPORT_TOPICS = Path(__file__).resolve().parent.parent / "configs" / "ros_topics" / "bushwhack_export.yaml"
ROUND_TRIP_NLL_NATS = 0.05  # a model from the exported bag is within this of the MCAP model (docs: train-from-ros-bag)


@pytest.fixture(autouse=True)
def one_torch_thread() -> Iterator[None]:
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # the machine is shared: torch's threads only contend
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def collection(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """12 s of the data-collection driver with the patch sensor, recorded (launch/collect.yaml)."""
    out = tmp_path_factory.mktemp("collect")
    log = out / "collect.mcap"
    run = LaunchRun(
        "launch/collect.yaml", ["sim.duration_s=12", "sim.perception=patch", f"recorder.output={log}"], ROBOT, str(out)
    ).start()
    finished = run.wait_until(lambda: run.saw("sim: finished"), 240)
    run.stop()
    assert finished and log.exists(), "\n".join(run.lines[-30:])
    return log


@pytest.fixture(scope="module")
def exported(collection: Path) -> tuple[Path, dict]:
    bag = collection.parent / "bag"
    report = export_ros2(collection, bag)
    return bag, report.as_dict()


def read_back_rosbags(bag: Path) -> tuple[Counter, dict[str, str], dict[str, list]]:
    """Counts and types per topic, and every message deserialised, with rosbags."""
    counts: Counter = Counter()
    messages: dict[str, list] = {}
    with AnyReader([bag]) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        for connection, bag_ns, raw in reader.messages():
            msg = reader.deserialize(raw, connection.msgtype)
            counts[connection.topic] += 1
            messages.setdefault(connection.topic, []).append((bag_ns, msg))
    return counts, types, messages


def read_back_mcap_ros2(bag: Path) -> Counter:
    """(topic, schema name) counts, decoding every message with mcap-ros2-support."""
    counts: Counter = Counter()
    storage = next(bag.glob("*.mcap"))
    with storage.open("rb") as f:
        for schema, channel, _, decoded in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            assert decoded is not None
            counts[(channel.topic, schema.name)] += 1
    return counts


def test_exported_bag_reads_back_with_every_message_as_log_info_counts(
    collection: Path, exported: tuple[Path, dict]
) -> None:
    bag, report = exported
    info = {row["topic"]: row for row in summarise(collection)["topics"]}
    key = f"bw/{ROBOT}"
    expected = {
        f"/{ROBOT}/ground_truth/odom": ("nav_msgs/msg/Odometry", [f"{key}/sim/ground_truth"]),
        f"/{ROBOT}/odom": ("nav_msgs/msg/Odometry", [f"{key}/sim/odom"]),
        f"/{ROBOT}/tf": ("tf2_msgs/msg/TFMessage", [f"{key}/sim/tf"]),
        f"/{ROBOT}/patch": ("sensor_msgs/msg/PointCloud2", [f"{key}/sim/patch"]),
        f"/{ROBOT}/truth_map": ("nav_msgs/msg/OccupancyGrid", [f"{key}/sim/truth_map"]),
        f"/{ROBOT}/speed/commanded": ("geometry_msgs/msg/TwistStamped", [f"{key}/sim/speed"]),
        f"/{ROBOT}/speed/realized": ("geometry_msgs/msg/TwistStamped", [f"{key}/sim/speed"]),
        f"/{ROBOT}/terrain/class": ("std_msgs/msg/String", [f"{key}/sim/speed"]),
        f"/{ROBOT}/imu": ("sensor_msgs/msg/Imu", [f"{key}/sim/imu"]),
        "/rosout": ("rcl_interfaces/msg/Log", [t for t in info if t.endswith("/log")]),
    }
    counts, types, messages = read_back_rosbags(bag)
    decoded = read_back_mcap_ros2(bag)
    assert set(counts) == set(expected)
    for topic, (ros_type, sources) in expected.items():
        n = sum(info[s]["count"] for s in sources)
        assert n > 0 and counts[topic] == n and decoded[(topic, ros_type)] == n, topic
        assert types[topic] == ros_type
    # every topic of the source is either exported or listed as skipped, with its count
    exported_sources = {s for _, sources in expected.values() for s in sources}
    assert set(report["skipped"]) == set(info) - exported_sources
    assert all(report["skipped"][t]["count"] == info[t]["count"] for t in report["skipped"])
    assert f"{key}/sim/clock" in report["skipped"] and report["errors"] == {}
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["storage_identifier"] == "mcap" and meta["message_count"] == sum(counts.values())
    with Rosbag2Reader(bag) as reader:  # rosbags' own rosbag2 reader agrees
        assert reader.message_count == sum(counts.values())

    # frames and stamps kept: the ground-truth odometry against the recorded poses
    poses = [(m.publish_time, m) for _, c, m in _iter(collection) if c.topic == f"{key}/sim/ground_truth"]
    odom = messages[f"/{ROBOT}/ground_truth/odom"]
    assert [bag_ns for bag_ns, _ in odom] == [stamp for stamp, _ in poses]
    first = odom[len(odom) // 2][1]
    assert first.header.frame_id == "world" and first.child_frame_id == "base_link"
    stamp_ns = first.header.stamp.sec * 1_000_000_000 + first.header.stamp.nanosec
    assert stamp_ns == odom[len(odom) // 2][0]
    tf = messages[f"/{ROBOT}/tf"][-1][1]
    assert [(t.header.frame_id, t.child_frame_id) for t in tf.transforms] == [("world", "odom"), ("odom", "base_link")]
    cloud = messages[f"/{ROBOT}/patch"][-1][1]
    assert [f.name for f in cloud.fields] == ["x", "y", "z", "label"] and cloud.header.frame_id == "base_link"
    assert cloud.point_step == 13 and cloud.width * 13 == cloud.data.shape[0]
    grid = messages[f"/{ROBOT}/truth_map"][0][1]
    assert set(np.unique(grid.data)) <= {-1, 0, 1} and grid.header.frame_id == "world"
    # the ground-truth twist is the simulator's true speed: compare with sim/speed at the same stamps
    speeds = {
        m.publish_time: bw.SpeedSample.FromString(m.data).realized_speed
        for _, c, m in _iter(collection)
        if c.topic == f"{key}/sim/speed"
    }
    pairs = [(msg.twist.twist.linear.x, speeds[bag_ns]) for bag_ns, msg in odom if bag_ns in speeds]
    assert len(pairs) == len(odom)
    np.testing.assert_allclose(*zip(*pairs, strict=True))


def _iter(log: Path):
    from stack.record.reading import iter_messages

    return iter_messages(log)


def _topics_for(tmp_path: Path, realized: dict | None = None) -> Path:
    mapping = yaml.safe_load(EXPORT_TOPICS.read_text().replace("/warthog/", f"/{ROBOT}/"))
    if realized is not None:
        mapping["realized"] = realized
    path = tmp_path / "topics.yaml"
    path.write_text(yaml.safe_dump(mapping))
    return path


def test_round_trip_gives_the_same_tuples_and_model(
    collection: Path, exported: tuple[Path, dict], tmp_path: Path
) -> None:
    bag, _ = exported
    direct = load_dataset([collection])
    imported, report = load_ros_dataset([bag], load_topics_config(_topics_for(tmp_path)))
    assert report.problems() == [] and len(direct) > 200
    assert imported.class_names == direct.class_names and len(imported) == len(direct)
    np.testing.assert_allclose(imported.commanded_speed, direct.commanded_speed, atol=1e-6)
    np.testing.assert_allclose(imported.realized_speed, direct.realized_speed, atol=1e-6)
    np.testing.assert_array_equal(imported.class_index, direct.class_index)
    config = TrainConfig(epochs=5, seed=3)
    model_direct = train_model(direct, ModelConfig(), config)
    model_imported = train_model(imported, ModelConfig(), config)
    gap = abs(evaluate_nll(model_direct, direct) - evaluate_nll(model_imported, direct))
    assert gap <= ROUND_TRIP_NLL_NATS, gap


def test_round_trip_through_the_50_hz_ground_truth_odometry(
    collection: Path, exported: tuple[Path, dict], tmp_path: Path
) -> None:
    """With /ground_truth/odom (50 Hz) as the realized speed, each tuple is the MCAP tuple of its stamp."""
    bag, _ = exported
    direct = load_dataset([collection])
    topics = load_topics_config(_topics_for(tmp_path, {"topic": f"/{ROBOT}/ground_truth/odom"}))
    imported, report = load_ros_dataset([bag], topics)
    assert report.problems() == []
    assert abs(len(imported) - len(direct) / 2) <= 0.05 * len(direct)  # every other 100 Hz sample
    pairs = {
        (round(float(c), 5), round(float(r), 5), int(k))
        for c, r, k in zip(direct.commanded_speed, direct.realized_speed, direct.class_index, strict=True)
    }
    found = [
        (round(float(c), 5), round(float(r), 5), int(k)) in pairs
        for c, r, k in zip(imported.commanded_speed, imported.realized_speed, imported.class_index, strict=True)
    ]
    assert np.mean(found) == 1.0


# ----- maps and wheel commands from a log written with the recorder's writer ------------------------------
def write_map_log(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """mapping/semantic_map (label + p_dirt, unknown cells −1) and control/wheel_cmd, as the recorder writes."""
    rng = np.random.default_rng(0)
    labels = rng.integers(-1, 2, (6, 9)).astype(np.int8)  # H = 6 rows along y, W = 9 columns along x
    p_dirt = np.where(labels < 0, -1.0, rng.uniform(0, 1, labels.shape)).astype(np.float32)
    grid = grid_to_msg({"label": labels, "p_dirt": p_dirt}, (10.0, -3.0), 0.5, "odom", 2_000_000_000)
    writer = LogWriter(path)
    items = [
        (
            f"bw/{ROBOT}/mapping/semantic_map",
            encoding_for("foxglove.Grid"),
            Header(2_000_000_000, 1, 7),
            2_000_000_100,
            grid.SerializeToString(),
        ),
        (
            f"bw/{ROBOT}/control/wheel_cmd",
            encoding_for("bushwhack.WheelCommand"),
            Header(2_050_000_000, 1, 8),
            2_050_000_100,
            bw.WheelCommand(stamp_ns=2_050_000_000, left=10.0, right=12.0).SerializeToString(),
        ),
        (
            f"bw/{ROBOT}/sim/odom",
            encoding_for("foxglove.PoseInFrame"),
            Header(2_000_000_000, 1, 9),
            2_000_000_200,
            pose_msg(1.0, 2.0, 0.5, "odom", 2_000_000_000).SerializeToString(),
        ),
        (
            f"bw/{ROBOT}/sim/odom",
            encoding_for("foxglove.PoseInFrame"),
            Header(2_100_000_000, 2, 9),
            2_100_000_200,
            pose_msg(1.1, 2.0, 0.6, "odom", 2_100_000_000).SerializeToString(),
        ),
        (
            f"bw/{ROBOT}/sim/odom",
            encoding_for("foxglove.PoseInFrame"),
            Header(2_200_000_000, 3, 9),
            2_200_000_200,
            b"\xff\xff not a pose",
        ),
    ]
    writer.write_batch(items)
    writer.close()
    return labels, p_dirt


def test_grids_become_occupancy_grid_and_grid_map_in_grid_map_order(tmp_path: Path) -> None:
    log = tmp_path / "maps.mcap"
    labels, p_dirt = write_map_log(log)
    report = export_ros2(log, tmp_path / "bag")
    _, types, messages = read_back_rosbags(tmp_path / "bag")
    assert types[f"/{ROBOT}/semantic_map"] == "nav_msgs/msg/OccupancyGrid"
    assert types[f"/{ROBOT}/semantic_map/grid_map"] == "grid_map_msgs/msg/GridMap"
    occ = messages[f"/{ROBOT}/semantic_map"][0][1]
    assert (occ.info.width, occ.info.height, occ.info.resolution) == (9, 6, 0.5)
    assert (occ.info.origin.position.x, occ.info.origin.position.y) == (10.0, -3.0)
    np.testing.assert_array_equal(occ.data.reshape(6, 9), np.where(labels < 0, -1, labels))
    gm = messages[f"/{ROBOT}/semantic_map/grid_map"][0][1]
    assert gm.header.frame_id == "odom" and list(gm.layers) == ["label", "p_dirt"]
    assert (gm.info.length_x, gm.info.length_y) == (4.5, 3.0)
    assert (gm.info.pose.position.x, gm.info.pose.position.y) == (12.25, -1.5)
    # grid_map: index (i, j) of the column-major [size_x, size_y] matrix sits at
    # centre + length/2 − (index + 0.5)·resolution; compare every cell with the source cell at that position
    size_x, size_y = 9, 6
    for layer, source in zip(gm.data, (labels.astype(np.float32), p_dirt), strict=True):
        assert [d.label for d in layer.layout.dim] == ["column_index", "row_index"]
        matrix = np.asarray(layer.data).reshape(size_y, size_x).T  # M[i, j]
        for i in range(size_x):
            for j in range(size_y):
                x = 12.25 + 2.25 - (i + 0.5) * 0.5
                y = -1.5 + 1.5 - (j + 0.5) * 0.5
                col, row = int(math.floor((x - 10.0) / 0.5)), int(math.floor((y + 3.0) / 0.5))
                want = source[row, col]
                if want < 0:
                    assert np.isnan(matrix[i, j])
                else:
                    assert matrix[i, j] == pytest.approx(want)
    twist = messages[f"/{ROBOT}/cmd_vel"][0][1]
    assert twist.linear.x == pytest.approx(0.3 * 11.0) and twist.angular.z == pytest.approx(0.3 * 2.0 / 1.1)
    odom = messages[f"/{ROBOT}/odom"]
    assert len(odom) == 2 and odom[1][1].twist.twist.linear.x == pytest.approx(0.1 * math.cos(0.6) / 0.1)
    assert odom[1][1].twist.twist.angular.z == pytest.approx(1.0)
    assert report.errors == {f"bw/{ROBOT}/sim/odom": 1}
    # the GridMap definition registered from .msg is what the bag carries: mcap-ros2-support decodes it too
    assert read_back_mcap_ros2(tmp_path / "bag")[(f"/{ROBOT}/semantic_map/grid_map", "grid_map_msgs/msg/GridMap")] == 1
    assert "grid_map_msgs/msg/GridMap" in ros2_typestore().types


def run_log_cli(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="bushwhack")
    add_log(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return args.func(args)


def test_cli_export_and_its_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = tmp_path / "maps.mcap"
    write_map_log(log)
    assert run_log_cli(["log", "export", str(log), "--ros2", "-o", str(tmp_path / "b"), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert {t["topic"] for t in report["exported"]} == {
        f"/{ROBOT}/semantic_map",
        f"/{ROBOT}/semantic_map/grid_map",
        f"/{ROBOT}/cmd_vel",
        f"/{ROBOT}/odom",
    }
    assert (tmp_path / "b" / "metadata.yaml").exists()
    assert run_log_cli(["log", "export", str(log), "--ros2", "-o", str(tmp_path / "b")]) == 1
    assert "exists already" in capsys.readouterr().err
    assert run_log_cli(["log", "export", str(log), "-o", str(tmp_path / "c")]) == 2
    assert "--ros2" in capsys.readouterr().err
    assert run_log_cli(["log", "export", str(tmp_path / "none.mcap"), "--ros2", "-o", str(tmp_path / "d")]) == 2
    assert "none.mcap" in capsys.readouterr().err and not (tmp_path / "d").exists()
    assert run_log_cli(["log", "export", str(log), "--ros2", "-o", str(tmp_path / "e"), "--namespace", ""]) == 0
    assert "/semantic_map " in capsys.readouterr().out


def test_an_imu_topic_is_exported_as_sensor_msgs_imu_when_the_log_has_one(tmp_path: Path) -> None:
    """The IMU does not exist yet: a protobuf type with sensor_msgs/Imu's field names on sim/imu, known only from
    the log's embedded schema, is exported as sensor_msgs/Imu; a log without sim/imu has no /imu topic."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
    from mcap.writer import Writer

    F = descriptor_pb2.FieldDescriptorProto
    fdp = descriptor_pb2.FileDescriptorProto(name="testimu.proto", package="testimu", syntax="proto3")
    for name, axes in (("Vector3", "xyz"), ("Quaternion", "xyzw")):
        m = fdp.message_type.add(name=name)
        for i, axis in enumerate(axes):
            m.field.add(name=axis, number=i + 1, type=F.TYPE_DOUBLE, label=F.LABEL_OPTIONAL)
    imu_type = fdp.message_type.add(name="Imu")
    imu_type.field.add(name="stamp_ns", number=1, type=F.TYPE_INT64, label=F.LABEL_OPTIONAL)
    imu_type.field.add(name="frame_id", number=2, type=F.TYPE_STRING, label=F.LABEL_OPTIONAL)
    for number, (name, kind) in enumerate(
        (("orientation", "Quaternion"), ("angular_velocity", "Vector3"), ("linear_acceleration", "Vector3")), start=3
    ):
        imu_type.field.add(
            name=name, number=number, type=F.TYPE_MESSAGE, label=F.LABEL_OPTIONAL, type_name=f".testimu.{kind}"
        )
    pool = descriptor_pool.DescriptorPool()
    pool.Add(fdp)
    Imu = message_factory.GetMessageClass(pool.FindMessageTypeByName("testimu.Imu"))
    log = tmp_path / "imu.mcap"
    with log.open("wb") as f:
        w = Writer(f)
        w.start()
        schema = w.register_schema(
            "testimu.Imu", "protobuf", descriptor_pb2.FileDescriptorSet(file=[fdp]).SerializeToString()
        )
        channel = w.register_channel(f"bw/{ROBOT}/sim/imu", "protobuf", schema)
        for k in range(3):
            msg = Imu(stamp_ns=k * 10_000_000, frame_id="imu_link")
            msg.angular_velocity.z, msg.linear_acceleration.z = 0.1 * k, 9.81
            if k:
                msg.orientation.w = 1.0
            w.add_message(channel, log_time=k, publish_time=k * 10_000_000, data=msg.SerializeToString())
        w.finish()
    report = export_ros2(log, tmp_path / "bag")
    assert [(t.topic, t.type, t.count) for t in report.exported.values()] == [
        (f"/{ROBOT}/imu", "sensor_msgs/msg/Imu", 3)
    ]
    _, _, messages = read_back_rosbags(tmp_path / "bag")
    imus = [m for _, m in messages[f"/{ROBOT}/imu"]]
    assert [m.angular_velocity.z for m in imus] == pytest.approx([0.0, 0.1, 0.2])
    assert all(m.linear_acceleration.z == pytest.approx(9.81) and m.header.frame_id == "imu_link" for m in imus)
    assert imus[0].orientation_covariance[0] == -1.0 and imus[1].orientation_covariance[0] == 0.0
    assert imus[2].header.stamp.nanosec == 20_000_000


def test_gnss_fixes_are_exported_as_sensor_msgs_navsatfix(tmp_path: Path) -> None:
    from stack.msgs.geodesy import fix_msg, to_geodetic

    log = tmp_path / "gnss.mcap"
    writer = LogWriter(log)
    fixes = [(1.0, 2.0, 0.5, 1.3, 2.0), (3.0, 2.5, 0.5, 0.02, 0.03)]  # metre-level, then RTK
    items = [
        (
            f"bw/{ROBOT}/sim/gnss",
            encoding_for("foxglove.LocationFix"),
            Header(1_100_000_000 + k * 200_000_000, k + 1, 5),
            1_100_000_100 + k * 200_000_000,
            fix_msg(x, y, z, sxy, sz, 1_000_000_000 + k * 200_000_000).SerializeToString(),
        )
        for k, (x, y, z, sxy, sz) in enumerate(fixes)
    ]
    writer.write_batch(items)
    writer.close()
    report = export_ros2(log, tmp_path / "bag")
    assert [(t.topic, t.type, t.count) for t in report.exported.values()] == [
        (f"/{ROBOT}/gnss/fix", "sensor_msgs/msg/NavSatFix", 2)
    ]
    _, _, messages = read_back_rosbags(tmp_path / "bag")
    got = [m for _, m in messages[f"/{ROBOT}/gnss/fix"]]
    for m, (x, y, z, sxy, sz) in zip(got, fixes, strict=True):
        lat, lon, alt = to_geodetic(x, y, z)
        assert (m.latitude, m.longitude, m.altitude) == pytest.approx((lat, lon, alt), abs=1e-9)
        assert m.position_covariance[0] == pytest.approx(sxy**2) and m.position_covariance[8] == pytest.approx(sz**2)
        assert m.position_covariance_type == 2 and m.header.frame_id == "base_link"  # DIAGONAL_KNOWN
    assert [m.status.status for m in got] == [0, 2]  # STATUS_FIX, then STATUS_GBAS_FIX (RTK)
    assert got[0].header.stamp.sec == 1 and got[1].header.stamp.nanosec == 200_000_000  # measured, not delivered


def _chunk_compressions(bag: Path) -> set[str]:
    with next(bag.glob("*.mcap")).open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    return {index.compression for index in summary.chunk_indexes}


def test_export_compresses_chunks_and_reports_progress(collection: Path, exported: tuple[Path, dict]) -> None:
    bag, _ = exported
    assert _chunk_compressions(bag) == {"zstd"}
    seen: list[int] = []
    plain = collection.parent / "bag_plain"
    export_ros2(collection, plain, progress=seen.append, compress=False)
    assert _chunk_compressions(plain) == {""}
    size = sum(p.stat().st_size for p in bag.glob("*.mcap"))
    plain_size = sum(p.stat().st_size for p in plain.glob("*.mcap"))
    assert size < 0.9 * plain_size, (size, plain_size)  # 14.9 vs 18.0 MB on this 12 s collection (patch clouds)
    total = read_index(collection).messages
    assert seen == sorted(seen) and seen[-1] == total and len(seen) >= total // 500
    assert read_back_rosbags(bag)[0] == read_back_rosbags(plain)[0]  # the same messages either way


def test_cli_export_draws_no_progress_bar_off_a_terminal(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = tmp_path / "maps.mcap"
    write_map_log(log)
    assert run_log_cli(["log", "export", str(log), "--ros2", "-o", str(tmp_path / "b")]) == 0
    assert capsys.readouterr().err == ""


def test_the_shipped_topic_file_reads_an_export_under_another_namespace(
    collection: Path, exported: tuple[Path, dict]
) -> None:
    bag, _ = exported  # exported under the log's robot, /rosx; the shipped file names /warthog
    imported, report = load_ros_dataset([bag], load_topics_config(EXPORT_TOPICS))
    direct = load_dataset([collection])
    assert report.problems() == [
        f"{bag.name}: read under namespace /{ROBOT} (the file names /warthog): "
        "the bag's only namespace with every topic of the topic file"
    ]
    assert len(imported) == len(direct)
    np.testing.assert_allclose(imported.realized_speed, direct.realized_speed, atol=1e-6)


def test_a_topic_missing_from_the_bag_is_reported_with_the_bags_topics(exported: tuple[Path, dict], tmp_path) -> None:
    bag, _ = exported
    topics = _topics_for(
        tmp_path, realized={"topic": f"/{ROBOT}/speed/realised", "type": "geometry_msgs/msg/TwistStamped"}
    )
    with pytest.raises(DatasetError) as e:
        load_ros_dataset([bag], load_topics_config(topics))
    assert f"topic /{ROBOT}/speed/realised not found (the bag has /rosout, /{ROBOT}/ground_truth/odom" in str(e.value)
    assert f"/{ROBOT}/speed/realized" in str(e.value)
