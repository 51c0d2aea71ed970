"""The magnetometer corrector: what a robot runs every day with a saved calibration.

    ros2 launch magcal_node corrector.launch.py namespace:=mag0 \
        calibration_file:=/path/to/cal.yaml output_frame:=sensor

It subscribes to ``magnetic_field`` (and, for an Ørsted calibration, ``temperature/sensor``
and ``temperature/electronics``) in ``namespace`` and publishes
``magnetic_field/calibrated``; ``~/load_calibration`` swaps the file at run time.
Written for a ROS 2 Jazzy install; ``launch`` is not installable in this workspace, so this
file is checked as text (tests/test_launch_files.py), not run.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare


def generate_launch_description() -> LaunchDescription:
    """Return the corrector node with its params file and the calibration file."""
    params = PathJoinSubstitution(
        [FindPackageShare('magcal_node'), 'config', 'magnetometer_corrector.yaml'])
    return LaunchDescription([
        DeclareLaunchArgument('namespace', default_value='',
                              description='Namespace of the sensor to correct.'),
        DeclareLaunchArgument('calibration_file',
                              description='The calibration YAML to apply (required).'),
        DeclareLaunchArgument('output_frame', default_value='sensor',
                              description='sensor (b and K) or reference (all of M).'),
        Node(package='magcal_node', executable='magnetometer_corrector',
             name='magnetometer_corrector', namespace=LaunchConfiguration('namespace'),
             parameters=[params, {
                 'calibration_file': LaunchConfiguration('calibration_file'),
                 'output_frame': LaunchConfiguration('output_frame')}],
             output='screen'),
    ])
