# Topic mapping for a typical ROS 2 off-road robot (Clearpath Warthog/Husky style: the platform's velocity
# command, robot_localization's fused odometry, a semantic mapping node that publishes class indices):
#   bushwhack train my_run/ --ros --topics configs/ros_topics/ros2_robot.yaml -o logs/model.pt
# Every `type:` is optional; when given, the bag's type must match.
command:
  topic: /cmd_vel                        # geometry_msgs/Twist or TwistStamped (linear.x);
  type: geometry_msgs/msg/Twist          # or ackermann_msgs/AckermannDriveStamped (drive.speed)
  hold_s: 0.5                            # a command stays in effect this long (the platform's cmd timeout)
realized:
  topic: /odometry/filtered              # nav_msgs/Odometry: twist.twist.linear.x (body frame)
  type: nav_msgs/msg/Odometry
  from_poses: false                      # true: forward speed from successive poses instead of the twist
terrain:
  source: map                            # topic | map | raster
  topic: /semantic_map                   # nav_msgs/OccupancyGrid, cell = class index (negative = unknown)
  pose_topic: /odometry/filtered         # where the robot is; must be in the map's frame (odom here)
  max_map_age_s: 5.0                     # the newest map at or before each sample, no older than this
  # GridMap instead: topic: /elevation_mapping/semantic_map, layer: terrain
  # per-message classes instead: source: topic, topic: /terrain/class (std_msgs/String or UInt8)
  # a georeferenced raster instead (map_server convention, first image row = top):
  #   source: raster, file: field_classes.png, resolution: 0.5, origin: [-100.0, -100.0], frame_id: map,
  #   pose_topic: /odometry/global, unknown_value: 255
classes: [dirt, vegetation]              # cell value i means classes[i]
unknown_names: ["", unknown]             # class names that mean "unknown" on a String class topic
tolerance_s: 0.05                        # class message / pose within this of each sample's stamp
stamps: header                           # header stamps (bag time for header-less messages) | bag
dataset:                                 # overrides of configs/speedmap.yaml `dataset:` for these bags
  min_commanded_speed: 0.1
  settle_time: 1.0
