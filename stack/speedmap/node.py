"""Speed-map module: semantic grid (mapping/semantic_map) → K-layer risk-adjusted speed map
(speedmap/speed_map, foxglove.Grid with one FLOAT32 field per commanded-speed layer) and, on request,
the full K×H×W×B distribution map.

Thin adapter over stack.speedmap.mapbuilder.SpeedMapBuilder. β, α, the unknown-cell value and the
model file are runtime parameters: a change applies to the next map; a new model file is loaded and
checked before it replaces the old one (a bad file is refused and the old model stays).
"""

from __future__ import annotations

import sys

import numpy as np

from stack.config import ConfigError
from stack.mapping.gridmsg import msg_to_semantic_grid
from stack.msgs import bushwhack_pb2 as bw
from stack.msgs.grid import grid_to_msg
from stack.runtime.main import node_main
from stack.runtime.node import Node, Received
from stack.speedmap.config import MapConfig
from stack.speedmap.mapbuilder import SpeedMapBuilder
from stack.speedmap.model import ModelFileError, SpeedModel


def layer_field_names(num_layers: int, s_max: float) -> list[str]:
    """'speed@0.00-0.50' …: each layer's commanded-speed range, so the map describes itself."""
    edges = np.linspace(0.0, s_max, num_layers + 1)
    return [f"speed@{lo:.2f}-{hi:.2f}" for lo, hi in zip(edges[:-1], edges[1:])]


def parse_layer_fields(names: list[str]) -> float:
    """s_max from the layer field names written by layer_field_names (ValueError if they are not)."""
    if not names or not all(n.startswith("speed@") for n in names):
        raise ValueError(f"fields {names} are not speed-map layers 'speed@LO-HI'")
    return float(names[-1].split("-")[-1])


class SpeedMapNode(Node):
    module = "speedmap"
    Params = MapConfig
    params_section = "map"

    def setup(self) -> None:
        if not self.p.model_path:
            raise ConfigError("no model file given (set model_path, e.g. --set model_path=logs/model.pt)",
                              field="map.model_path")
        try:
            model = SpeedModel.load(self.p.model_path)
        except ModelFileError as e:
            raise ConfigError(str(e), field="map.model_path") from None
        self.builder = SpeedMapBuilder(model, self.p.alpha, self.p.beta, self.p.num_layers, self.p.unknown_value)
        self.fields = layer_field_names(self.p.num_layers, model.s_max)
        self.pending: tuple | None = None
        self.bad_maps = 0
        self.map_pub = self.publisher("speed_map")
        self.dist_pub = self.publisher("speed_distribution")
        self.risk_pub = self.publisher("risk")
        self.subscribe("mapping/semantic_map", self.on_semantic_map)

    def on_semantic_map(self, msg, info: Received) -> None:
        try:
            labels, probs, names, origin, resolution = msg_to_semantic_grid(msg)
        except ValueError as e:
            self.bad_maps += 1
            self._warn.warn("grid", f"dropped semantic map: {e}")
            return
        if list(names) != list(self.builder.class_names):
            self.bad_maps += 1
            self._warn.warn("classes", f"semantic map classes {names} differ from the model's "
                            f"{list(self.builder.class_names)}: map dropped")
            return
        self.pending = (msg.timestamp.ToNanoseconds(), labels, origin, resolution)
        if not self.lockstep:
            self.publish_pending()

    def on_tick(self, tick: int, stamp_ns: int) -> None:
        self.publish_pending()

    def publish_pending(self) -> None:
        if self.pending is None:
            return
        stamp, labels, origin, resolution = self.pending
        self.pending = None
        result = self.builder.build_from_labels(labels, with_distribution=self.p.publish_distribution)
        fields = {name: result.risk_map[k] for k, name in enumerate(self.fields)}
        self.map_pub.publish(grid_to_msg(fields, origin, resolution, frame_id="odom", stamp_ns=stamp), stamp)
        self.risk_pub.publish(bw.RiskParams(stamp_ns=stamp, alpha=self.builder.alpha, beta=self.builder.beta), stamp)
        if self.p.publish_distribution and result.distribution is not None:
            k, h, w, b = result.distribution.shape
            self.dist_pub.publish(bw.SpeedDistributionMap(
                stamp_ns=stamp, frame_id="odom", origin_x=origin[0], origin_y=origin[1], resolution=resolution,
                width=w, height=h, layers=k, bin_edges=list(map(float, self.builder.edges)),
                pmf=result.distribution.astype(np.float32).tobytes(), s_max=float(self.builder.model.s_max)), stamp)

    def on_param_change(self, name: str, old, new) -> None:
        if name in ("alpha", "beta"):
            self.builder.set_risk(self.p.alpha, self.p.beta)
        elif name == "unknown_value":
            self.builder.set_unknown_value(new)
        elif name == "model_path":
            try:
                model = self.builder.load_model(new, expected_class_names=list(self.builder.class_names))
            except ModelFileError as e:
                raise ValueError(f"model_path: {e}") from None
            self.fields = layer_field_names(self.p.num_layers, model.s_max)
        elif name == "num_layers":
            raise ValueError("num_layers cannot change while running (restart the module with --set)")


if __name__ == "__main__":
    sys.exit(node_main(SpeedMapNode))
