"""Message types (protobuf) and the topic catalog. No middleware here: pure data."""

from stack.msgs.catalog import CATALOG, NODE_TOPICS, TopicSpec, key_expr, lookup_topic
from stack.msgs.types import encoding_for, file_descriptor_set, message_class, type_from_encoding

__all__ = [
    "CATALOG",
    "NODE_TOPICS",
    "TopicSpec",
    "encoding_for",
    "file_descriptor_set",
    "key_expr",
    "lookup_topic",
    "message_class",
    "type_from_encoding",
]
