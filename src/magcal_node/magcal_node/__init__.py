"""magcal: three-axis magnetometer calibration for ROS 2."""
