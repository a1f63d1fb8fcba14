# The quickstart: the whole stack paced by the wall clock, with the Foxglove bridge on ws://127.0.0.1:8765.
#   bushwhack launch launch/live.yaml          # then: bushwhack goal 92 29
# The model is the one `bushwhack demo` trains; another: --set speedmap.model_path=logs/model.pt
include: stack_realtime.yaml
description: live stack for the quickstart (realtime, Foxglove bridge, the demo's model)
defaults: {alive_timeout_s: 60}   # a first start imports torch and builds the world: patient on a busy laptop
modules:
  - id: sim
    set: {start: [66.0, 8.0, 0.679]}   # the demo's corridor route starts here, in the unseen test area
  - id: speedmap
    set: {model_path: logs/demo/model.pt}
