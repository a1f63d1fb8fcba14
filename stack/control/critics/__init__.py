"""MPPI critics: cost terms as small objects that own their parameters and precomputed state.

As in Nav2's MPPI controller, each critic is one class in one file of this package, registered by name
with `@register`; the config names the critics and their weights (`mppi.critics: {name: weight}`) and
optionally their parameters (`mppi.critic_params: {name: {field: value}}`, parsed into the critic's own
`Params` dataclass, so a bad field fails at start naming `critic_params.<name>.<field>`). Adding a
critic is one new file here: the registry imports every module of the package.

A critic sees:
  - `reads_layers`: the extra map layers it needs (e.g. 'stall_hazard'); the node decodes only those;
  - `update(inputs)` whenever the map or the goal changes (`PlanningInputs`: the speed map lookup, the
    raw layers the speed-map module sent, the goal): rebuild or invalidate precomputed state here;
  - `cost(batch)` for every batch of rollouts (`stack.control.costs.RolloutBatch`) → (N,) tensor,
    already multiplied by the critic's weight.
"""

from __future__ import annotations

import dataclasses
import importlib
import pkgutil
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
import torch

from stack.config import ConfigError, from_dict


@dataclass
class NoParams:
    """A critic without parameters of its own."""


@dataclass
class PlanningInputs:
    """What the controller currently knows besides the rollouts: the map (with any extra layers) and goal."""

    speed_map: Any  # stack.control.costs.SpeedMapLookup
    layers: np.ndarray  # K×H×W risk-adjusted speed (m/s; negative = unknown)
    origin_xy: tuple[float, float]
    resolution: float  # m per cell
    s_max: float  # m/s, top of the commanded-speed layers
    goal: tuple[float, float] | None = None
    extra_layers: dict[str, np.ndarray] = field(default_factory=dict)  # e.g. 'stall_hazard': K×H×W per m


class Critic:
    """Base class: weight + parameters; override `cost` (and `update` if the critic keeps state)."""

    name: ClassVar[str] = ""
    Params: ClassVar[type] = NoParams
    reads_layers: ClassVar[tuple[str, ...]] = ()  # the PlanningInputs.extra_layers it needs (the rest are not decoded)

    def __init__(self, weight: float, params: Any, mppi: Any, dtype: torch.dtype, device: torch.device):
        self.weight = float(weight)
        self.params = params
        self.mppi = mppi  # the MppiConfig (dt, goal tolerance, s_default, ...)
        self.dtype, self.device = dtype, device

    def update(self, inputs: PlanningInputs) -> None:
        """A new map or goal: rebuild precomputed state (default: none)."""

    def cost(self, batch: Any) -> torch.Tensor:
        raise NotImplementedError


CRITICS: dict[str, type[Critic]] = {}


def register(cls: type[Critic]) -> type[Critic]:
    """Class decorator: make a critic known under `cls.name`."""
    if not cls.name or cls.name in CRITICS:
        raise ValueError(f"critic name {cls.name!r} is empty or registered twice")
    CRITICS[cls.name] = cls
    return cls


def _load_all() -> dict[str, type[Critic]]:
    """Import every module of this package (each registers its critics)."""
    for info in pkgutil.iter_modules(__path__):
        importlib.import_module(f"{__name__}.{info.name}")
    return CRITICS


def known_critics() -> dict[str, type[Critic]]:
    """name → critic class, for every critic in the package."""
    return _load_all()


def parse_params(name: str, data: dict | None) -> Any:
    """A critic's `critic_params` entry → its Params dataclass (ConfigError names the field)."""
    cls = known_critics()[name].Params
    try:
        return from_dict(cls, data or {}, prefix=f"critic_params.{name}.")
    except ConfigError:
        raise
    except (TypeError, ValueError) as e:
        raise ConfigError(str(e), field=f"critic_params.{name}") from None


class CriticSet:
    """The configured critics (weight ≠ 0) of one controller; their summed cost over a batch."""

    def __init__(self, mppi: Any, dtype: torch.dtype = torch.float32, device: str | torch.device = "cpu"):
        registry = known_critics()
        self.critics: list[Critic] = []
        for name, weight in mppi.critics.items():
            if weight == 0.0:
                continue
            params = parse_params(name, mppi.critic_params.get(name))
            self.critics.append(registry[name](weight, params, mppi, dtype, torch.device(device)))

    @classmethod
    def from_weights(
        cls, weights: dict[str, float], mppi: Any | None = None, dtype: torch.dtype = torch.float32
    ) -> CriticSet:
        """Critics from a {name: weight} table (tests, benchmarks) on an otherwise default config."""
        from stack.control.config import MppiConfig

        base = mppi or MppiConfig()
        return cls(dataclasses.replace(base, critics=dict(weights)), dtype)

    def __iter__(self):
        return iter(self.critics)

    def layers_read(self) -> frozenset[str]:
        """Names of the extra map layers that some critic of the set reads (weight ≠ 0)."""
        return frozenset(layer for critic in self.critics for layer in critic.reads_layers)

    def get(self, name: str) -> Critic | None:
        return next((c for c in self.critics if c.name == name), None)

    def update(self, inputs: PlanningInputs) -> None:
        for critic in self.critics:
            critic.update(inputs)

    def cost(self, batch: Any) -> torch.Tensor:
        """Σ critics → (N,)."""
        total = torch.zeros(batch.wheels.shape[0], dtype=batch.wheels.dtype, device=batch.wheels.device)
        for critic in self.critics:
            total += critic.cost(batch)
        return total
