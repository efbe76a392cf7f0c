"""One ament_python package, ihoi_ros, that installs both ihoi_core and ihoi_ros.

`colcon build` puts the console scripts in lib/ihoi_ros (setup.cfg) for `ros2 run`; a plain
`pip install -e .` puts them on the environment's bin/ PATH.
"""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'ihoi_ros'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    package_data={'ihoi_core': ['assets/*', 'weights/*']},
    data_files=[
        ('share/ament_index/resource_index/packages', [f'resource/{PACKAGE}']),
        (f'share/{PACKAGE}', ['package.xml']),
        (f'share/{PACKAGE}/launch', glob('launch/*.py')),
        (f'share/{PACKAGE}/config', glob('config/*.yaml') + glob('config/*.xml')),
    ],
    install_requires=['setuptools'],  # the pinned runtime dependencies: requirements.txt
    python_requires='>=3.10',
    zip_safe=False,
    maintainer='ihoi maintainers',
    maintainer_email='ihoi@example.com',
    description='Hand-held object reconstruction from one RGB image, with a ROS 2 node',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'ihoi = ihoi_ros.cli:main',  # the core subcommands plus bag and play
            'ihoi_node = ihoi_ros.node:main',
        ],
    },
)
