"""Terminal presentation of a calibration in progress (no ROS)."""
