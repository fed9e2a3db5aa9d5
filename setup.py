"""Install wmr_control as an ament_python package (colcon) or with pip."""

from glob import glob

from setuptools import setup

package_name = 'wmr_control'

# Every executable: `ros2 run wmr_control <name>` after colcon build.
console_scripts = [
    'study = wmr_control.cli.study:main',
    'tracker = wmr_control.cli.tracker:main',
    'trajectory_publisher = wmr_control.nodes.trajectory_publisher:main',
    'path_to_trajectory = wmr_control.nodes.path_to_trajectory:main',
    'kinematic_controller = wmr_control.nodes.kinematic_controller:main',
    'dynamic_controller = wmr_control.nodes.dynamic_controller:main',
    'sim_plant = wmr_sim.sim_plant:main',
    'recorder = wmr_control.nodes.recorder:main',
    'analyze = wmr_control.cli.analyze:main',
    'bag_recover = wmr_control.io.bag:recover_main',
    'serial_bridge = wmr_control.nodes.serial_bridge:main',
    'identify = wmr_control.cli.identify:main',
    'calibrate = wmr_control.cli.calibrate:main',
    'bringup = wmr_control.cli.bringup:main',
    'viewer = wmr_control.nodes.viewer:main',
]

setup(
    name=package_name,
    version='0.1.0',
    packages=['wmr_control', 'wmr_control.cli', 'wmr_control.core', 'wmr_control.io',
              'wmr_control.nodes', 'wmr_control.ros', 'wmr_sim'],
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml') + glob('config/*.json')),
        ('share/' + package_name + '/launch', glob('launch/*.launch.xml')),
        ('share/' + package_name + '/rosdep', ['rosdep/wmr_control.yaml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='wmr_control developers',
    maintainer_email='wmr-control@example.com',
    description='Kanayama + computed-torque trajectory tracking for differential-drive robots',
    license='Apache-2.0',
    entry_points={'console_scripts': console_scripts},
)
