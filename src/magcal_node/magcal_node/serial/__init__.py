"""A serial magnetometer: its line protocol and the port read in a thread (no ROS)."""
