# A long patrol (bushwhack experiment patrol): nav.yaml with a recorder that keeps only what the error over
# time needs (true and estimated pose, covariance, fixes, mission status, logs) and the estimator's sensors,
# many goals, no stop on a timed-out goal. Absolute fixes are off here as everywhere (the paper's setting); the experiment sets
#   --set sim.gnss=standard (or rtk) --set estimation.fixes.enabled=true
# for a run with fixes. docs/long-missions.md
include: nav.yaml
description: long patrol (lockstep, recorded poses)
modules:
  - id: recorder
    set:
      output: logs/patrol.mcap
      include: [sim/ground_truth, estimation/pose, estimation/pose_covariance, sim/gnss, sim/left_world, mission/nav_status,
                sim/imu, sim/wheels, sim/odom, "*/log"]   # (the sensors: `--replay` re-estimates from them)
  - id: mission
    set: {exit_when_done: true, stop_on_failure: false, timeout: 60.0, result_file: logs/patrol_result.json}
