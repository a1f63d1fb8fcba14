# Controller (stack/control): which planner drives and its parameters.
# Loaded with stack.control.config.load_controller_config; unknown keys or bad values fail at start
# naming this file and the field. Vehicle geometry (wheel radius, track, max wheel speed) is NOT here:
# it comes from configs/vehicle/warthog.yaml, shared with the simulator.
#
# Risk baselines: beta = 0 (mean speed only) and beta = 1 (CVaR only) are set on the speed-map module
# (configs/speedmap.yaml, map.beta), not here: the same planner then runs on a differently risk-adjusted map.

planner: mppi            # mppi | astar (classic baseline: A* on the risk-adjusted map + pure pursuit)
rate_hz: 20.0            # control rate in realtime mode (lockstep: once per tick)
visual_rate_hz: 2.0      # optimal trajectory + rollout sample (foxglove SceneUpdate)
pose_topic: estimation/pose  # the fused estimate (stack/estimation); sim/odom = wheel odometry alone

stale:
  pose_timeout: 0.5      # s; an older pose → zero command, status stale_pose
  map_timeout: 2.0       # s; an older speed map → zero command, status stale_map

mppi:                    # defaults from the paper (IROS 2022, sec. "Minimum Time Navigation")
  num_rollouts: 500      # K
  horizon_steps: 100     # T: 5 s at 20 Hz
  dt: 0.05               # s, Δ
  noise_std: 5.0         # rad/s per wheel
  noise_hold_steps: 10   # each draw held 10 steps (0.5 s): same per-step std, coherent exploration; 1 = white
  temperature: 0.3       # λ in s (costs are times): lower = follow the best rollouts more greedily
  control_cost_weight: 0.0  # weight of Williams' λ·uᵀΣ⁻¹ε term (1 = textbook; 0 = pure min-time cost)
  s_default: 0.5         # m/s, time-to-go φ = distance / s_default
  goal_tolerance: 1.0    # m; rollout costs stop once a state is this close; the controller stops there
  unknown_speed: 0.0     # m/s for unknown (negative) and out-of-map cells; > 0 = optimistic
  speed_eps: 0.001       # m/s floor on S: zero-speed/unknown cells cost 1000 s per m, never inf/NaN
  wheel_speed_min: null  # rad/s; null = -max_wheel_speed (reverse allowed); 0.0 forbids reverse
  wheel_speed_max: null  # rad/s; null = max_wheel_speed of the vehicle
  warm_start_fill: last  # last | zero: control appended after shifting the previous solution
  include_nominal_rollout: false  # one rollout = the nominal sequence without noise
  include_stop_rollout: false     # one rollout stands still (safe, but standing still is a local minimum)
  primitive_grid: 6      # constant forward wheel pairs from a 6×6 grid join the samples (0 = off)
  iterations_per_step: 1
  num_visual_rollouts: 20
  critics:               # cost terms and weights (stack/control/critics/, one file per critic)
    stage_time: 1.0      # Σ s_t·Δ / S(M, p, s_t) until the goal is reached
    time_to_go: 1.0      # ‖p_goal − p_T‖ / s_default unless the goal was reached
    map_time_to_go: 0.0  # shortest time to the goal over the map from p_T (instead of time_to_go)
    stall_hazard: 0.0    # P(stall on the rollout) = 1 − exp(−Σ λ·Δs), from the map's hazard@ layers
    control_effort: 0.0  # Σ (ωl² + ωr²)·Δ
    smoothness: 0.0      # Σ ‖u_{t+1} − u_t‖²
  critic_params:         # each critic's own parameters (its Params dataclass); unknown fields fail at start
    map_time_to_go: {coarsening: 2}   # field cells per map cell side
    stall_hazard:
      mode: expected     # expected: P · failure_cost_s | chance: P ≤ delta as a penalty
      failure_cost_s: 30.0   # s a stall costs (backing out and replanning, or the trial)
      delta: 0.05        # chance mode: allowed stall probability per rollout
      violation_cost_s: 100.0  # chance mode: cost of a rollout over delta
      unknown_hazard: 0.0  # stalls per m in unknown / off-map cells (their speed cost already deters)
  dtype: float32
  device: cpu

recovery:                # stack/control/recovery.py: on a stall (estimation/state) back out, then replan
  enabled: true
  backout_distance: 2.5  # m back along the recorded path
  backout_speed: 1.0     # m/s
  timeout_s: 6.0         # s at most
  path_spacing: 0.2      # m between recorded path points
  path_length: 15.0      # m of path kept
  max_curvature: 1.0     # 1/m
  max_recoveries: 5      # per goal

astar:
  lookahead: 2.0         # m, pure-pursuit lookahead
  max_speed: 5.0         # m/s cap
  min_passable_speed: 0.1  # m/s; slower cells are obstacles
  inflation_radius: 1.5  # m; cells this close to an obstacle are avoided
  replan_period: 1.0     # s (also replans on every new map or goal)
  turn_in_place_angle: 1.2  # rad
  goal_tolerance: 1.0    # m
  unknown_speed: 0.0     # m/s for unknown cells (0 = obstacle)
