"""What ``mre`` says when a command needs a module that is not installed: one line naming
the module and the one command that brings it, instead of a traceback.

The ROS 2 modules (rclpy, the message packages, ament_index_python) come from a ROS
install or from the PyPI builds of the ``ros`` extra; the others are pip distributions
that ``install_requires`` names, which a ROS install (colcon, rosdep) may lack.
"""
from __future__ import annotations

from pathlib import Path
import sys

ROS_SETUP = Path('/opt/ros/jazzy/setup.bash')
"""The ROS 2 Jazzy environment of an apt install."""
ROS_MODULES = ('rclpy', 'rcl_interfaces', 'rosidl_runtime_py', 'rosidl_parser', 'rpyutils',
               'ament_index_python', 'builtin_interfaces', 'rosgraph_msgs', 'std_msgs',
               'sensor_msgs', 'geometry_msgs', 'diagnostic_msgs', 'action_msgs',
               'unique_identifier_msgs', 'type_description_interfaces', 'service_msgs')
"""Top-level modules of ROS 2 packages the commands import."""
PIP_NAMES = {
    'numpy': 'numpy', 'yaml': 'pyyaml', 'mcap': 'mcap', 'mcap_ros2': 'mcap-ros2-support',
    'rosbags': 'rosbags', 'matplotlib': 'matplotlib', 'scipy': 'scipy', 'psutil': 'psutil',
    'foxglove': 'foxglove-sdk', 'dask': 'dask[distributed]', 'distributed': 'dask[distributed]',
    'optuna': 'optuna', 'pyarrow': 'pyarrow', 'pytest': 'pytest', 'hypothesis': 'hypothesis',
}
"""Top-level module -> the pip requirement that installs it."""


def install_hint(module: str, ros_setup: Path = ROS_SETUP) -> str | None:
    """The one command that brings top-level ``module``, or None for a module that is
    not a dependency of the package (a bug, not an install problem)."""
    if module in ROS_MODULES or module.endswith(('_msgs', '_interfaces')):
        if ros_setup.is_file():
            return f'source {ros_setup}'
        return 'pip install "mre_control[ros]"'
    if module in PIP_NAMES:
        return f'pip install "{PIP_NAMES[module]}"'
    return None


def missing_module_line(exc: ImportError, command: str = 'mre',
                        ros_setup: Path = ROS_SETUP) -> str | None:
    """``mre run: needs the Python module rclpy, not installed here: pip install
    "mre_control[ros]"``, or None when ``exc`` is not a missing dependency."""
    name = getattr(exc, 'name', None) or ''
    module = name.split('.')[0]
    hint = install_hint(module, ros_setup) if module else None
    if hint is None:
        return None
    return f'{command}: needs the Python module {module}, not installed here: {hint}'


def exit_missing(exc: ImportError, command: str = 'mre') -> int:
    """Print :func:`missing_module_line` on stderr and return exit code 2; re-raise
    ``exc`` when it is not a missing dependency (a bug, which keeps its traceback)."""
    line = missing_module_line(exc, command)
    if line is None:
        raise exc
    print(line, file=sys.stderr)
    return 2
