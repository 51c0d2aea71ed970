"""A calibration in service (no ROS): corrected readings, interference channels, exports."""
