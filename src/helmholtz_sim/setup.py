"""Install the helmholtz_sim package (ament_python)."""

from glob import glob

from setuptools import find_packages, setup

package_name = 'helmholtz_sim'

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
    description='Simulated calibration labs: a three-axis Helmholtz coil, and a rotating '
                "platform in the Earth's field with a scalar reference (Orsted), and a robot "
                'turned by hand (tumbling_robot), and a multirotor in flight (drone).',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'helmholtz_coil = helmholtz_sim.helmholtz_coil:main',
            'orbit = helmholtz_sim.orbit:main',
            'rotating_platform = helmholtz_sim.rotating_platform:main',
            'scalar_reference = helmholtz_sim.scalar_reference:main',
            'tumbling_robot = helmholtz_sim.tumbling_robot:main',
            'drone = helmholtz_sim.drone:main',
        ],
        # `magcal session`: a subcommand of magcal_node's command line, which finds it here.
        'magcal.commands': [
            'session = helmholtz_sim.session.command',
        ],
    },
)
