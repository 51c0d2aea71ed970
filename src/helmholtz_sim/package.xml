<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>helmholtz_sim</name>
  <version>0.1.0</version>
  <description>
    A simulated calibration lab: a three-axis Helmholtz coil with its errors, publishing
    commanded and produced field vectors and the simulation clock; a rotating platform, a robot
    turned by hand, a multirotor and a satellite; the magcal session subcommand that runs them
    (a plugin of magcal_node's command line) and the coil session's launch file.
  </description>
  <maintainer email="maintainers@magcal.dev">magcal maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>magcal_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <!-- magcal_node: the seed's eq. 6 matrix for the coil axes (calibration.geometry), the
       IGRF-14 field (geomagnetic) and the sensor model; for session/, the command line's
       helpers (cli.ros_graph, cli.fit, cli.record), the orbit fit (cli.orbit_bag) and the
       calibration node, driver and `magcal calibrate` a session starts. -->
  <exec_depend>magcal_node</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- orbit_model.py: the orbit from a TLE (PyPI sgp4; rosdep python3-sgp4-pip). -->
  <exec_depend>python3-sgp4-pip</exec_depend>
  <!-- launch/calibration.launch.py -->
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
