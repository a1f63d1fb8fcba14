# A variant of demo.yaml: same modules, a faster talker and a second listener — nothing copied.
include: demo.yaml
modules:
  - id: talker
    set: {rate_hz: 100, left: 0.5}
  - id: listener2
    module: stack.runtime.demo_nodes
    args: [listener]
    restart: always
    required: false
