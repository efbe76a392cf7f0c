"""One ament_python package, ihoi_ros, that installs both ihoi_core and ihoi_ros.

`colcon build` puts the console scripts in lib/ihoi_ros (setup.cfg) for `ros2 run`; a plain
`pip install -e .` puts them on the environment's bin/ PATH.
"""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'ihoi_ros'
# Research-only and optional dependencies, pinned: `pip install -e .[data,eval,batch]`. The
# runtime's pins are in requirements.txt; the node and `ihoi reconstruct` / `ihoi bag` need none
# of these.
EXTRAS = {
    # ihoi_core.data: exact mesh SDF and winding numbers, Embree ray casting, quadric
    # simplification (pure PyPI wheels, no Debian packages).
    'data': ['libigl==2.6.3', 'embreex==4.4.0.post1', 'fast-simplification==0.2.0'],
    # ihoi_core.evaluation: physics of the simulation-displacement metric (`ihoi eval-refine`).
    'eval': ['pybullet==3.2.7'],
    # `ihoi batch`: many bags on Ray, Parquet tables (pyarrow 22+ needs NumPy 2, which MediaPipe
    # 0.10.21 cannot use).
    'batch': ['ray==2.60.0', 'pyarrow==21.0.0'],
    'test': ['pytest==8.3.3'],
}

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
    extras_require=EXTRAS,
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
