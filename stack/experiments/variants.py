"""Stack variants for the ablation (`bushwhack experiment nav --variants paper,full,...`).

Each variant switches the Bushwhack features on or off for one trial, through the modules' `reset`
services (so one running stack serves every variant; nothing is relaunched):
  - estimator: control and mapping work from the fused estimate (estimation/pose) instead of the wheel
    odometry (sim/odom); the estimator itself always runs (its stall detection feeds the others);
  - hazard:    the stall_hazard critic (weight 1, configs/mppi.yaml critic_params) — path-level stall risk;
  - recovery:  back out on a stall (control) and remember the place as an obstacle (mapping memory);
  - adapt:     Dirichlet posteriors of the speed PMFs (speed map `adaptation`).
`paper` is the paper's stack (all off) at the benchmark's fixed β; `full` has everything on. A label
`NAME@BETA` (e.g. `paper@1`) is that variant at its own β instead of the sweep's --variant-beta, so the
paper stack at several β can be paired with the Bushwhack stack on the same triples.
"""

from __future__ import annotations

from dataclasses import dataclass

FEATURES = ("estimator", "hazard", "recovery", "adapt")


@dataclass(frozen=True)
class Variant:
    name: str
    estimator: bool
    hazard: bool
    recovery: bool
    adapt: bool

    def requests(self, critics: dict[str, float]) -> dict[str, dict]:
        """Per module, the reset request that sets this variant (critics: the configured weights)."""
        pose = "estimation/pose" if self.estimator else "sim/odom"
        return {
            "control": {
                "pose_topic": pose,
                "recovery.enabled": self.recovery,
                "mppi.critics": {**critics, "stall_hazard": 1.0 if self.hazard else 0.0},
            },
            "mapping": {"node.pose_topic": pose, "memory.enabled": self.recovery},
            "speedmap": {"adaptation.enabled": self.adapt},
        }


def _full_without(feature: str) -> Variant:
    flags = {f: f != feature for f in FEATURES}
    return Variant(f"full-no-{feature}", **flags)


VARIANTS: dict[str, Variant] = {
    v.name: v
    for v in [
        Variant("paper", estimator=False, hazard=False, recovery=False, adapt=False),
        Variant("full", estimator=True, hazard=True, recovery=True, adapt=True),
        *(_full_without(f) for f in FEATURES),
    ]
}


def split_label(label: str) -> tuple[str, float | None]:
    """'paper@1' → ('paper', 1.0); 'full' → ('full', None). ValueError for a β that is not in [0, 1]."""
    name, at, beta_text = label.partition("@")
    if not at:
        return name, None
    try:
        beta = float(beta_text)
    except ValueError:
        raise ValueError(f"variant {label!r}: β after '@' must be a number, got {beta_text!r}") from None
    if not 0.0 <= beta <= 1.0:
        raise ValueError(f"variant {label!r}: β must be in [0, 1], got {beta:g}")
    return name, beta


def variant_of(label: str) -> Variant:
    """The Variant of a label (with or without '@β')."""
    return VARIANTS[split_label(label)[0]]


def variant_beta(label: str, default: float) -> float:
    """The β a label runs at: its own '@β', else `default` (the sweep's --variant-beta)."""
    beta = split_label(label)[1]
    return default if beta is None else beta


def parse_variants(text: str) -> list[str]:
    """'paper,paper@1,full' → labels; ValueError names an unknown variant or a bad β."""
    labels = [n.strip() for n in text.split(",") if n.strip()]
    unknown = [n for n in labels if split_label(n)[0] not in VARIANTS]
    if unknown or not labels:
        raise ValueError(f"unknown variant(s) {unknown or text!r} (known: {', '.join(VARIANTS)}; NAME@BETA for a β)")
    if len(set(labels)) != len(labels):
        raise ValueError(f"variants listed twice in {text!r}")
    return labels


def configured_critics() -> dict[str, float]:
    """The critic weights of configs/mppi.yaml (a variant changes only stall_hazard's)."""
    from stack.control.config import load_controller_config

    return dict(load_controller_config().mppi.critics)
