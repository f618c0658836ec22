"""Build script of the terrain_som ament_python package."""

from glob import glob

from setuptools import find_packages, setup

package_name = 'terrain_som'

# Runtime libraries. On a robot they come from rosdep (package.xml); in a venv without
# a system ROS they come from this extra.  The ROS 2 wheels themselves are never in
# install_requires: on a robot they would shadow the system rclpy (see requirements-ros.txt).
PIP_RUNTIME = [
    'numpy>=1.26',
    'scikit-learn>=1.4',
    'rosbags>=0.11,<0.12',
    'scipy>=1.10',
    'numba>=0.59',
    'scikit-image>=0.22',
    'matplotlib>=3.8',
    'tqdm>=4.60',
    'pyyaml>=6',
    'imufusion>=1.3,<2',  # raw-IMU attitude for c3 (docs/raw_imu.md)
]
TEST = [
    'pytest>=8',
    'pytest-timeout>=2',
    'hypothesis>=6.100',
    'ruff>=0.5',
    'minisom>=2.3',
    'opencv-python-headless>=4.8',  # the tests compare our CIELAB with OpenCV's
    'colcon-common-extensions>=0.3',
    'catkin_pkg>=1.0',
]

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml') + glob('config/*.xml')),
        ('share/' + package_name + '/launch', glob('launch/*.launch.py')),
        ('share/' + package_name + '/rviz', glob('rviz/*.rviz')),
    ],
    install_requires=['setuptools'],
    extras_require={'pip': PIP_RUNTIME, 'test': TEST},
    zip_safe=True,
    maintainer='terrain_som maintainers',
    maintainer_email='terrain-som@example.org',
    description='Online SOM learning of hexapod traversal cost, costmap and planner for ROS 2',
    license='Apache-2.0',
    python_requires='>=3.10',
    entry_points={
        'console_scripts': [
            'feature_node = terrain_som.ros.nodes.feature_node:main',
            'proprioception_node = terrain_som.ros.nodes.proprioception_node:main',
            'learner_node = terrain_som.ros.nodes.learner_node:main',
            'costmap_node = terrain_som.ros.nodes.costmap_node:main',
            'planner_node = terrain_som.ros.nodes.planner_node:main',
            'terrain_som = terrain_som.cli:main',
        ],
    },
)
