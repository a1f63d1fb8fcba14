# Semantic mapping: labelled hits (lidar or semantic patch) → rolling C×H×W class grid in `odom`.
# Loaded by stack.mapping.config.load_mapping_config; unknown keys or bad values fail with file + field.
grid:
  width: 100               # cells along x (as in the paper: 100 × 100 at 0.4 m = 40 m × 40 m)
  height: 100              # cells along y
  resolution: 0.4          # m per cell
  max_range: 20.0          # m, horizontal; farther hits are ignored (and counted)
  min_range: 0.0           # m, nearer hits (self-hits) are ignored (and counted)
  follow_robot: true       # the grid scrolls with the robot, by whole cells
  hit_weight: 1.0          # evidence per labelled hit
  dirichlet_prior: 0.0     # per-class pseudo-count when turning evidence into probabilities
  decay_half_life_s: 0.0   # s; 0 = keep evidence forever (static world)
  forget_below: 0.05       # with decay: a cell whose total evidence falls below this is unknown again
  observation_weight: 0.5  # segmentation: log-evidence per view (views of a cell are correlated; grid.py)
  max_log_odds: 4.0        # segmentation: clamp, so contradicting views can still turn a cell
  probability_floor: 0.001 # segmentation: probabilities below this count as this
  unknown_label: -1        # label of never-observed cells
node:
  rate_hz: 10.0            # semantic grid publishing rate (realtime mode)
  source: segmentation     # segmentation (sim perception realistic) | patch (ideal) | lidar | ground_truth
  diagnostics: false       # true: mapping/map_quality, the map against the truth (a diagnostic no planner reads;
                           # the benchmark turns it on: stack/experiments/perception.py)
  frame_id: odom
  class_names: [dirt, vegetation]   # label i of the sensor hits is class_names[i] (the world's class list)
  pose_topic: estimation/pose       # the fused estimate (stack/estimation); sim/odom = wheel odometry alone
memory:                    # stall places as a decaying obstacle layer (stack/mapping/memory.py), field stall_memory
  enabled: true            # needs estimation/state (the estimator's stall count)
  radius: 1.2              # m, disc marked around the blocked place ...
  ahead: 1.2               # m, ... this far ahead of the pose the stall was detected at
  half_life_s: 120.0       # s; a mark fades by half every this long (sim time)
  forget_below: 0.05
  max_marks: 64
