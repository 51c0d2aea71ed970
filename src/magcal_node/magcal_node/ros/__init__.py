"""ROS glue shared by the nodes: message conversions, node support, diagnostics."""
