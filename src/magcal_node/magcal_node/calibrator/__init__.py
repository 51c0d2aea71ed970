"""The calibration node without ROS: its modes of accumulating and fitting."""
