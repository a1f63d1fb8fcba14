# Topic mapping for a ROS 1 .bag of an off-road dataset: joystick command as Twist, wheel/INS odometry,
# and a per-frame terrain class published by a classifier as an index:
#   bushwhack train run1.bag run2.bag --ros --topics configs/ros_topics/ros1_bag.yaml -o logs/model.pt
command:
  topic: /cmd_vel                  # geometry_msgs/Twist (no header: the bag's record time is its stamp)
realized:
  topic: /odometry/filtered        # nav_msgs/Odometry
terrain:
  source: topic
  topic: /terrain/class            # std_msgs/UInt8: index into `classes`
classes: [dirt, vegetation]
tolerance_s: 0.1                   # a 10 Hz class topic: any sample has a class message within 50 ms
