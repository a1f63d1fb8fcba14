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
    family            optional (absent in older files = "mlp"): "mlp" (the paper's network) or a table
                      family, "histogram" | "kernel" (stack/speedmap/families.py), whose state_dict holds
                      `table` [C, Kc, B] (PMFs per class and commanded-speed knot; kernel: [C, Kc, M]
                      over bins of realized / commanded speed on [0, ratio_max]), `knots` [Kc]
                      (commanded speed / s_max of each knot) and `ratio_max` [1] (0 = speed bins)
    family_params     optional: the family's fitted settings (e.g. bandwidth, concentration)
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
FAMILIES = ("mlp", "histogram", "kernel")
TABLE_FAMILIES = ("histogram", "kernel")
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
    # held-out split and event weighting (stack/speedmap/episodes.py); absent in older files
    split: str = "random"  # "blocks" (whole time blocks held out) or "random" (older files)
    blocks: int = 0  # time blocks in the data set
    stall_events: list[int] = field(default_factory=list)  # [C] stall events per class
    weights: dict[str, Any] = field(default_factory=dict)  # the event-weighting rules
    best_epoch: int | None = None  # early stopping: the epoch whose held-out NLL was lowest
    # the training split's realized-speed bins per (class, commanded-speed bin), event-weighted, and its
    # weighted moments (n, Σs, Σs²): the baselines of `bushwhack model eval` are fitted from these
    speed_counts: list[list[list[float]]] = field(default_factory=list)  # [C][Kc][B]
    speed_moments: list[list[list[float]]] = field(default_factory=list)  # [C][Kc][3]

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


class TableNet(nn.Module):
    """A table of PMFs per (class, commanded-speed knot) behind the network interface: features
    [N, C+1] → log-PMF [N, B] (valid logits). The PMF at a commanded speed is the knot's
    (piecewise constant, `interpolate=False`) or the linear interpolation between the two nearest knots
    (`interpolate=True`, constant beyond the end knots); class probabilities mix the class PMFs.

    With `ratio_max` > 0 the table's last axis holds M bins of the ratio realized / scale over
    [0, ratio_max] (uniform inside each), the scale being the commanded speed s but at least one speed
    bin (s_max / B: at a crawl, noise of a few tenths of a m/s is not a ratio); ratio bin [r₀, r₁] covers
    speeds [r₀·scale, r₁·scale], spread over the B equal speed bins on [0, s_max] (speeds above s_max
    count in the last bin, as the training targets do)."""

    def __init__(
        self,
        table: torch.Tensor,
        knots: torch.Tensor,
        interpolate: bool,
        ratio_max: float = 0.0,
        num_bins: int | None = None,
    ):
        super().__init__()
        table = torch.as_tensor(table, dtype=torch.float32).clone()
        self.register_buffer("table", table)  # [C, Kc, B or M]
        self.register_buffer("knots", torch.as_tensor(knots, dtype=torch.float32).clone())  # [Kc], cmd / s_max
        self.register_buffer("ratio_max", torch.tensor([float(ratio_max)]))
        self.interpolate = bool(interpolate)
        self.num_bins = int(num_bins if num_bins is not None else table.shape[-1])

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        table: torch.Tensor = self.table  # type: ignore[assignment]
        knots: torch.Tensor = self.knots  # type: ignore[assignment]
        c, kc, _ = table.shape
        probs, s = features[:, :c], features[:, c].contiguous()
        if self.interpolate and kc > 1:
            hi = torch.clamp(torch.searchsorted(knots, s), 1, kc - 1)
            lo = hi - 1
            w = torch.clamp((s - knots[lo]) / (knots[hi] - knots[lo]), 0.0, 1.0)  # [N]
            per_class = table[:, lo] * (1 - w)[None, :, None] + table[:, hi] * w[None, :, None]  # [C, N, ·]
        else:
            # the knot's bin: knots are bin centres of equal commanded-speed bins over [0, 1]
            k = torch.clamp((s * kc).floor().long(), 0, kc - 1)
            per_class = table[:, k]  # [C, N, ·]
        mixture = torch.einsum("nc,cnb->nb", probs, per_class)
        r_max = float(self.ratio_max[0])  # type: ignore[index]
        if r_max > 0:  # in chunks of rows: the [rows, M, B] mapping stays a few MB
            m, chunk = table.shape[-1], 8192
            mixture = torch.cat(
                [
                    torch.einsum(
                        "nm,nmb->nb", mixture[i : i + chunk], ratio_to_speed(s[i : i + chunk], m, r_max, self.num_bins)
                    )
                    for i in range(0, s.shape[0], chunk)
                ]
            )
        return torch.log(torch.clamp(mixture, min=1e-12))


def ratio_to_speed(s: torch.Tensor, num_ratio_bins: int, ratio_max: float, num_bins: int) -> torch.Tensor:
    """[N, M, B]: the share of ratio bin m's mass in speed bin b at commanded speed s [N] (s/s_max);
    speeds are in units of s_max, the speed bins equal over [0, 1], the last one open upward; the ratio's
    scale is max(s, 1/B) (see TableNet)."""
    r = torch.linspace(0.0, ratio_max, num_ratio_bins + 1, dtype=s.dtype)
    scale = torch.clamp(s, min=1.0 / num_bins)[:, None]  # [N, 1]: the command, at least one speed bin
    lo = scale * r[None, :-1]  # [N, M]
    width = scale * (r[1] - r[0])
    inner = torch.arange(1, num_bins, dtype=s.dtype) / num_bins  # [B−1]
    below = torch.clamp((inner[None, None, :] - lo[..., None]) / width[..., None], 0.0, 1.0)  # [N, M, B−1]
    n, m = lo.shape
    cdf = torch.cat([torch.zeros(n, m, 1, dtype=s.dtype), below, torch.ones(n, m, 1, dtype=s.dtype)], dim=-1)
    return cdf[..., 1:] - cdf[..., :-1]


class SpeedModel:
    """The network plus everything needed to use it correctly: class names, bins, s_max, provenance."""

    def __init__(
        self,
        class_names: Sequence[str],
        s_max: float = 5.0,
        num_bins: int = 10,
        hidden_sizes: Sequence[int] = (64, 64),
        net: nn.Module | None = None,
        training: TrainingSummary | None = None,
        seed: int | None = None,
        stall_hazard: StallHazard | None = None,
        family: str = "mlp",
        family_params: dict[str, Any] | None = None,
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
        if family not in FAMILIES:
            raise ValueError(f"model family must be one of {FAMILIES}, got {family!r}")
        self.family = family
        self.family_params = dict(family_params or {})
        if net is None and family in TABLE_FAMILIES:  # an unfitted table: uniform PMFs at one knot
            uniform = torch.full((len(self.class_names), 1, self.num_bins), 1.0 / self.num_bins)
            net = TableNet(uniform, torch.tensor([0.5]), family == "kernel")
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
        param = next(iter([*self.net.parameters(), *self.net.buffers()]))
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
            "family": self.family,
            "family_params": dict(self.family_params),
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
        family = payload.get("family", "mlp")
        net: nn.Module
        if family in TABLE_FAMILIES:
            table, knots = payload["state_dict"].get("table"), payload["state_dict"].get("knots")
            if not isinstance(table, torch.Tensor) or not isinstance(knots, torch.Tensor):
                raise ModelFileError(path, f"a {family} model needs `table` and `knots` tensors in its state_dict")
            if table.ndim != 3 or table.shape[0] != len(names) or table.shape[2] < 2:
                raise ModelFileError(
                    path, f"table shape {list(table.shape)} is not [{len(names)}, Kc, bins] (classes, knots, bins)"
                )
            if knots.ndim != 1 or knots.shape[0] != table.shape[1]:
                raise ModelFileError(path, f"knots shape {list(knots.shape)} is not [{table.shape[1]}]")
            if bool((table < 0).any()) or not torch.allclose(table.sum(-1), torch.ones(()), atol=1e-4):
                raise ModelFileError(path, "table rows are not PMFs (negative, or not summing to 1)")
            ratio = payload["state_dict"].get("ratio_max", torch.zeros(1))
            ratio_max = float(ratio.reshape(-1)[0]) if isinstance(ratio, torch.Tensor) and ratio.numel() == 1 else -1.0
            if not (ratio_max >= 0 and math.isfinite(ratio_max)) or (ratio_max == 0 and table.shape[2] != num_bins):
                raise ModelFileError(
                    path,
                    f"table shape {list(table.shape)} with ratio_max {ratio_max:g} does not fit {num_bins} speed bins",
                )
            net = TableNet(table, knots, family == "kernel", ratio_max, num_bins)
        else:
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
            family=family,
            family_params=payload.get("family_params") or {},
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
    family = payload.get("family", "mlp")
    if family not in FAMILIES:
        raise ModelFileError(path, f"family {family!r} is not one of {', '.join(FAMILIES)}")
    if not isinstance(payload.get("family_params", {}), dict):
        raise ModelFileError(path, "family_params is not a mapping")
    return payload
