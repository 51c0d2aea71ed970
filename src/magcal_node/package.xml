<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>magcal_node</name>
  <version>0.1.0</version>
  <description>
    Three-axis magnetometer calibration: the pure calibration library, the calibration node,
    the magnetometer driver node and the magcal command line.
  </description>
  <maintainer email="maintainers@magcal.dev">magcal maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>magcal_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-serial</exec_depend>
  <!-- geomagnetic.py: the IGRF-14 main field (PyPI ppigrf; no rosdep key: pip). -->
  <exec_depend>python3-ppigrf-pip</exec_depend>
  <!-- ingest/ulog.py, ingest/dataflash.py: PX4 ULog and ArduPilot DataFlash logs (pip). -->
  <exec_depend>python3-pyulog-pip</exec_depend>
  <exec_depend>python3-pymavlink-pip</exec_depend>
  <!-- fleet/: magcal fleet on a Dask cluster, its table in Parquet (pip). -->
  <exec_depend>python3-dask-distributed-pip</exec_depend>
  <exec_depend>python3-pyarrow-pip</exec_depend>
  <!-- report/, fleet/page.py: figures. -->
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- ingest/: rosbag2 bags without rosbag2 (pip). -->
  <exec_depend>python3-rosbags-pip</exec_depend>
  <exec_depend>python3-mcap-pip</exec_depend>
  <!-- launch/*.launch.py -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <!-- test_flake8.py, test_pep257.py: ament's lint style (99 columns, pep257, single quotes) -->
  <test_depend>python3-flake8</test_depend>
  <test_depend>python3-flake8-docstrings</test_depend>
  <test_depend>python3-flake8-quotes</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
