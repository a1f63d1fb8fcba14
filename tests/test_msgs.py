"""Messages: the committed generated code is current, the catalog is consistent, schemas load."""

from __future__ import annotations

from pathlib import Path

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

from stack.msgs import CATALOG, NODE_TOPICS, file_descriptor_set, key_expr, lookup_topic, message_class
from stack.msgs.generate import MSGS_DIR, generate


def test_generated_code_is_not_stale(tmp_path: Path):
    for fresh in generate(tmp_path):
        committed = MSGS_DIR / fresh.name
        assert committed.exists(), f"{committed} missing: run python -m stack.msgs.generate"
        assert committed.read_text() == fresh.read_text(), (
            f"{committed.name} is stale: run python -m stack.msgs.generate and commit the result"
        )


def test_every_catalog_type_resolves_and_its_schema_loads_standalone():
    for spec in [*CATALOG.values(), *NODE_TOPICS.values()]:
        cls = message_class(spec.type)
        fds = descriptor_pb2.FileDescriptorSet.FromString(file_descriptor_set(cls))
        pool = descriptor_pool.DescriptorPool()
        for fd in fds.file:
            pool.Add(fd)
        rebuilt = message_factory.GetMessageClass(pool.FindMessageTypeByName(spec.type))
        assert rebuilt.DESCRIPTOR.full_name == spec.type


def test_keys_and_lookup():
    assert key_expr("warthog", "sim", "clock") == "bw/warthog/sim/clock"
    assert lookup_topic("control/wheel_cmd").actuator
    assert lookup_topic("mapping/status").type == "bushwhack.NodeStatus"
    assert not any(s.actuator for s in CATALOG.values() if s.path != "control/wheel_cmd")
