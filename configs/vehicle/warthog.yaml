# Warthog-like skid-steer vehicle. The simulator builds the robot from this file and the
# controller's motion model reads wheel_radius, track_width and max_wheel_speed from it:
# one source of truth for the vehicle's geometry.
name: warthog
wheel_radius: 0.3        # m
track_width: 1.1         # m, distance between left and right wheel centres
max_wheel_speed: 16.67   # rad/s  (0.3 m * 16.67 rad/s = 5 m/s top speed)
# Simulator-only parameters below (the sim helper owns and documents them).
wheelbase: 1.0                 # m, front-rear axle distance
chassis_size: [1.5, 0.9, 0.35] # m, collision box length x width x height
chassis_z: 0.12                # m, box centre above the axle plane (base_link origin = axle centre)
chassis_mass: 240.0            # kg
wheel_mass: 10.0               # kg per wheel (wheels are spheres of wheel_radius for contact)
wheel_inertia: 1.2             # kg m^2 about the axle (wheel + gearbox-reflected rotor); keeps the motor loop stable
motor_gain: 200.0              # N m per rad/s of wheel-speed error: finite, so loads slow the robot
motor_max_torque: 250.0        # N m per wheel
wheel_friction: 0.8            # lateral friction (Bullet multiplies it with the ground's)
wheel_anisotropic_friction: [1.0, 0.7, 1.0]   # wheel-link axes scale: sideways (y) scrub is easier
wheel_contact_stiffness: 30000.0   # N/m: compliant tyre contact spreads the load over all 4 wheels
wheel_contact_damping: 2000.0      # N s/m
yaw_drag_arm: 0.5              # m, turns a drag coefficient into a yaw damping (drag * arm^2)
sensors:
  ground_truth_rate_hz: 50.0
  odometry_rate_hz: 50.0
  speed_label_rate_hz: 100.0   # (commanded speed, class under robot, realized speed) samples
  gyro_noise_std: 0.005        # rad/s per physics step
  gyro_bias_std: 0.002         # rad/s, constant per run
  imu:                         # sim/imu: base_link specific force + angular rate (sim/imu.py)
    rate_hz: 100.0
    accel_noise_std: 0.05      # m/s² per sample
    accel_bias_std: 0.02       # m/s² per axis, constant per run
    gyro_noise_std: 0.005      # rad/s per sample
    gyro_bias_std: 0.002       # rad/s per axis, constant per run
  lidar:
    rate_hz: 10.0
    azimuth_count: 512
    elevations_deg: [-20.0, -13.0, -8.0, -4.0, -1.5, 0.0]
    max_range: 30.0
    mount: [0.3, 0.0, 0.75]    # sensor origin in base_link (m)
    threads: 1                 # rayTestBatch threads
    backend: fast              # fast: bushes by exact numpy ray/cylinder test; bullet: all by Bullet rays
  patch:
    rate_hz: 10.0
    half_size: 20.0            # m, square window around the robot (world-aligned)
    resolution: 0.4            # m, one labelled point per cell
  segmentation:                # sim/segmentation: a segmentation network's output (sim/segmentation.py)
    rate_hz: 5.0               # scans per second of each view
    fov_deg: 90.0              # camera: horizontal field of view ...
    max_range: 25.0            # m ... and reach (ground samples every `spacing` m, jittered per scan)
    min_range: 1.0             # m
    spacing: 0.5               # m
    mount: [0.4, 0.0, 1.0]     # camera origin in base_link (m)
    lidar: true                # also segment the 360° lidar's hits (sensors.lidar rays, same error model)
    # Accuracy falls with range: RELLIS-3D (Jiang et al., ICRA 2021) off-road segmentation reaches a mean
    # IoU of ~0.53 (camera) and ~0.43 (lidar), worse far away; 0.95 near to 0.70 at 25 m is in that range.
    accuracy_near: 0.95
    range_near: 2.0            # m
    accuracy_far: 0.70
    range_far: 25.0            # m
    error_scale: {vegetation: 1.2, dirt: 0.8}   # vegetation is misread more often (read as dirt: the dangerous error)
    confusion:                 # given a misread, what the class is read as (relative weights)
      vegetation: {dirt: 1.0}
      dirt: {vegetation: 1.0}
      mud: {dirt: 0.7, vegetation: 0.3}
    correlation_length_m: 3.0  # errors come in patches of a few metres ...
    correlation_time_s: 2.0    # ... and persist for a while (an AR(1) latent field in the world)
    field_resolution: 1.0      # m
    calibration: calibrated    # calibrated | overconfident (networks are over-confident: Guo et al., ICML 2017)
    overconfidence: 0.2        # overconfident: the reported error mass is this fraction of the calibrated one
  gnss:                        # sim/gnss: absolute position fixes (sim/gnss.py, docs/long-missions.md)
    mode: none                 # none (the paper's setting) | standard | rtk; a launch sets sim.gnss
    rate_hz: 5.0
    noise_std: 1.2             # m per horizontal axis, white per fix
    bias_std: 0.5              # m per horizontal axis, slowly wandering bias (Gauss-Markov)
    bias_time_constant_s: 120.0
    vertical_factor: 1.5       # altitude noise and bias = this × horizontal
    rtk_noise_std: 0.02        # m (mode rtk)
    rtk_bias_std: 0.01         # m (mode rtk)
    latency_s: 0.1             # s from measurement (the fix's stamp) to delivery
    outage_probability: 0.01   # per second: an outage of outage_s seconds starts
    outage_s: [2.0, 8.0]
    canopy_classes: [vegetation]
    canopy_loss: 0.3           # a second starting over canopy loses its fixes with this probability
