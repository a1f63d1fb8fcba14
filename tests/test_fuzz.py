"""Fuzzing a running stack: random, malformed and decodable-but-insane messages on every catalog topic
and every per-node topic. Afterwards every module is alive and running, the rejection counters have
moved, and the robot still drives to a fresh goal.

The stack: the real mapping (ground-truth source), speed map (a small untrained model), controller and
mission nodes, each with its own Zenoh session, around a kinematic stand-in for the simulator that
publishes odometry, the true pose and an all-dirt truth map. Bounded: a few hundred messages per case.
"""

from __future__ import annotations

import math
import random
import subprocess
import sys

import numpy as np
import pytest
from google.protobuf.descriptor import FieldDescriptor as FD

from stack.control.mission_node import MissionNode
from stack.control.node import ControllerNode
from stack.mapping.node import MappingNode
from stack.msgs import CATALOG, NODE_TOPICS, encoding_for, message_class
from stack.msgs import bushwhack_pb2 as bw
from stack.msgs.grid import grid_to_msg
from stack.runtime.client import GraphClient
from stack.runtime.node import Node
from stack.runtime.wire import pack_header
from stack.speedmap.model import SpeedModel
from stack.speedmap.node import SpeedMapNode
from tests.conftest import Spinning, wait_until
from tests.fakes import TruthSim, lz4_declaring_frame, write_chunk_log, zstd_zeros_frame

DOUBLES = [math.nan, math.inf, -math.inf, 1e30, -1e300, 5e-324, 0.0, 1.0]
INTS = {
    FD.TYPE_INT64: [2**63 - 1, -(2**63), 0, 1 << 40],
    FD.TYPE_SINT64: [2**63 - 1, -(2**63)],
    FD.TYPE_SFIXED64: [2**63 - 1, -(2**63)],
    FD.TYPE_UINT64: [2**64 - 1, 1 << 63, 0, 1 << 60],
    FD.TYPE_FIXED64: [2**64 - 1, 0],
    FD.TYPE_INT32: [2**31 - 1, -(2**31), 0],
    FD.TYPE_SINT32: [2**31 - 1, -(2**31)],
    FD.TYPE_SFIXED32: [2**31 - 1, -(2**31)],
    FD.TYPE_UINT32: [2**32 - 1, 0, 10**9],
    FD.TYPE_FIXED32: [2**32 - 1],
    FD.TYPE_ENUM: [0, 1, 99, -5],
}
STRINGS = ["", "none", "x" * 2000, "\x00", "speed@0-1e30", "p_dirt", "label", "world"]


def _repeated(field) -> bool:
    return field.is_repeated if hasattr(field, "is_repeated") else field.label == FD.LABEL_REPEATED


def insane(cls, rng: random.Random):
    """A message of `cls` with every field set to an extreme or nonsensical (but encodable) value."""
    msg = cls()
    _fill(msg, rng, 0)
    return msg


def _fill(msg, rng: random.Random, depth: int) -> None:
    for field in msg.DESCRIPTOR.fields:
        count = rng.randint(0, 3) if _repeated(field) else 1
        for _ in range(count):
            if field.type == FD.TYPE_MESSAGE:
                if depth > 3:
                    continue
                target = getattr(msg, field.name)
                sub = target.add() if _repeated(field) else target
                if field.message_type.full_name == "google.protobuf.Timestamp":
                    sub.seconds, sub.nanos = rng.choice([2**40, -(2**40), 0, 1]), rng.choice([0, 999_999_999])
                elif field.message_type.full_name.startswith(("foxglove.", "bushwhack.")):
                    _fill(sub, rng, depth + 1)
                continue
            if field.type in (FD.TYPE_DOUBLE, FD.TYPE_FLOAT):
                value = rng.choice(DOUBLES)
                if field.type == FD.TYPE_FLOAT and abs(value) > 3e38 and math.isfinite(value):
                    value = math.copysign(math.inf, value)
            elif field.type == FD.TYPE_BOOL:
                value = rng.random() < 0.5
            elif field.type == FD.TYPE_STRING:
                value = rng.choice(STRINGS)
            elif field.type == FD.TYPE_BYTES:
                value = rng.choice([b"", rng.randbytes(37), b"\x00" * 4096])
            else:
                value = rng.choice(INTS[field.type])
            if _repeated(field):
                getattr(msg, field.name).append(value)
            else:
                setattr(msg, field.name, value)


def special_cases() -> dict[str, list]:
    """Insane messages the generic generator is unlikely to build, for the topics the issue names."""
    huge = grid_to_msg({"label": np.zeros((2, 2), np.int8)}, (0.0, 0.0), 0.4, "odom", 0)
    huge.column_count, huge.row_stride, huge.data = 10**9, 10**9, b""
    nan_map = grid_to_msg({"speed@0.00-5.00": np.full((4, 4), np.nan, np.float32)}, (0.0, 0.0), 0.4, "odom", 0)
    return {
        "mapping/semantic_map": [huge],
        "speedmap/speed_map": [huge, nan_map],
        "sim/truth_map": [huge],
        "sim/clock": [bw.Clock(tick=(1 << 63) - 1, stamp_ns=10**18)],
        "mission/goal": [bw.Goal(frame_id="world", x=math.nan, y=0.0), bw.Goal(frame_id="world", x=1e30)],
    }


class Fuzzer:
    """Puts payloads straight on the node's session, with headers and attachments of its choosing."""

    def __init__(self, node: Node, rng: random.Random):
        self.node, self.rng, self.seq = node, rng, {}
        self.sent = 0

    def put(self, key: str, payload: bytes, encoding: str, attachment: bytes | None) -> None:
        self.node.session.put(key, payload, encoding=encoding, attachment=attachment)
        self.sent += 1

    def header(self, key: str, pid: int = 0xF0220) -> bytes:
        self.seq[key] = self.seq.get(key, 0) + 1
        return pack_header(self.rng.choice([0, 2**63 - 1, -(2**63), 10**18]), self.seq[key], pid)

    def topic(self, key: str, type_name: str, extra: list, per_case: int) -> None:
        cls, enc, rng = message_class(type_name), encoding_for(type_name), self.rng
        for _ in range(per_case):
            self.put(key, rng.randbytes(rng.randint(0, 300)), enc, self.header(key))  # garbage
            self.put(key, insane(cls, rng).SerializeToString(), enc, self.header(key))  # insane
            good = cls().SerializeToString()
            self.put(
                key, good, rng.choice(["text/plain", "application/protobuf;bushwhack.Clock", ""]), self.header(key)
            )  # wrong type
            self.put(key, good, enc, rng.choice([b"", b"abc", rng.randbytes(64 * 1024)]))  # bad attachment
            self.put(key, good, enc, pack_header(0, 1 << 60, rng.randrange(1 << 32)))  # impossible seq
        for msg in extra:
            self.put(key, msg.SerializeToString(), enc, self.header(key))


def _run_fuzz(robot: str, tmp_path, per_case: int, seed: int) -> None:
    model = tmp_path / "model.pt"
    SpeedModel(["dirt", "vegetation"], seed=1).save(model)
    statuses: list[bw.NavStatus] = []
    sim = TruthSim(robot=robot)
    nodes = [
        sim,
        MappingNode(robot=robot, overrides={"node.source": "ground_truth", "node.rate_hz": 5.0}),
        SpeedMapNode(robot=robot, overrides={"model_path": str(model), "beta": 0.0}),
        ControllerNode(robot=robot, overrides={"mppi.num_rollouts": 200, "mppi.horizon_steps": 40}),
        MissionNode(robot=robot, overrides={"goals": [], "timeout": 60.0}),
        Node("fuzzer", robot=robot),
    ]
    modules = nodes[1:5]
    fuzz_node = nodes[-1]
    fuzz_node.subscribe("mission/nav_status", lambda m, _: statuses.append(m), queue="fifo", depth=10000)
    fuzzer = Fuzzer(fuzz_node, random.Random(seed))
    with Spinning(*nodes):
        with GraphClient(robot) as c:
            assert wait_until(lambda: {"mapping", "speedmap", "control", "mission"} <= set(c.alive(0.3)), 20)
        pids = {n.name: n.publisher_id for n in modules}
        extra = special_cases()
        for path, spec in CATALOG.items():
            fuzzer.topic(fuzz_node.key(path), spec.type, extra.get(path, []), per_case)
        for name in ("mapping", "speedmap", "control", "mission", "sim"):
            for topic, spec in NODE_TOPICS.items():
                fuzzer.topic(fuzz_node.key(f"{name}/{topic}"), spec.type, [], max(1, per_case // 2))
        assert fuzzer.sent > 500

        def refused(node: Node) -> int:
            return sum(s["decode_errors"] + s["rejected"] for s in node.stats().values())

        # every module counted what it refused (newest-wins queues may drop some of the bad messages unhandled,
        # as they drop good ones: the count moved, by how much depends on scheduling)
        assert wait_until(lambda: all(refused(n) >= 1 for n in modules), 40), {n.name: n.stats() for n in modules}
        # (a bad message is either undecodable or decodable but insane: either counter says it was refused)
        assert all(
            s["rejected"] + s["decode_errors"] > 0 for n in modules for s in n.stats().values() if s["received"] > 1
        ), {n.name: n.stats() for n in modules}
        # every module alive and still running (no worker died, nothing was replaced)
        assert all(n.reported_state() == "running" for n in modules)
        assert {n.name: n.publisher_id for n in modules} == pids
        with GraphClient(robot) as c:
            # (a client session just opened may not have heard every peer's token yet: ask until it has)
            assert wait_until(lambda: {"mapping", "speedmap", "control", "mission"} <= set(c.alive(0.5)), 20)

            def healthy() -> bool:  # running, and still publishing at its rate (mapping 5 Hz, control 20 Hz)
                st = c.statuses(1.2)
                rate = {(n, t.topic): t.rate_hz for n, s in st.items() for t in s.topics if t.publisher}
                return (
                    all(st[n].state == "running" for n in pids if n in st)
                    and set(pids) <= set(st)
                    and rate.get(("mapping", "mapping/semantic_map"), 0) > 2.5
                    and rate.get(("control", "control/wheel_cmd"), 0) > 10
                )

            assert wait_until(healthy, 30)
            # the robot drives to a fresh goal afterwards
            start = tuple(sim.state[:2])
            goal = [float(start[0] + 6.0), float(start[1] + 2.0)]
            assert c.call("mission", "goal", {"goals": [goal]}, 5.0)["ok"]
        assert wait_until(
            lambda: any(s.state == bw.NavStatus.SUCCEEDED and abs(s.goal_x - goal[0]) < 1e-9 for s in statuses), 90
        ), statuses[-1] if statuses else "no status"


def test_fuzzed_stack_stays_alive_counts_rejections_and_still_drives(robot, tmp_path):
    _run_fuzz(robot, tmp_path, per_case=4, seed=15)


@pytest.mark.slow
def test_fuzzed_stack_long(robot, tmp_path):
    _run_fuzz(robot, tmp_path, per_case=40, seed=1515)


# ----- decompression bombs: every MCAP reader decompresses within the chunk limit ---------------------------
BOMB_MB = 8  # what each in-process bomb decompresses to; the limit is lowered to 1 MiB for them


def _bombs() -> dict[str, tuple[str, bytes, int]]:
    """name → (compression, chunk data, the chunk's declared uncompressed size)."""
    import lz4.frame

    n = BOMB_MB << 20
    return {
        "zstd-declared": ("zstd", zstd_zeros_frame(n), 4096),  # the frame states its size, the chunk lies
        "zstd-chunk-declared": ("zstd", zstd_zeros_frame(n), n),  # the chunk states it
        "zstd-undeclared": ("zstd", zstd_zeros_frame(n, declare=False), 4096),  # only decompressing finds out
        "lz4-declared": ("lz4", lz4_declaring_frame(n), 4096),
        "lz4-undeclared": ("lz4", lz4.frame.compress(b"\0" * n, store_size=False), 4096),
    }


@pytest.mark.parametrize("indexed", [True, False], ids=["indexed", "streamed"])
@pytest.mark.parametrize("bomb", list(_bombs()))
def test_every_mcap_reader_refuses_a_chunk_beyond_the_limit(bomb, indexed, tmp_path, monkeypatch, caplog):
    from stack.record.loginfo import summarise
    from stack.record.playback import Playback, PlayOptions
    from stack.record.reading import CHUNK_LIMIT_ENV, LogError, iter_messages
    from stack.record.recover import recover
    from stack.record.verify import verify
    from stack.speedmap.dataset import read_speed_samples

    monkeypatch.setenv(CHUNK_LIMIT_ENV, "1")
    compression, data, declared = _bombs()[bomb]
    path = write_chunk_log(tmp_path / "bomb.mcap", compression, data, declared, indexed=indexed)
    for name, read in (
        ("info", summarise),
        ("messages", lambda p: list(iter_messages(p))),
        ("play", lambda p: list(Playback(p, PlayOptions(rate=0)).events())),
    ):
        with pytest.raises(LogError) as e:
            read(path)
        assert "over the 1 MiB chunk limit" in str(e.value) and str(path) in str(e.value), (name, str(e.value))
        assert "\n" not in str(e.value)
    report = verify(path)
    assert not report["ok"] and "chunk limit" in report["bad_chunks"][0]["reason"], report
    salvage = recover(path, tmp_path / "out.mcap")
    assert (salvage.messages, salvage.bad_chunks) == (0, 1) and "corrupt chunks" in salvage.reason
    with caplog.at_level("WARNING"):
        samples = read_speed_samples(path)  # `train`: a damaged tail keeps what was read before it
    assert samples.stats.truncated_files == 1 and "chunk limit" in caplog.text


def test_the_chunk_limit_is_configurable_and_a_chunk_within_it_reads(tmp_path, monkeypatch):
    from stack.record.reading import CHUNK_LIMIT_ENV, LogError, chunk_limit, decompress_chunk

    n = 3 << 20
    frame = zstd_zeros_frame(n)
    monkeypatch.setenv(CHUNK_LIMIT_ENV, "2")
    assert chunk_limit() == 2 << 20
    with pytest.raises(Exception, match="over the 2 MiB chunk limit"):
        decompress_chunk("zstd", frame, n)
    monkeypatch.setenv(CHUNK_LIMIT_ENV, "4")
    assert decompress_chunk("zstd", frame, n) == b"\0" * n
    monkeypatch.setenv(CHUNK_LIMIT_ENV, "lots")
    with pytest.raises(LogError, match="BW_MCAP_CHUNK_LIMIT_MB: expected a size in MiB"):
        chunk_limit()
    monkeypatch.delenv(CHUNK_LIMIT_ENV)
    assert chunk_limit() == 64 << 20


def test_no_module_reads_mcap_around_the_bounded_reader():
    """Every MCAP read goes through stack.record.reading (which bounds decompression): no other module
    imports the mcap library's readers."""
    import ast
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    offenders = []
    for path in sorted(p for d in ("stack", "sim") for p in (root / d).rglob("*.py")):
        if path.name == "reading.py" and path.parent.name == "record":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module in ("mcap.reader", "mcap.stream_reader"):
                offenders.append(f"{path.relative_to(root)}:{node.lineno}")
    assert not offenders


LOG_TOOLS = [
    ["log", "info"],
    ["log", "info", "--verify"],
    ["log", "recover", "-o", "{tmp}/out.mcap"],
    ["log", "plot", "-o", "{tmp}/out.png"],
    ["log", "export", "--ros2", "-o", "{tmp}/ros2"],
    ["log", "compare", "{log}"],
    ["replay", "--rate", "0", "--no-keys"],
    ["train", "--classes", "dirt,vegetation", "-o", "{tmp}/model.pt"],
]


def _peak_rss_run(argv: list[str], tmp_path) -> tuple[int, str, float]:
    """(exit code, stderr, peak RSS in MB) of one command, its memory measured alone (in a fresh parent) and
    capped at 2 GiB of address space, so that a reader without a bound fails instead of taking the machine."""
    wrapper = (
        "import resource, subprocess, sys\n"
        "def cap():\n"
        "    resource.setrlimit(resource.RLIMIT_AS, (2 << 30, 2 << 30))\n"
        "r = subprocess.run(sys.argv[1:], preexec_fn=cap, capture_output=True, text=True, timeout=120)\n"
        "sys.stderr.write(r.stderr)\n"
        "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024)\n"
        "sys.exit(r.returncode)\n"
    )
    run = subprocess.run(
        [sys.executable, "-c", wrapper, sys.executable, "-m", "stack.cli", *argv],
        capture_output=True,
        text=True,
        timeout=150,
        cwd=tmp_path,
    )
    return run.returncode, run.stderr, float(run.stdout.strip().splitlines()[-1])


@pytest.mark.slow
@pytest.mark.parametrize("tool", LOG_TOOLS, ids=lambda t: " ".join(w for w in t if not w.startswith(("{", "-o"))))
def test_log_tools_on_a_4_gib_zstd_bomb_end_in_one_line_within_512_mb(tool, tmp_path):
    """The issue's 131 KB file: a zstd chunk whose frame declares 4 GiB of zeros."""
    log = write_chunk_log(tmp_path / "bomb.mcap", "zstd", zstd_zeros_frame(4 << 30), 4096)
    assert log.stat().st_size < 140_000
    argv = [w.format(tmp=tmp_path, log=log) for w in tool]
    code, err, peak_mb = _peak_rss_run(
        [*argv[:2], str(log), *argv[2:]] if argv[0] == "log" else [argv[0], str(log), *argv[1:]], tmp_path
    )
    lines = [line for line in err.strip().splitlines() if line.strip()]
    # (`--verify` is a report: it reads what it can and exits 1 when it found problems)
    assert code == (1 if "--verify" in argv else 2) and "Traceback" not in err, (code, err)
    if argv[0] == "train":  # train reports the damaged tail (it keeps what it read before it), then its counts
        assert "chunk limit" in lines[0] and lines[-1].startswith("bushwhack train: no usable samples"), lines
    else:
        assert len(lines) == 1 and "bomb.mcap" in lines[0] and "chunk limit" in lines[0], lines
    assert peak_mb <= 512, peak_mb


# ----- YAML and world bombs: limits are checked before anything is built ------------------------------------
def _laughs(levels: int = 9) -> str:
    lines = ['a0: &a0 ["lol","lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    lines += [f"a{i}: &a{i} [" + ",".join([f"*a{i - 1}"] * 10) + "]" for i in range(1, levels + 1)]
    return "\n".join([*lines, f"modules: *a{levels}", ""])


def test_yaml_bombs_are_refused_in_one_line_before_they_are_built(tmp_path):
    from stack.config import ConfigError, load_yaml
    from stack.launcher.spec import load_launch
    from stack.security.policy import load as load_policy

    laughs = tmp_path / "laughs.yaml"
    laughs.write_text(_laughs())  # 10^9 strings once its aliases are expanded
    deep = tmp_path / "deep.yaml"
    deep.write_text("name: deep\nmodules: " + "[" * 100_000 + "]" * 100_000 + "\n")
    for load in (load_yaml, load_launch, load_policy):
        with pytest.raises(ConfigError, match=r"laughs.yaml:6: YAML too large: over 1000000 values"):
            load(laughs)
        with pytest.raises(ConfigError, match=r"deep.yaml:2: YAML nested deeper than 64 levels"):
            load(deep)
    # a file with a few aliases, as a launch file may share a block, still loads
    shared = tmp_path / "shared.yaml"
    shared.write_text(_laughs(levels=2))
    assert len(load_yaml(shared)["modules"]) == 10


def test_bushwhack_launch_on_yaml_bombs_exits_2_in_one_line(tmp_path):
    (tmp_path / "laughs.yaml").write_text(_laughs())
    (tmp_path / "deep.yaml").write_text("name: deep\nmodules: " + "[" * 100_000 + "]" * 100_000 + "\n")
    for name in ("laughs.yaml", "deep.yaml"):
        run = subprocess.run(
            [sys.executable, "-m", "stack.cli", "launch", str(tmp_path / name), "--check"],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert run.returncode == 2 and "Traceback" not in run.stderr, run.stderr
        assert f"{name}:" in run.stderr.splitlines()[0] and "YAML" in run.stderr.splitlines()[0], run.stderr


@pytest.mark.parametrize(
    ("size", "ground", "terrain", "density", "field"),
    [
        ((1e9, 1e9), 0.5, 1.0, 0.1, "ground.resolution"),  # 10^18 cells
        ((40000.0, 25000.0), 1.0, 1.0, 0.0, "ground.resolution"),  # 10^9 cells
        ((1000.0, 1000.0), 1.0, 0.01, 0.0, "terrain.resolution"),
        ((1000.0, 1000.0), 1.0, 1.0, 1e6, "bushes.density"),
    ],
)
def test_world_sizes_are_refused_before_anything_is_allocated(size, ground, terrain, density, field):
    import dataclasses

    from sim.config import load_world_config
    from sim.world import World
    from stack.config import ConfigError

    cfg = load_world_config("worlds/default.yaml")
    huge = dataclasses.replace(
        cfg,
        size=size,
        areas={"train": (0.0, 0.0, 55.0, 60.0), "test": (64.0, 0.0, 120.0, 60.0)},
        ground=dataclasses.replace(cfg.ground, resolution=ground, regions=[]),
        terrain=dataclasses.replace(cfg.terrain, resolution=terrain),
        bushes=dataclasses.replace(cfg.bushes, density=density),
    )
    with pytest.raises(ConfigError, match=rf"field '{field}': .*over the limit of") as e:
        World(huge, seed=0)
    assert "\n" not in str(e.value)


# ----- a simulator reset from the network -------------------------------------------------------------------
def test_sim_reset_refuses_starts_outside_the_world_and_insane_seeds_and_keeps_running(robot):
    import threading

    from sim.node import SimNode

    sim = SimNode(robot=robot, overrides={"mode": "freerun"})
    thread = threading.Thread(target=sim.run, daemon=True)
    thread.start()
    try:
        with GraphClient(robot) as c:
            for request, reason in (
                ({"start": [1e308, 0.0, 0.0]}, "start: [1e+308, 0.0, 0.0] lies outside the world [0, 120] x [0, 60]"),
                ({"start": [-0.5, 30.0, 0.0]}, "lies outside the world"),
                ({"start": [60.0, 60.5, 0.0]}, "lies outside the world"),
                ({"start": [30.0, 30.0, 1e308]}, None),  # a yaw is any finite angle
                ({"seed": math.inf}, "seed: expected an integer in [0, 2^63)"),
                ({"seed": -1}, "seed: expected an integer"),
                ({"seed": 2**64}, "seed: expected an integer"),
                ({"start": [30.0, 30.0, math.nan]}, "finite numbers"),
            ):
                reply = c.call("sim", "reset", request, 10.0)
                if reason is None:
                    assert reply["ok"], (request, reply)
                else:
                    assert not reply["ok"] and reason in reply["error"], (request, reply)
            tick = sim.tick
            assert wait_until(lambda: sim.tick > tick, 10), "the simulator stopped stepping"
            good = c.call("sim", "reset", {"seed": 3, "start": [120.0, 0.0, 0.0]}, 10.0)  # the world's corner
            assert good["ok"] and good["seed"] == 3, good
    finally:
        sim.stop()
        thread.join(5)
        sim.close()


# ----- forged lockstep traffic (in one process, on the in-memory transport: the coordinator's ticks) --------
def test_a_forged_upstream_ack_ahead_of_the_clock_does_not_break_the_after_ordering():
    """One ack on mapping/ack for tick + 999 per tick, from another process: the downstream must still
    handle every tick only after the real upstream's output for it (before, it took the forged ack as
    mapping being done for the next ~1000 ticks)."""
    import threading

    from stack.runtime.lockstep import LockstepCoordinator
    from stack.runtime.memory_transport import MemoryBus
    from tests.fakes import PATIENT_S, Downstream, Sim, Upstream

    bus = MemoryBus()
    up = Upstream("mapping", robot="r", lockstep=True, transport=bus.session())
    down = Downstream("speedmap", robot="r", lockstep=True, after=["mapping"], transport=bus.session())
    sim = Sim("sim", robot="r", transport=bus.session())
    forger = bus.session().publisher("bw/r/mapping/ack", encoding_for("bushwhack.TickAck"))  # not mapping's own
    try:
        with Spinning(up, down):
            coord = LockstepCoordinator(sim, timeout_s=PATIENT_S, names=["mapping", "speedmap"])
            assert coord.wait_for_participants(["mapping", "speedmap"], PATIENT_S) == []
            for tick in range(1, 6):
                up.gate, up.entered = threading.Event(), threading.Event()
                result: dict = {}
                thread = threading.Thread(
                    target=lambda t=tick, out=result: out.setdefault("late", coord.tick(t, t * 50_000_000))
                )
                thread.start()
                assert up.entered.wait(PATIENT_S)  # the real upstream is busy with the tick: no ack yet
                rejected = down.stats().get("mapping/ack", {}).get("rejected", 0)
                forged = bw.TickAck(tick=tick + 999, node="mapping", stamp_ns=(tick + 999) * 50_000_000)
                forger.put(forged.SerializeToString(), attachment=pack_header(0, tick, 0xF0))
                assert wait_until(lambda r=rejected: down.stats()["mapping/ack"]["rejected"] > r, PATIENT_S)
                up.gate.set()
                thread.join(PATIENT_S)
                assert result["late"] == []
        assert down.ticks_with_input == [(t, str(t)) for t in range(1, 6)], "a tick ran before its upstream"
        assert down.stats()["mapping/ack"]["rejected"] == 5
    finally:
        forger.undeclare()
        sim.close()


def test_a_lockstep_token_of_a_name_the_launch_does_not_name_is_not_waited_for(monkeypatch):
    """A plain process holding bw/<robot>/@lockstep/ghost: the clock waited 10 s per tick for it."""
    from stack.runtime.lockstep import ENV_LOCKSTEP_NAMES, LockstepCoordinator
    from stack.runtime.memory_transport import MemoryBus
    from tests.fakes import PATIENT_S, Sim, Upstream

    monkeypatch.setenv(ENV_LOCKSTEP_NAMES, "mapping")  # as the launcher sets it: its lockstep modules
    bus = MemoryBus()
    up = Upstream("mapping", robot="r", lockstep=True, transport=bus.session())
    sim = Sim("sim", robot="r", transport=bus.session())
    ghost = Node("ghostly", robot="r", transport=bus.session())
    token = ghost.transport.token("bw/r/@lockstep/ghost")
    try:
        with Spinning(up):
            coord = LockstepCoordinator(sim, timeout_s=PATIENT_S)
            assert coord.wait_for_participants(["mapping"], PATIENT_S) == []
            for tick in range(1, 4):
                assert coord.tick(tick, tick * 50_000_000) == []
            assert coord.participants() == {"mapping"} and coord.ignored == {"ghost"}
            assert coord.late == {} and up.handled == [1, 2, 3]
    finally:
        token.undeclare()
        ghost.close()
        sim.close()


def test_giving_up_a_forged_announcement_waives_only_that_sequence_number():
    """A forged mapping/ack announcing semantic_map seq +99,999: its tick is handled without it after
    LOST_INPUT_S, and from then on later real messages were counted as seen before they arrived."""
    from stack.runtime.arrivals import Arrivals
    from stack.runtime.guards import SeqGuard

    arrivals = Arrivals(SeqGuard(), lambda pattern, key: False)
    key, pid = "bw/r/mapping/semantic_map", 7
    arrivals.subscribed(key)
    seq = bw.PublishedSeq  # (key, seq) as a clock or ack carries it
    arrivals.handled((key, pid), 41)
    forged = [seq(key=key, seq=41 + 99_999)]
    assert not arrivals.has_seen(pid, forged)
    arrivals.give_up(pid, forged)  # its tick was handled without it
    assert arrivals.has_seen(pid, forged), "the same announcement again is not waited for once more"
    assert not arrivals.has_seen(pid, [seq(key=key, seq=42)]), "the next real message is still waited for"
    arrivals.handled((key, pid), 42)
    assert arrivals.has_seen(pid, [seq(key=key, seq=42)])
