# Data collection for the speed model (the paper's "3 minutes of joystick driving in the training area"):
# the simulator drives itself with the data-collection driver and the recorder writes everything.
# Lockstep with the recorder as the participant, so no message is lost however fast the sim runs.
#   bushwhack launch launch/collect.yaml --set recorder.output=logs/collect.mcap
#   (the sim exits after duration_s of sim time; then Ctrl-C, or `bushwhack demo` does all of it)
description: data collection (driver in the training area) + recorder
robot: warthog
time: lockstep
log_dir: logs
defaults:
  restart: never
  alive_timeout_s: 30
modules:
  - id: recorder
    module: stack.record.recorder
    params: recorder.yaml
    lockstep: true
    set: {output: logs/collect.mcap, class_names: [dirt, vegetation]}
  - id: sim
    module: sim.node
    params: sim.yaml
    depends_on: [recorder]
    set: {driver: true, duration_s: 180.0, perception: none, participants: [recorder, estimation]}
  - id: estimation             # its stall detection labels the training log (the stall hazard is learned from it)
    module: stack.estimation.node
    params: estimation.yaml
    lockstep: true
    depends_on: [recorder]
