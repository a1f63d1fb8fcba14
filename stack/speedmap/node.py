"""Speed-map module: semantic grid (mapping/semantic_map) → K-layer risk-adjusted speed map
(speedmap/speed_map, foxglove.Grid with one FLOAT32 field per commanded-speed layer, plus a UINT8
"ood" field when out-of-distribution terrain handling is on and something can be OOD) and, on
request, the full K×H×W×B distribution map.

Thin adapter over stack.speedmap.mapbuilder.SpeedMapBuilder (map), stack.speedmap.ood (classes by
name, training support), stack.speedmap.adaptation (Dirichlet posteriors of the PMFs, `adaptation`) and
stack.speedmap.online_beta (β from speed surprise). Both learn from speed samples the robot senses:
the command (control/wheel_cmd), the class of the map cell under the estimated pose and the
estimator's speed (estimation/state) — not the simulator's sim/speed. β, α,
the unknown-cell value, the OOD policy, online β and the model file are runtime parameters: a change
applies to the next map; a new model file is loaded and checked before it replaces the old one (a bad
file is refused and the old model stays). Online β changes β through set_param (source "auto"), so
every change is a ParamEvent on speedmap/param_event; in lockstep it updates once per tick.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from stack.config import ConfigError, load_vehicle_geometry
from stack.msgs import bushwhack_pb2 as bw
from stack.msgs.checks import InsaneMessage, check_int_stamp, stamp_ns
from stack.msgs.layers import (
    STALL_MEMORY_FIELD,
    msg_to_semantic_grid_and_extras,
    speed_map_from_table,
    speed_map_to_msg,
)
from stack.msgs.trialtime import TrialSeconds
from stack.runtime.main import node_main
from stack.runtime.node import Node, Received
from stack.speedmap.adaptation import DirichletAdaptation
from stack.speedmap.config import MapConfig
from stack.speedmap.mapbuilder import SpeedMapBuilder
from stack.speedmap.model import ModelFileError, SpeedModel
from stack.speedmap.online_beta import OnlineBeta
from stack.speedmap.ood import ClassMapping, fallback_layers, low_support, map_classes, unseen_classes


class SpeedMapNode(Node):
    module = "speedmap"
    Params = MapConfig
    params_section = "map"

    @classmethod
    def start_problems(cls, params: Any, name: str) -> list[str]:
        if not params.model_path:
            return [
                f"no model file given: in a launch --set {name}.model_path=logs/model.pt, for the node alone "
                "--set model_path=logs/model.pt (`bushwhack demo` trains logs/demo/model.pt, `bushwhack train` "
                "any other)"
            ]
        if not Path(params.model_path).is_file():
            return [
                f"model_path: {params.model_path}: no such file (`bushwhack demo` writes logs/demo/model.pt, "
                f"`bushwhack train LOG -o {params.model_path}` trains one)"
            ]
        return []

    def setup(self) -> None:
        problems = self.start_problems(self.p, self.name)
        if problems:
            raise ConfigError(problems[0], field="map.model_path")
        try:
            model = SpeedModel.load(self.p.model_path)
        except ModelFileError as e:
            raise ConfigError(str(e), field="map.model_path") from None
        self.builder = SpeedMapBuilder(model, self.p.alpha, self.p.beta, self.p.num_layers, self.p.unknown_value)
        self.online = OnlineBeta(
            self.p.online_beta, self.builder.pmf_table(), self.builder.edges, model.s_max, self.p.beta
        )
        try:
            self.apply_ood_policy()
        except ValueError as e:
            raise ConfigError(str(e), field="map.ood.unseen_as") from None
        self.adaptation = DirichletAdaptation(
            self.p.adaptation, self.builder.model_pmf_table(), self.builder.edges, model.s_max
        )
        self.start_adaptation()
        self.geometry = load_vehicle_geometry()
        self.pending: tuple | None = None
        self.pending_probs: np.ndarray | None = (
            None  # the pending map's posterior in model order (input: probabilities)
        )
        self.bad_maps = 0
        self.samples: list[tuple[float, float, float, int, float]] = []
        self.seconds = TrialSeconds()  # sample times as the trial's seconds (stack/msgs/trialtime.py)
        self.wheel_cmd: tuple[float, float] | None = None  # the command being driven (rad/s)
        self.class_grid: tuple | None = None  # (table columns H×W, origin, resolution)
        self.map_pub = self.publisher("speed_map")
        self.dist_pub = self.publisher("speed_distribution")
        self.risk_pub = self.publisher("risk")
        self.subscribe("mapping/semantic_map", self.on_semantic_map)
        self.subscribe("estimation/state", self.on_estimator_state)  # speed samples from what the robot senses
        self.subscribe("control/wheel_cmd", self.on_wheel_cmd)
        self.service("reset", self.on_reset)

    TRIAL_PARAMS = ("model_path", "alpha", "beta", "online_beta.enabled", "adaptation.enabled")

    def on_reset(self, request: dict) -> dict:
        """A new trial: {model_path, alpha, beta, online_beta.enabled, adaptation.enabled} where given (changed
        ones only, as parameter events), then the online-β rule and the Dirichlet posteriors start afresh and
        nothing pending is kept."""
        unknown = sorted(set(request) - set(self.TRIAL_PARAMS))
        if unknown:
            return {"ok": False, "error": f"reset takes {list(self.TRIAL_PARAMS)}, not {unknown}"}
        for name in self.TRIAL_PARAMS:
            if name in request and request[name] != self.params.get(name):
                ok, reason = self.set_param(name, request[name], source="trial")
                if not ok:
                    return {"ok": False, "error": reason}
        self.online = OnlineBeta(
            self.p.online_beta, self.builder.pmf_table(), self.builder.edges, self.builder.model.s_max, self.p.beta
        )
        self.apply_ood_policy()
        self.start_adaptation()
        self.pending = self.pending_probs = None
        self.samples.clear()
        self.seconds.reset()
        self.wheel_cmd = self.class_grid = None
        return {"ok": True, "beta": self.p.beta, "alpha": self.p.alpha}

    def start_adaptation(self) -> None:
        """The Dirichlet posteriors start from the model's PMFs (adaptation on) or the map uses the network."""
        self.adaptation.config = self.p.adaptation
        self.adaptation.set_prior(self.builder.model_pmf_table())
        self.builder.set_adapted_pmfs(self.adaptation.predictive() if self.p.adaptation.enabled else None)

    # ----- out-of-distribution policy --------------------------------------------------------------
    def apply_ood_policy(self) -> None:
        """Training support → builder (fallback entries) and online β (usable pairs); ValueError if
        ood.unseen_as is not a model class."""
        model, cfg = self.builder.model, self.p.ood
        k, c = self.builder.num_layers, model.num_classes
        map_classes([], model.class_names, self.builder.ood_column, unseen_as=cfg.unseen_as)  # checks unseen_as
        if cfg.enabled:
            never = unseen_classes(model.training, model.class_names)
            low = low_support(model.training, c, k, model.s_max, cfg.min_samples)
            if cfg.min_samples > 0 and low is None:
                self.warn(
                    "support",
                    f"model {self.p.model_path} has no training summary: "
                    "support check off (unseen classes are still OOD)",
                )
            if never:
                unused = np.isin(np.array(model.class_names), never)[None, :].repeat(k, 0)
                low = unused if low is None else low | unused
        else:
            never, low = [], None
        self.never_seen = never
        fallback = fallback_layers(cfg.fallback_speed, self.p.unknown_value, self.builder.commanded_speeds)
        self.builder.set_ood(low, None if cfg.fallback_speed is None else fallback)
        self.online.set_model(self.builder.pmf_table(), self.builder.edges, model.s_max, None if low is None else ~low)
        self.class_maps: dict[tuple[str, ...], ClassMapping] = {}

    def class_mapping(self, names: list[str]) -> ClassMapping:
        """Map classes → table columns by name (cached per class list; logged once per list)."""
        key = tuple(names)
        mapping = self.class_maps.get(key)
        if mapping is None:
            cfg = self.p.ood
            mapping = map_classes(
                names,
                self.builder.class_names,
                self.builder.ood_column,
                enabled=cfg.enabled,
                unseen_as=cfg.unseen_as,
                never_seen=self.never_seen,
            )
            self.class_maps[key] = mapping
            if mapping.ood_names:
                self.log.info(
                    "semantic map classes %s are out of distribution for the model %s: fallback %s",
                    list(mapping.ood_names),
                    list(self.builder.class_names),
                    "unknown" if cfg.fallback_speed is None else f"{cfg.fallback_speed} m/s",
                )
            if mapping.aliased:
                self.log.info(
                    "semantic map classes %s are unknown to the model; OOD handling is off: read as %s",
                    list(mapping.aliased),
                    cfg.unseen_as or self.builder.class_names[0],
                )
        return mapping

    def ood_field_wanted(self, mapping: ClassMapping) -> bool:
        low = self.builder.low_support
        return self.p.ood.enabled and (bool(mapping.ood_names) or (low is not None and bool(low.any())))

    # ----- inputs ----------------------------------------------------------------------------------
    def on_semantic_map(self, msg, info: Received) -> None:
        try:
            stamp = stamp_ns(msg.timestamp, "semantic map timestamp")
            labels, probs, names, origin, resolution, extras = msg_to_semantic_grid_and_extras(msg)
            if probs.size and not (np.isfinite(probs).all() and probs.min() >= 0 and probs.max() <= 1 + 1e-6):
                raise InsaneMessage("semantic map probabilities must be finite and in [0, 1]")
            mapping = self.class_mapping(list(names))
            blocked = None
            if STALL_MEMORY_FIELD in extras:
                memory = extras[STALL_MEMORY_FIELD]
                if not np.isfinite(memory).all():
                    raise InsaneMessage(f"semantic map {STALL_MEMORY_FIELD} must be finite")
                blocked = memory >= self.p.stall_memory_threshold
        except ValueError:
            self.bad_maps += 1
            raise  # counted and logged (once per period) as a rejection on the topic
        self.pending = (stamp, labels, mapping, origin, resolution, blocked)
        self.pending_probs = self.model_probabilities(probs, names, mapping)
        lut = np.append(np.asarray(mapping.lut, np.int64), self.builder.model.num_classes)  # −1 → unknown
        self.class_grid = (
            lut[np.where((labels >= 0) & (labels < len(mapping.lut)), labels, len(mapping.lut))],
            origin,
            resolution,
        )
        if not self.lockstep:
            self.publish_pending()

    def on_wheel_cmd(self, msg: bw.WheelCommand, info: Received) -> None:
        if not (math.isfinite(msg.left) and math.isfinite(msg.right)):
            raise InsaneMessage("wheel command must be finite")
        self.wheel_cmd = (msg.left, msg.right)

    def on_estimator_state(self, msg: bw.EstimatorState, info: Received) -> None:
        """One speed sample: (commanded speed, class of the map cell under the estimated pose, estimated speed)."""
        if not (self.p.online_beta.enabled or self.p.adaptation.enabled) or self.wheel_cmd is None:
            return
        check_int_stamp(msg.stamp_ns)
        if not all(math.isfinite(v) and abs(v) < 1e6 for v in (msg.x, msg.y, msg.forward_speed)):
            raise InsaneMessage("estimator state: x, y and forward_speed must be finite")
        r, track = self.geometry.wheel_radius, self.geometry.track_width
        left, right = self.wheel_cmd
        self.samples.append(
            (
                self.seconds(msg.stamp_ns),
                r * (left + right) / 2.0,
                msg.forward_speed,
                self.class_under(msg.x, msg.y),
                r * (right - left) / track,
            )
        )
        if not self.lockstep:
            self.update_beta()

    def class_under(self, x: float, y: float) -> int:
        """Model class column of the map cell at odom (x, y): 0..C−1 known, C a class the model never saw,
        −1 unknown (no map yet, off the map, unobserved)."""
        if self.class_grid is None:
            return -1
        columns, origin, resolution = self.class_grid
        col, row = math.floor((x - origin[0]) / resolution), math.floor((y - origin[1]) / resolution)
        if not (0 <= row < columns.shape[0] and 0 <= col < columns.shape[1]):
            return -1
        column = int(columns[row, col])
        c = self.builder.model.num_classes
        return column if column < c else (c if column == self.builder.ood_column else -1)

    def on_tick(self, tick: int, stamp_ns: int) -> None:
        self.update_beta()
        self.publish_pending()

    # ----- online β ----------------------------------------------------------------------------------
    def update_beta(self) -> None:
        """Feed the buffered speed samples to the rule; set β (a ParamEvent, source "auto") if it moved."""
        if not self.samples:
            return
        t, cmd, real, cls, yaw = (np.array(col) for col in zip(*self.samples))
        self.samples.clear()
        if self.p.adaptation.enabled and self.adaptation.update(t, cmd, real, cls, yaw):
            self.builder.set_adapted_pmfs(self.adaptation.predictive())
        if not self.p.online_beta.enabled:
            return
        known = np.where(cls < self.builder.model.num_classes, cls, -1)  # the rule compares known classes only
        self.online.update(t, cmd, real, known, yaw)
        cfg, new, current = self.p.online_beta, round(self.online.beta, 4), self.p.beta
        at_bound = new in (round(cfg.beta_min, 4), round(cfg.beta_max, 4))
        if abs(new - current) >= cfg.step or (at_bound and new != current):
            ok, reason = self.set_param("beta", new, source="auto")
            if not ok:
                self.warn("online_beta", f"online beta: could not set beta {new}: {reason}")

    # ----- output ------------------------------------------------------------------------------------
    def model_probabilities(self, probs: np.ndarray, names: list[str], mapping: ClassMapping) -> np.ndarray | None:
        """The map's class probabilities in the model's class order [C_model, H, W], when the speed map is
        built from them (`input: probabilities`): every map class is a class the model knows and no
        (class, layer) pair lacks support. Otherwise None, and the map is built from the labels (the OOD
        handling works on labels)."""
        c = self.builder.model.num_classes
        if self.p.input != "probabilities" or not probs.size or (mapping.lut >= c).any():
            return None
        low = self.builder.low_support
        if self.p.ood.enabled and low is not None and bool(low.any()):
            return None
        out = np.zeros((c, *probs.shape[1:]), dtype=np.float32)
        np.add.at(out, mapping.lut, probs)  # map class i → model column lut[i]
        return out

    def publish_pending(self) -> None:
        if self.pending is None:
            return
        stamp, labels, mapping, origin, resolution, blocked = self.pending
        probs, self.pending_probs = self.pending_probs, None
        self.pending = None
        if probs is not None:  # the exact mixture of the fused class posterior
            mixed = self.builder.build_mixture_map(probs, unknown_mask=labels < 0, blocked=blocked)
            msg = speed_map_to_msg(
                mixed.risk_map,
                self.builder.model.s_max,
                origin,
                resolution,
                stamp_ns=stamp,
                frame_id="odom",
                hazard=mixed.hazard if self.p.publish_hazard else None,
            )
        else:
            cells = self.builder.build_table_map(labels, class_lut=mapping.lut, blocked=blocked)
            msg = speed_map_from_table(
                cells.speeds,
                cells.index,
                self.builder.model.s_max,
                origin,
                resolution,
                cells.ood_codes if self.ood_field_wanted(mapping) else None,
                stamp_ns=stamp,
                frame_id="odom",
                hazard_table=cells.hazard if self.p.publish_hazard else None,
            )
        self.map_pub.publish(msg, stamp)
        self.risk_pub.publish(bw.RiskParams(stamp_ns=stamp, alpha=self.builder.alpha, beta=self.builder.beta), stamp)
        distribution = (
            self.builder.build_from_labels(labels, with_distribution=True, class_lut=mapping.lut).distribution
            if self.p.publish_distribution
            else None
        )
        if distribution is not None:
            k, h, w, b = distribution.shape
            self.dist_pub.publish(
                bw.SpeedDistributionMap(
                    stamp_ns=stamp,
                    frame_id="odom",
                    origin_x=origin[0],
                    origin_y=origin[1],
                    resolution=resolution,
                    width=w,
                    height=h,
                    layers=k,
                    bin_edges=list(map(float, self.builder.edges)),
                    pmf=distribution.astype(np.float32).tobytes(),
                    s_max=float(self.builder.model.s_max),
                ),
                stamp,
            )

    def on_param_change(self, name: str, old, new) -> None:
        group = name.split(".")[0]
        if name in ("alpha", "beta"):
            self.builder.set_risk(self.p.alpha, self.p.beta)
            if name == "beta":
                self.online.set_beta(new)  # an operator's β is the rule's new starting point
        elif name == "unknown_value":
            self.builder.set_unknown_value(new)
            self.apply_ood_policy()
        elif group == "online_beta":
            self.online.set_config(self.p.online_beta)
            self.samples.clear()
        elif group == "adaptation":
            self.start_adaptation()
        elif group == "ood":
            self.apply_ood_policy()  # a bad ood.unseen_as raises ValueError before changing anything
        elif name == "model_path":
            try:
                self.builder.load_model(new, expected_class_names=list(self.builder.class_names))
            except ModelFileError as e:
                raise ValueError(f"model_path: {e}") from None
            self.apply_ood_policy()
            self.start_adaptation()
        elif name == "num_layers":
            raise ValueError("num_layers cannot change while running (restart the module with --set)")


if __name__ == "__main__":
    sys.exit(node_main(SpeedMapNode))
