"""The executables of magcal_node: one module (or folder) per ROS 2 node."""
