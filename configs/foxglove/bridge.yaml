# Foxglove bridge (stack/foxglove/bridge.py, `bushwhack view`): the live stack in Foxglove.
host: 127.0.0.1          # listen address: loopback = this machine only; 0.0.0.0 exposes it to the network
port: 8765               # Foxglove's default; 0 = any free port (the bridge logs which)
exclude: []              # topic patterns not relayed (recorder syntax: sim/lidar, */ack, bw/*/sim/*)
goal_marker: true        # draw mission/goal as a SceneUpdate on bw/<robot>/<bridge id>/goal_marker
param_refresh_s: 3.0     # re-read every node's parameters this often (changes are pushed at once anyway)
param_timeout_s: 2.0     # s for one parameter query to a node
message_backlog: 1024    # messages buffered per Foxglove client; the oldest are dropped past this
queue_depth: 8192        # messages the bridge's subscription holds before its worker relays them
progress_period_s: 10.0  # a progress line in the log this often (topics, messages, subscriptions); 0 = never
