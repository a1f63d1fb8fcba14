# nav.yaml with the Foxglove bridge: watch a navigation run live (ws://127.0.0.1:8765).
#   bushwhack launch launch/nav_view.yaml --set speedmap.model_path=logs/demo/model.pt \
#       --set sim.start=[66.0,8.0,0.679] --set mission.goals=[[92.0,29.0]] --set sim.mode=realtime
# (sim.mode=realtime paces the run by the wall clock so it can be watched; lockstep runs flat out)
include: nav.yaml
description: navigation run, recorded, with the Foxglove bridge
modules:
  - id: viewer
    module: stack.foxglove.bridge
    params: foxglove/bridge.yaml
    required: false
    restart: on-failure
