"""The simulated magnetometer the driver runs without hardware (no ROS)."""
