"""State estimation: wheel odometry + IMU fusion, slip and stall detection (pure core + node)."""
