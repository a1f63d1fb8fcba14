# Warthog-like skid-steer vehicle. The simulator builds the robot from this file and the
# controller's motion model reads wheel_radius, track_width and max_wheel_speed from it:
# one source of truth for the vehicle's geometry.
name: warthog
wheel_radius: 0.3        # m
track_width: 1.1         # m, distance between left and right wheel centres
max_wheel_speed: 16.67   # rad/s  (0.3 m * 16.67 rad/s = 5 m/s top speed)
# Simulator-only parameters below (the sim helper owns and documents them).
