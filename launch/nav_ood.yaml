# nav_bench.yaml in the out-of-distribution world: the test area has `mud`, a class the training area
# (and so the speed model) never had. Mapping reports it by name; the speed map marks it OOD and gives
# it the fallback (OOD handling on; also (class, layer) pairs with < 30 training samples), or — with
# --set speedmap.ood.enabled=false — reads it as dirt, as a closed-set pipeline would.
#   bushwhack experiment nav --ood [--set speedmap.ood.enabled=false] [--betas 0.3 auto]
include: nav_bench.yaml
description: navigation trial in the OOD world (lockstep, not recorded)
modules:
  - id: sim
    set: {world: worlds/ood.yaml, participants: [estimation, mapping, speedmap, control, mission]}  # `set` replaces the base's
  - id: mapping
    set: {node.class_names: [dirt, vegetation, mud]}
  - id: speedmap
    set: {ood.min_samples: 30}
