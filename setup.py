"""Setup script for the mre_control ROS 2 (ament_python) package."""

from glob import glob
import os

from setuptools import find_packages, setup

package_name = 'mre_control'

# Console scripts: executable name, module and node name agree (style.md, Packaging).
# Add one line per executable; `ros2 run mre_control <name>` finds them through
# setup.cfg's script_dir / install_scripts.
CONSOLE_SCRIPTS = [
    'mre = mre_control.cli:main',
    'plant_simulator = mre_sim.nodes.plant_simulator:main',
    'hysteresis_observer = mre_control.nodes.hysteresis_observer:main',
    'switching_controller = mre_control.nodes.switching_controller:main',
    'current_driver = mre_control.nodes.current_driver:main',
    'bag_recorder = mre_control.nodes.bag_recorder:main',
    'bag_replay = mre_control.nodes.bag_replay:main',
    'live_bridge = mre_control.nodes.live_bridge:main',
]

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        (os.path.join('share', package_name, 'config'),
         sorted(glob('config/*.yaml') + glob('config/*.json') + glob('config/*.xml'))),
        (os.path.join('share', package_name, 'launch'), sorted(glob('launch/*.py'))),
    ],
    # ROS packages (rclpy, message packages) stay out: on a ROS install they come from
    # apt; in a plain venv requirements.txt pins their PyPI builds.
    install_requires=['numpy', 'pyyaml'],
    extras_require={'test': ['pytest', 'hypothesis']},
    zip_safe=True,
    maintainer='MRE Control Maintainers',
    maintainer_email='maintainers@mre-control.dev',
    description=(
        'ROS 2 node suite for semiactive vibration control of a quarter car with an '
        'MRE absorber (singularity-free switching adaptive controller).'
    ),
    license='Apache-2.0',
    python_requires='>=3.10',
    entry_points={
        'console_scripts': CONSOLE_SCRIPTS,
    },
)
