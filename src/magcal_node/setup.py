"""Install the magcal_node package (ament_python)."""

from glob import glob

from setuptools import find_packages, setup

package_name = 'magcal_node'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    package_data={package_name: ['py.typed']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
        ('share/' + package_name + '/launch', glob('launch/*.launch.py')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='magcal maintainers',
    maintainer_email='maintainers@magcal.dev',
    description='Three-axis magnetometer calibration node, driver and library.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'calibration_node = magcal_node.nodes.calibration_node.node:main',
            'magnetometer_driver = magcal_node.nodes.magnetometer_driver:main',
            'magnetometer_corrector = magcal_node.nodes.magnetometer_corrector:main',
            'magcal = magcal_node.cli:main',
        ],
    },
)
