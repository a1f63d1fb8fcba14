"""Semantic mapping: pure rolling-grid fusion core (no middleware); its message contract is stack.msgs.layers."""

from stack.mapping.config import GridConfig, MappingConfig, MappingNodeConfig, load_mapping_config
from stack.mapping.grid import FuseStats, MappingCounters, SemanticGrid

__all__ = [
    "FuseStats",
    "GridConfig",
    "MappingConfig",
    "MappingCounters",
    "MappingNodeConfig",
    "SemanticGrid",
    "load_mapping_config",
]
