"""Stack variants for the ablation (`bushwhack experiment nav --variants paper,full,...`).

Each variant switches the Bushwhack features on or off for one trial, through the modules' `reset`
services (so one running stack serves every variant; nothing is relaunched):
  - estimator: control and mapping work from the fused estimate (estimation/pose) instead of the wheel
    odometry (sim/odom); the estimator itself always runs (its stall detection feeds the others);
  - hazard:    the stall_hazard critic (weight 1, configs/mppi.yaml critic_params) — path-level stall risk;
  - recovery:  back out on a stall (control) and remember the place as an obstacle (mapping memory);
  - adapt:     Dirichlet posteriors of the speed PMFs (speed map `adaptation`).
`paper` is the paper's stack (all off) at the benchmark's fixed β; `full` has everything on.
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


def parse_variants(text: str) -> list[str]:
    """'paper,full,full-no-adapt' → names; ValueError names an unknown one."""
    names = [n.strip() for n in text.split(",") if n.strip()]
    unknown = [n for n in names if n not in VARIANTS]
    if unknown or not names:
        raise ValueError(f"unknown variant(s) {unknown or text!r} (known: {', '.join(VARIANTS)})")
    if len(set(names)) != len(names):
        raise ValueError(f"variants listed twice in {text!r}")
    return names


def configured_critics() -> dict[str, float]:
    """The critic weights of configs/mppi.yaml (a variant changes only stall_hazard's)."""
    from stack.control.config import load_controller_config

    return dict(load_controller_config().mppi.critics)
