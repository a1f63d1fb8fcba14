# The whole Bushwhack stack on one machine, in lockstep (reproducible, as fast as the stack allows).
# The simulator owns time; estimation → mapping → speedmap → control handle each tick in that order.
#   bushwhack launch launch/stack.yaml
#   bushwhack launch launch/stack.yaml --set control.horizon_s=3.0
# Variants include this file and replace one module by id, e.g. launch/stack_realtime.yaml.
description: sim + estimation + mapping + speedmap + control + mission + recorder
robot: warthog
time: lockstep
log_dir: logs
defaults:
  restart: on-failure
  max_restarts: 3
  alive_timeout_s: 20
modules:
  - id: sim
    module: sim.node
    alive_timeout_s: 30         # pybullet world building
  - id: recorder
    module: stack.record.recorder
    params: recorder.yaml
    depends_on: [sim]
    restart: always
  - id: estimation             # wheel speeds + IMU → fused pose, slip/stall (mapping and control use it)
    module: stack.estimation.node
    params: estimation.yaml
    lockstep: true
    depends_on: [sim]
  - id: mapping
    module: stack.mapping.node
    params: mapping.yaml
    lockstep: true
    depends_on: [sim]
    after: [estimation]
  - id: speedmap
    module: stack.speedmap.node
    params: speedmap.yaml
    lockstep: true
    after: [mapping, estimation]
  - id: control
    module: stack.control.node
    params: mppi.yaml
    lockstep: true
    after: [speedmap, estimation]
  - id: mission
    module: stack.control.mission_node
    params: mission.yaml
    depends_on: [control]
  - id: viewer                 # Foxglove bridge on ws://127.0.0.1:8765 (configs/foxglove/bushwhack_layout.json)
    module: stack.foxglove.bridge
    params: foxglove/bridge.yaml
    required: false            # a viewer that dies never stops the stack
    restart: on-failure
