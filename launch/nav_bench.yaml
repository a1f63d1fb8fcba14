# nav.yaml without the recorder: the navigation benchmark's trials (bushwhack experiment nav).
include: nav.yaml
description: navigation trial (lockstep, not recorded)
remove: [recorder]
modules:
  - id: sim
    set: {participants: [estimation, mapping, speedmap, control, mission]}
  - id: control
    set: {visual_rate_hz: 0}   # nobody watches a benchmark trial: no rollout scenes (~14 ms each to build)
