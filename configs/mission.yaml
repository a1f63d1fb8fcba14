# Mission (stack/control/mission.py): goals visited in order; `bushwhack goal X Y` replaces them.
# Loaded with stack.control.config.load_mission_config.
goals: []                # e.g. [[35.0, 10.0], [5.0, 10.0]]  (odom/world xy, m)
goal_tolerance: 3.0      # m, success radius
timeout: 40.0            # s per goal, from when it becomes active → failure
stop_on_failure: true    # false: skip a timed-out goal and go on with the next
exit_when_done: false    # true: the mission node exits (code 0) when the mission has ended (benchmarks, demo)
result_file: ""          # write the final status and per-goal results as JSON
