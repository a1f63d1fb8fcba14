# State estimation (stack/estimation): wheel speeds + IMU → fused pose/velocity, slip and stall.
# Loaded by stack.estimation.config.load_estimation_config; unknown keys or bad values fail with file + field.
# Why a two-state Kalman filter on forward speed (+ accelerometer bias) and not a full pose EKF: see
# stack/estimation/filter.py and the README section "State estimation".
filter:
  accel_noise_std: 0.5       # m/s², process noise of the forward acceleration (tilt errors, bumps)
  accel_bias_walk_std: 0.02  # m/s² per √s, random walk of the accelerometer bias
  initial_bias_std: 0.1      # m/s², prior std of the bias
  wheel_speed_std: 0.15      # m/s, wheel-speed noise while the wheels grip
  slip_gate_sigma: 4.0       # wheel speed this many σ above the filter's → slip (wheel speed not used)
  slip_margin: 0.4           # m/s, ... and at least this much above it
  max_slip_s: 4.0            # s of slip without a stall → the wheels are trusted again
  stall_speed: 0.25          # m/s: body stopped below this ...
  stall_wheel_speed: 0.6     # m/s: ... while the wheels turn faster than this ...
  stall_time_s: 0.3          # s: ... for this long → stall
  stall_speed_std: 0.05      # m/s, zero-velocity update while stalled
  still_window_s: 0.5        # s of IMU readings for the stillness test ...
  still_accel_std: 0.5       # m/s²: ... a spread of |f| below this = standing (moving shakes: > 1 even at 1 m/s)
  still_wheel_speed: 1.0     # m/s: ... tested while the wheels turn faster than this
  tilt_time_constant_s: 3.0  # s, complementary tilt filter (gyro short-term, gravity long-term)
  use_imu: true              # false: plain wheel odometry + the IMU gyro (ablation)
fixes:                       # absolute position fixes (sim/gnss) → pose + covariance; docs/long-missions.md
  enabled: true              # fuse fixes when they come (the sim sends none unless sim.gnss is set); false: dead reckoning
  gate_chi2: 16.0            # outlier gate: d² = νᵀ(P + R)⁻¹ν above this (2 dof, ≈ 4σ) → the fix is ignored ...
  gate_min_m: 2.0            # ... unless the innovation is at most this many metres
  gate_inflation: 2.0        # P × this at each gated fix (a run of them widens the gate until they pass)
  relocalize_after: 15       # gated fixes in a row that agree (innovations within relocalize_spread_m) → jump to them
  relocalize_spread_m: 3.0
  region: [-1000.0, -1000.0, 10000.0, 10000.0]  # m, world frame: fixes outside are refused (far outside the world)
  future_tolerance_s: 0.05   # a fix stamped later than the newest sample by more than this is refused
  history_s: 2.0             # s of poses kept to fuse a late fix at its stamp
  min_std_m: 0.005           # reported fix σ floor
  max_std_m: 100.0           # fixes reporting more (or no covariance) are refused
  speed_noise_std: 0.05      # m/s, dead-reckoning process noise (+ speed_noise_fraction × |v|)
  speed_noise_fraction: 0.05
  lateral_noise_fraction: 0.05
  speed_correlation_s: 1.0   # s a speed error lasts: the position variance grows σ_v²·τ per second
  yaw_noise_std: 0.01        # rad/√s, heading random walk
  initial_position_std: 0.1  # m
  initial_yaw_std: 0.02      # rad
node:
  rate_hz: 50.0              # realtime publishing rate (lockstep: every tick)
  frame_id: odom
