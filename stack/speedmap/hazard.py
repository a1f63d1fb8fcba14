"""Stall hazard λ(class, commanded speed): stalls per metre driven, learned from training logs.

Stalls come from the state estimator's detection (estimation/state: its stall_count steps up when the
wheels spin with the body stopped), never from simulator truth. Exposure is the distance the estimator
says the robot drove (|forward_speed|·Δt between its states), binned by the commanded speed and the
terrain class of the training tuples (sim/speed: the same labelled (command, class) stream the speed
PMFs are trained on). A stall is charged to the (class, commanded-speed bin) of the newest tuple before
it was declared.

With stalls a Poisson process in distance, the conjugate Gamma(a, b) prior gives the posterior mean

    λ = (stalls + prior_stalls) / (metres + prior_metres)

so a (class, speed) pair with little driving keeps a finite rate near prior_stalls / prior_metres
(default 0.5 stall per 500 m = 0.001 /m) instead of 0 or ∞, and one with much driving follows its data.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from google.protobuf.message import DecodeError
from mcap.records import Channel, Message, Schema

from stack.msgs.bushwhack_pb2 import EstimatorState, SpeedSample
from stack.record.reading import StreamReader

log = logging.getLogger(__name__)

STATE_TYPE = "bushwhack.EstimatorState"
SAMPLE_TYPE = "bushwhack.SpeedSample"
PRIOR_STALLS = 0.5
PRIOR_METRES = 500.0
MIN_COMMANDED_SPEED = 0.1  # m/s: below it (stopped, reversing) nothing is charged
MAX_STATE_GAP_S = 0.5  # s: a longer gap between estimator states adds no distance


@dataclass
class StallHazard:
    """Counts per (class, commanded-speed bin) and the rate they give (see the module docstring)."""

    class_names: list[str]
    commanded_speed_edges: list[float]  # [K+1] m/s
    metres: list[list[float]]  # [C][K] distance driven
    stalls: list[list[int]]  # [C][K] stalls detected
    prior_stalls: float = PRIOR_STALLS
    prior_metres: float = PRIOR_METRES
    sources: list[str] = field(default_factory=list)

    def rate(self) -> np.ndarray:
        """λ [C, K] in stalls per metre (Gamma posterior mean)."""
        return (np.asarray(self.stalls, float) + self.prior_stalls) / (
            np.asarray(self.metres, float) + self.prior_metres
        )

    def rate_at(self, commanded_speeds: np.ndarray) -> np.ndarray:
        """λ [C, K'] at the given commanded speeds (each in its bin; outside → the end bins)."""
        edges = np.asarray(self.commanded_speed_edges)
        bins = np.clip(np.searchsorted(edges, commanded_speeds, side="right") - 1, 0, len(edges) - 2)
        return self.rate()[:, bins]

    def to_dict(self) -> dict[str, Any]:
        return {
            "class_names": [str(c) for c in self.class_names],
            "commanded_speed_edges": [float(e) for e in self.commanded_speed_edges],
            "metres": [list(map(float, r)) for r in self.metres],
            "stalls": [list(map(int, r)) for r in self.stalls],
            "prior_stalls": float(self.prior_stalls),
            "prior_metres": float(self.prior_metres),
            "sources": list(self.sources),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> StallHazard:
        """From a model file's `stall_hazard` entry; ValueError says what is wrong."""
        try:
            hazard = cls(
                list(data["class_names"]),
                [float(e) for e in data["commanded_speed_edges"]],
                [[float(v) for v in row] for row in data["metres"]],
                [[int(v) for v in row] for row in data["stalls"]],
                float(data.get("prior_stalls", PRIOR_STALLS)),
                float(data.get("prior_metres", PRIOR_METRES)),
                list(data.get("sources", [])),
            )
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(f"stall_hazard: malformed ({type(e).__name__}: {e})") from None
        c, k = len(hazard.class_names), len(hazard.commanded_speed_edges) - 1
        if k < 1 or np.shape(hazard.metres) != (c, k) or np.shape(hazard.stalls) != (c, k):
            raise ValueError(f"stall_hazard: metres and stalls must be [{c}][{k}]")
        if (
            (np.asarray(hazard.metres) < 0).any()
            or (np.asarray(hazard.stalls) < 0).any()
            or not (hazard.prior_metres > 0 and hazard.prior_stalls > 0)
        ):
            raise ValueError("stall_hazard: counts must be >= 0 and the prior > 0")
        return hazard


def _read_log(path: Path) -> tuple[list[tuple[int, float, int, str]], list[tuple[int, float, int]]]:
    """(speed tuples (stamp, commanded, class, name), estimator states (stamp, forward speed, stall_count))."""
    schemas: dict[int, Schema] = {}
    kinds: dict[int, str] = {}
    samples: list[tuple[int, float, int, str]] = []
    states: list[tuple[int, float, int]] = []
    with path.open("rb") as f:
        try:
            for record in StreamReader(f).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    schema = schemas.get(record.schema_id)
                    name = schema.name if schema is not None else ""
                    if record.topic.endswith("/sim/speed") and name == SAMPLE_TYPE:
                        kinds[record.id] = "sample"
                    elif record.topic.endswith("/estimation/state") and name == STATE_TYPE:
                        kinds[record.id] = "state"
                elif isinstance(record, Message) and record.channel_id in kinds:
                    try:
                        if kinds[record.channel_id] == "sample":
                            s = SpeedSample.FromString(record.data)
                            samples.append(
                                (s.stamp_ns or record.log_time, s.commanded_speed, s.terrain_class, s.terrain_name)
                            )
                        else:
                            e = EstimatorState.FromString(record.data)
                            states.append((e.stamp_ns or record.log_time, e.forward_speed, e.stall_count))
                    except DecodeError:
                        continue
        except Exception as e:  # noqa: BLE001 - a damaged tail must not lose what was read
            log.warning("log %s: stopped reading at damaged data (%s)", path, e)
    return samples, states


def stall_hazard_from_logs(
    paths: Iterable[str | Path], class_names: Sequence[str], commanded_speed_edges: np.ndarray
) -> StallHazard | None:
    """Count metres and stalls per (class, commanded-speed bin) over the logs; None if no log has both
    estimator states and speed tuples (e.g. logs recorded without the estimator)."""
    names = list(class_names)
    edges = np.asarray(commanded_speed_edges, float)
    c, k = len(names), len(edges) - 1
    metres = np.zeros((c, k))
    stalls = np.zeros((c, k), np.int64)
    sources = []
    for path in map(Path, paths):
        samples, states = _read_log(path)
        if not samples or not states:
            continue
        sources.append(path.name)
        samples.sort(key=lambda s: s[0])
        states.sort(key=lambda s: s[0])
        sample_t = np.array([s[0] for s in samples], np.int64)
        cmd = np.array([s[1] for s in samples])
        cls = np.array(
            [names.index(s[3]) if s[3] in names else (s[2] if 0 <= s[2] < c and not s[3] else -1) for s in samples],
            np.int64,
        )
        state_t = np.array([s[0] for s in states], np.int64)
        speed = np.abs(np.array([s[1] for s in states]))
        count = np.array([s[2] for s in states], np.int64)
        # the newest speed tuple at or before each estimator state gives its (class, commanded bin)
        which = np.searchsorted(sample_t, state_t, side="right") - 1
        valid = which >= 0
        which = np.maximum(which, 0)
        state_cls, state_cmd = cls[which], cmd[which]
        bins = np.clip(np.searchsorted(edges, state_cmd, side="right") - 1, 0, k - 1)
        usable = valid & (state_cls >= 0) & (state_cmd >= MIN_COMMANDED_SPEED)
        dt = np.diff(state_t, prepend=state_t[0]) * 1e-9
        driven = np.where((dt > 0) & (dt <= MAX_STATE_GAP_S), speed * dt, 0.0)
        np.add.at(metres, (state_cls[usable], bins[usable]), driven[usable])
        new_stalls = np.diff(count, prepend=count[0]).clip(min=0)  # (a reset to 0 is no stall)
        hit = usable & (new_stalls > 0)
        np.add.at(stalls, (state_cls[hit], bins[hit]), new_stalls[hit])
    if not sources:
        return None
    return StallHazard(names, [float(e) for e in edges], metres.tolist(), stalls.tolist(), sources=sources)
