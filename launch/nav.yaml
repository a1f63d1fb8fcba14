# One navigation run in the test area: the whole stack in lockstep, recorded; the mission ends it.
#   bushwhack launch launch/nav.yaml --set speedmap.model_path=logs/model.pt \
#       --set sim.start=[66.0,8.0,0.679] --set mission.goals=[[92.0,29.0]] --set speedmap.beta=0.6
# The mission writes its result file and exits when it has ended (success or timeout); stop the
# launch then (Ctrl-C) — `bushwhack demo` and `bushwhack experiment nav` do this for you.
include: stack.yaml
description: navigation run (lockstep, recorded)
remove: [viewer]               # runs side by side (benchmark, tests) must not share a port; see nav_view.yaml
defaults:
  alive_timeout_s: 90          # trials side by side on a busy machine: torch imports can take a minute
modules:
  - id: sim
    params: sim.yaml
    alive_timeout_s: 90
    set: {participants: [recorder, estimation, mapping, speedmap, control, mission]}
  - id: recorder
    lockstep: true
    set: {output: logs/nav.mcap}
  - id: control
    after: [speedmap, estimation, mission]   # the goal of tick t is in before control handles t: reproducible runs
  - id: mission
    depends_on: [sim]            # (stack.yaml starts it after control; here control waits for it)
    lockstep: true
    after: [mapping]             # the map quality of tick t is in before the mission handles t
    set: {exit_when_done: true, result_file: logs/nav_result.json}
    restart: never
