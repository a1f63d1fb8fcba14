"""Semantic mapping: pure rolling-grid fusion core (no middleware) and its foxglove.Grid encoding."""

from stack.mapping.config import GridConfig, MappingConfig, MappingNodeConfig, load_mapping_config
from stack.mapping.grid import FuseStats, MappingCounters, SemanticGrid
from stack.mapping.gridmsg import msg_to_semantic_grid, semantic_grid_to_msg

__all__ = [
    "FuseStats",
    "GridConfig",
    "MappingConfig",
    "MappingCounters",
    "MappingNodeConfig",
    "SemanticGrid",
    "load_mapping_config",
    "msg_to_semantic_grid",
    "semantic_grid_to_msg",
]
