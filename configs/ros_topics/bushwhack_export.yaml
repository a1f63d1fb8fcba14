# Topic mapping for a rosbag2 written by `bushwhack log export LOG --ros2 -o DIR` (robot namespace warthog):
#   bushwhack train DIR --ros --topics configs/ros_topics/bushwhack_export.yaml -o model.pt
# An export under another namespace (a demo's /demo0c, ...) is read there when the bag has every topic
# below under exactly one namespace; `bushwhack train` says which it used.
command:
  topic: /warthog/speed/commanded       # the applied command (geometry_msgs/TwistStamped, base_link)
  type: geometry_msgs/msg/TwistStamped
realized:
  topic: /warthog/speed/realized        # the true body velocity (or /warthog/ground_truth/odom at 50 Hz)
  type: geometry_msgs/msg/TwistStamped
terrain:
  source: topic
  topic: /warthog/terrain/class         # std_msgs/String: the class name under the robot
classes: [dirt, vegetation]
