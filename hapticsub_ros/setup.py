"""ament_python package definition of hapticsub_ros."""
from glob import glob
import os

from setuptools import find_packages, setup

PACKAGE = 'hapticsub_ros'


def tree(folder):
    """Return data_files entries that install `folder` under share/<package>/<folder>."""
    entries = []
    for root, _dirs, files in os.walk(folder):
        paths = [os.path.join(root, f) for f in files if not f.endswith('.pyc')]
        if paths:
            entries.append((os.path.join('share', PACKAGE, root), paths))
    return entries


setup(
    name=PACKAGE,
    version='0.2.0',
    packages=find_packages(exclude=['test', 'test.*', 'benchmarks']),
    data_files=[
        ('share/ament_index/resource_index/packages', [f'resource/{PACKAGE}']),
        (f'share/{PACKAGE}', ['package.xml']),
        (f'share/{PACKAGE}/launch', glob('launch/*.launch.py')),
    ] + tree('config') + tree('bags'),
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='hapticsub_ros maintainers',
    maintainer_email='maintainers@hapticsub.invalid',
    description='Haptic subdivision soft-tissue simulation for ROS 2 Jazzy',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'device_driver = hapticsub_ros.nodes.device_driver:main',
            'simulation = hapticsub_ros.nodes.simulation:main',
            'calibration = hapticsub_ros.nodes.calibration:main',
            'hapticsub = hapticsub_ros.tools.cli:main',
        ],
    },
)
