# The runtime demo: a talker publishing wheel commands and a listener counting them.
#   bushwhack launch launch/demo.yaml
#   bushwhack status            (in another terminal)
#   bushwhack swap talker "stack.runtime.demo_nodes talker" --set left=2.0
description: runtime demo (talker + listener)
robot: warthog
time: realtime
log_dir: logs
defaults:
  restart: on-failure
  max_restarts: 5
  restart_delay_s: 0.5        # doubles per consecutive restart ...
  restart_max_delay_s: 8.0    # ... up to this
  alive_timeout_s: 10
modules:
  - id: talker
    module: stack.runtime.demo_nodes
    args: [talker]
    set: {rate_hz: 20, left: 1.0}
  - id: listener
    module: stack.runtime.demo_nodes
    args: [listener]
    depends_on: [talker]
    required: false
