"""The speed-distribution model p_θ(s | s_cmd, o) and its self-describing model file.

Input: the terrain as a class one-hot (or class probabilities, C values) plus the commanded speed
divided by s_max; output: a softmax PMF over B equal speed bins on [0, s_max]. The network is the
paper's (two ReLU hidden layers of 64) unless configured otherwise.

Model file (``torch.save`` of a plain dict, loaded with ``weights_only=True``):

    format            "bushwhack.speedmap.model"
    format_version    FORMAT_VERSION
    class_names       [C] terrain class names, in input order
    bin_edges         [B+1] speed-bin edges, m/s (equal bins over [0, s_max])
    s_max             m/s
    hidden_sizes      hidden-layer widths
    input_encoding    "class_probs+commanded_speed/s_max"
    state_dict        network weights (torch tensors)
    training          training-data summary, {} if untrained: class_counts [C],
                      commanded_speed_edges [Kc+1], class_speed_counts [C][Kc] (samples per class and
                      commanded-speed bin, for out-of-distribution checks), sources (log names), seed,
                      num_train, num_val, train_nll, val_nll (nats), epochs, learning_rate,
                      batch_size, extraction {rules, counts}
    stall_hazard      optional (absent in older files): stalls per metre by (class, commanded speed),
                      learned from the estimator's stall detection in the training logs
                      (stack/speedmap/hazard.py: class_names, commanded_speed_edges, metres, stalls, prior)
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from stack.speedmap.hazard import StallHazard

FORMAT = "bushwhack.speedmap.model"
FORMAT_VERSION = 1
INPUT_ENCODING = "class_probs+commanded_speed/s_max"
_REQUIRED_KEYS = (
    "format",
    "format_version",
    "class_names",
    "bin_edges",
    "s_max",
    "hidden_sizes",
    "input_encoding",
    "state_dict",
    "training",
)


class ModelFileError(ValueError):
    """A model file that is missing, corrupt or does not match what the caller expects."""

    def __init__(self, path: str | Path, reason: str):
        self.path, self.reason = Path(path), reason
        super().__init__(f"model file {path}: {reason}")


@dataclass
class TrainingSummary:
    """What the model was trained on; a later OOD check compares map inputs with these counts."""

    class_counts: list[int] = field(default_factory=list)  # [C] samples per class
    commanded_speed_edges: list[float] = field(default_factory=list)  # [Kc+1] m/s
    class_speed_counts: list[list[int]] = field(default_factory=list)  # [C][Kc] per (class, cmd bin)
    sources: list[str] = field(default_factory=list)  # log file names
    seed: int | None = None
    num_train: int = 0
    num_val: int = 0
    train_nll: float | None = None
    val_nll: float | None = None
    epochs: int = 0
    learning_rate: float | None = None
    batch_size: int | None = None
    extraction: dict[str, Any] = field(default_factory=dict)  # data-set rules and drop counts

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainingSummary:
        known = {k: v for k, v in data.items() if k in cls.__dataclass_fields__}
        return cls(**known)


def bin_edges(s_max: float, num_bins: int) -> np.ndarray:
    """B+1 equal-width edges over [0, s_max]."""
    return np.linspace(0.0, s_max, num_bins + 1)


def layer_speeds(num_layers: int, s_max: float) -> np.ndarray:
    """Commanded speed of each of K layers: the centre (k − 0.5)/K · s_max of [(k−1)/K, k/K]·s_max."""
    return (np.arange(num_layers) + 0.5) / num_layers * s_max


class SpeedDistributionNet(nn.Module):
    """MLP: [class probs (C), s_cmd / s_max] → logits over B speed bins."""

    def __init__(self, num_classes: int, num_bins: int = 10, hidden_sizes: Sequence[int] = (64, 64)):
        super().__init__()
        layers: list[nn.Module] = []
        width = num_classes + 1
        for h in hidden_sizes:
            layers += [nn.Linear(width, h), nn.ReLU()]
            width = h
        layers.append(nn.Linear(width, num_bins))
        self.layers = nn.Sequential(*layers)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return self.layers(features)


class SpeedModel:
    """The network plus everything needed to use it correctly: class names, bins, s_max, provenance."""

    def __init__(
        self,
        class_names: Sequence[str],
        s_max: float = 5.0,
        num_bins: int = 10,
        hidden_sizes: Sequence[int] = (64, 64),
        net: SpeedDistributionNet | None = None,
        training: TrainingSummary | None = None,
        seed: int | None = None,
        stall_hazard: StallHazard | None = None,
    ):
        if len(class_names) < 1 or len(set(class_names)) != len(class_names):
            raise ValueError(f"class_names must be non-empty and unique, got {list(class_names)}")
        if not s_max > 0 or num_bins < 2:
            raise ValueError(f"need s_max > 0 and num_bins >= 2, got {s_max}, {num_bins}")
        self.class_names = tuple(str(c) for c in class_names)
        self.s_max = float(s_max)
        self.num_bins = int(num_bins)
        self.hidden_sizes = tuple(int(h) for h in hidden_sizes)
        self.edges = bin_edges(self.s_max, self.num_bins)
        if net is None:
            with torch.random.fork_rng(devices=[]):  # seeded init without touching the global RNG
                if seed is not None:
                    torch.manual_seed(seed)
                net = SpeedDistributionNet(len(self.class_names), self.num_bins, self.hidden_sizes)
        self.net = net.eval()
        self.training = training or TrainingSummary()
        if stall_hazard is not None and list(stall_hazard.class_names) != list(self.class_names):
            raise ValueError(f"stall hazard classes {stall_hazard.class_names} are not the model's {self.class_names}")
        self.stall_hazard = stall_hazard

    def hazard_table(self, commanded_speeds: np.ndarray) -> np.ndarray | None:
        """λ [K, C] stalls per metre at K commanded speeds, or None without a learned hazard."""
        if self.stall_hazard is None:
            return None
        return self.stall_hazard.rate_at(np.asarray(commanded_speeds, float)).T

    @property
    def num_classes(self) -> int:
        return len(self.class_names)

    def features(self, class_probs: torch.Tensor, commanded_speed: torch.Tensor) -> torch.Tensor:
        """Network input [N, C+1] from class probabilities [N, C] and commanded speeds [N] (m/s)."""
        return torch.cat([class_probs, (commanded_speed / self.s_max).unsqueeze(-1)], dim=-1)

    def logits(self, class_probs: torch.Tensor, commanded_speed: torch.Tensor) -> torch.Tensor:
        """Bin logits [N, B] (differentiable; for training)."""
        return self.net(self.features(class_probs, commanded_speed))

    @torch.no_grad()
    def pmf(self, class_probs: np.ndarray | torch.Tensor, commanded_speed: np.ndarray | torch.Tensor) -> np.ndarray:
        """PMF [N, B] (float32) for N (class probabilities [N, C], commanded speed [N]) inputs."""
        param = next(self.net.parameters())
        probs = torch.as_tensor(class_probs, dtype=param.dtype, device=param.device)
        speed = torch.as_tensor(commanded_speed, dtype=param.dtype, device=param.device)
        return torch.softmax(self.logits(probs, speed), dim=-1).cpu().numpy().astype(np.float32)

    def pmf_table(self, commanded_speeds: np.ndarray) -> np.ndarray:
        """Per-class PMF table [K, C, B] for K commanded speeds: one batch of K·C one-hot inputs."""
        speeds = np.asarray(commanded_speeds, dtype=np.float32)
        k, c = speeds.shape[0], self.num_classes
        one_hot = np.tile(np.eye(c, dtype=np.float32), (k, 1))  # [K·C, C]
        cmd = np.repeat(speeds, c)  # [K·C]
        return self.pmf(one_hot, cmd).reshape(k, c, self.num_bins)

    def metadata(self) -> dict[str, Any]:
        """Everything in the model file except the weights."""
        return {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "class_names": list(self.class_names),
            "bin_edges": [float(e) for e in self.edges],
            "s_max": self.s_max,
            "hidden_sizes": list(self.hidden_sizes),
            "input_encoding": INPUT_ENCODING,
            "training": self.training.to_dict(),
            **({"stall_hazard": self.stall_hazard.to_dict()} if self.stall_hazard is not None else {}),
        }

    def save(self, path: str | Path) -> Path:
        """Write the model file (weights + metadata); the parent folder is created if needed."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        payload = self.metadata()
        payload["state_dict"] = {k: v.detach().cpu().clone() for k, v in self.net.state_dict().items()}
        tmp = path.with_name(path.name + ".tmp")
        torch.save(payload, tmp)
        tmp.replace(path)
        return path

    @classmethod
    def load(
        cls,
        path: str | Path,
        expected_class_names: Sequence[str] | None = None,
        expected_s_max: float | None = None,
        expected_num_bins: int | None = None,
    ) -> SpeedModel:
        """Read and check a model file; ModelFileError names the file and the reason on any problem."""
        path = Path(path)
        payload = read_model_file(path)
        names = list(payload["class_names"])
        if expected_class_names is not None and list(expected_class_names) != names:
            raise ModelFileError(path, f"class names {names} do not match the expected {list(expected_class_names)}")
        if expected_s_max is not None and not math.isclose(payload["s_max"], expected_s_max):
            raise ModelFileError(path, f"s_max {payload['s_max']} does not match the expected {expected_s_max}")
        num_bins = len(payload["bin_edges"]) - 1
        if expected_num_bins is not None and num_bins != expected_num_bins:
            raise ModelFileError(path, f"{num_bins} speed bins do not match the expected {expected_num_bins}")
        net = SpeedDistributionNet(len(names), num_bins, payload["hidden_sizes"])
        try:
            net.load_state_dict(payload["state_dict"], strict=True)
        except (RuntimeError, TypeError, KeyError) as e:
            first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise ModelFileError(path, f"weights do not fit the described network ({first})") from None
        if not all(bool(torch.isfinite(t).all()) for t in net.state_dict().values()):
            raise ModelFileError(path, "weights contain NaN or infinite values")
        training = payload["training"]
        hazard = None
        if payload.get("stall_hazard") is not None:
            try:
                hazard = StallHazard.from_dict(payload["stall_hazard"])
                if hazard.class_names != names:
                    raise ValueError(f"stall_hazard: classes {hazard.class_names} are not the model's {names}")
            except (ValueError, AttributeError) as e:
                raise ModelFileError(path, str(e)) from None
        return cls(
            names,
            payload["s_max"],
            num_bins,
            payload["hidden_sizes"],
            net=net,
            training=TrainingSummary.from_dict(training if isinstance(training, dict) else {}),
            stall_hazard=hazard,
        )


def read_model_file(path: str | Path) -> dict[str, Any]:
    """The checked payload dict of a model file (metadata + state_dict), without building the network."""
    path = Path(path)
    if not path.exists():
        raise ModelFileError(path, "file not found")
    if not path.is_file():
        raise ModelFileError(path, "not a regular file")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - torch raises many kinds for a corrupt file
        raise ModelFileError(
            path, f"corrupt or not a model file ({type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''})"
        ) from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise ModelFileError(path, f"not a Bushwhack speed-map model (format marker '{FORMAT}' missing)")
    missing = [k for k in _REQUIRED_KEYS if k not in payload]
    if missing:
        raise ModelFileError(path, f"missing metadata: {', '.join(missing)}")
    if payload["format_version"] != FORMAT_VERSION:
        raise ModelFileError(
            path,
            f"format version {payload['format_version']!r} is not supported (this code reads version {FORMAT_VERSION})",
        )
    if payload["input_encoding"] != INPUT_ENCODING:
        raise ModelFileError(path, f"input encoding {payload['input_encoding']!r} is not {INPUT_ENCODING!r}")
    names = payload["class_names"]
    if (
        not isinstance(names, list)
        or not names
        or not all(isinstance(n, str) for n in names)
        or len(set(names)) != len(names)
    ):
        raise ModelFileError(path, f"class_names must be a non-empty list of unique strings, got {names!r}")
    s_max = payload["s_max"]
    if isinstance(s_max, bool) or not isinstance(s_max, (int, float)) or not s_max > 0:
        raise ModelFileError(path, f"s_max must be a positive number, got {s_max!r}")
    edges = payload["bin_edges"]
    if not isinstance(edges, list) or len(edges) < 3:
        raise ModelFileError(path, f"bin_edges must be a list of >= 3 numbers, got {edges!r}")
    if not np.allclose(edges, bin_edges(float(s_max), len(edges) - 1), atol=1e-9):
        raise ModelFileError(path, "bin_edges are not equal bins over [0, s_max]")
    hidden = payload["hidden_sizes"]
    if not isinstance(hidden, list) or not all(isinstance(h, int) and h > 0 for h in hidden):
        raise ModelFileError(path, f"hidden_sizes must be a list of positive integers, got {hidden!r}")
    if not isinstance(payload["state_dict"], dict):
        raise ModelFileError(path, "state_dict is not a mapping of tensors")
    return payload
