"""The ``calibration_node`` executable: the node and its parts."""
