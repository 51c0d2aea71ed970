"""The coil session's graph: helmholtz_coil, magnetometer_driver and calibration_node.

    ros2 launch helmholtz_sim calibration.launch.py namespace:=mag0 backend:=sim \
        sensor_config:=/path/to/sensor.yaml

Every node runs in ``namespace`` (its topics and services are relative), with the installed
params files of ``config/`` and the arguments on top. The coil publishes ``/clock``; the
driver stamps its readings with that sim time. Then start the sequence with
``ros2 service call /<namespace>/helmholtz_coil/start std_srvs/srv/Trigger``.
Written for a ROS 2 Jazzy install; ``launch`` is not installable in this workspace, so this
file is checked as text (test/test_launch_files.py), not run. It is helmholtz_sim's, not
magcal_node's: it starts the simulated coil, and magcal_node depends on nothing of the lab.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare


def generate_launch_description() -> LaunchDescription:
    """Return the coil, the driver and the calibration node in one namespace."""
    namespace = LaunchConfiguration('namespace')
    backend = LaunchConfiguration('backend')
    sensor_config = LaunchConfiguration('sensor_config')
    coil_params = PathJoinSubstitution(
        [FindPackageShare('helmholtz_sim'), 'config', 'helmholtz_coil.yaml'])
    driver_params = PathJoinSubstitution(
        [FindPackageShare('magcal_node'), 'config', 'magnetometer_driver.yaml'])
    node_params = PathJoinSubstitution(
        [FindPackageShare('magcal_node'), 'config', 'calibration_node.yaml'])
    return LaunchDescription([
        DeclareLaunchArgument('namespace', default_value='',
                              description='Namespace of the three nodes (one per sensor).'),
        DeclareLaunchArgument('backend', default_value='sim',
                              description="The driver's backend: sim or serial."),
        DeclareLaunchArgument('sensor_config', default_value='',
                              description="sim: the sensor YAML ('' : built-in defaults)."),
        Node(package='helmholtz_sim', executable='helmholtz_coil', name='helmholtz_coil',
             namespace=namespace, parameters=[coil_params], output='screen'),
        Node(package='magcal_node', executable='magnetometer_driver',
             name='magnetometer_driver', namespace=namespace,
             parameters=[driver_params, {'backend': backend, 'sensor_config': sensor_config,
                                         'use_sim_time': True}],
             output='screen'),
        Node(package='magcal_node', executable='calibration_node', name='calibration_node',
             namespace=namespace, parameters=[node_params], output='screen'),
    ])
