"""The benchmark's perception conditions (`bushwhack experiment nav --perception ideal|realistic`).

Each is the launch overrides that switch the three modules together: what the simulator's semantic sensor
is, what the mapping fuses, and what the speed map reads of the semantic map.
  - realistic (the stack's default, configs/): the segmentation sensor (camera frustum + lidar views,
    occlusion, range-dependent correlated errors, class probabilities; sim/segmentation.py), fused into a
    per-cell class posterior, the speed map the exact mixture over that posterior;
  - ideal (the paper's setting): the true class of every cell of a 40 m square around the robot (the
    semantic patch), counted into the grid, the speed map from the most likely class per cell.
"""

from __future__ import annotations

PERCEPTION_SETS: dict[str, tuple[str, ...]] = {
    "realistic": (
        "sim.perception=realistic",
        "mapping.node.source=segmentation",
        "speedmap.input=probabilities",
        "mapping.node.diagnostics=true",  # map_accuracy and seen_fraction in every trial record
    ),
    "ideal": (
        "sim.perception=ideal",
        "mapping.node.source=patch",
        "speedmap.input=labels",
        "mapping.node.diagnostics=true",
    ),
}
DEFAULT_PERCEPTION = "realistic"
