"""The node executables (``ros2 run mre_control <name>``, ``ros2 launch``): each imports
its node module only when it runs, so a missing dependency (rclpy in a venv without the
``ros`` extra, a message package on a partial ROS install) is one line naming the module
and the command that brings it, exit 2, instead of a traceback from the import.
"""
from __future__ import annotations

import importlib
from typing import Callable

from mre_control.cli.requires import exit_missing

NODE_MODULES = {
    'plant_simulator': 'mre_sim.nodes.plant_simulator',
    'hysteresis_observer': 'mre_control.nodes.hysteresis_observer',
    'switching_controller': 'mre_control.nodes.switching_controller',
    'current_driver': 'mre_control.nodes.current_driver',
    'state_estimator': 'mre_control.nodes.state_estimator',
    'bag_recorder': 'mre_control.nodes.bag_recorder',
    'bag_replay': 'mre_control.nodes.bag_replay',
    'live_bridge': 'mre_control.nodes.live_bridge',
}
"""Executable name -> the module whose ``main()`` it runs."""


def run_executable(name: str) -> int:
    """Import the node module of executable ``name`` and run its ``main()``; exit code 2
    with one line on stderr when a dependency is missing."""
    try:
        module = importlib.import_module(NODE_MODULES[name])
    except ImportError as exc:
        return exit_missing(exc, name)
    return module.main()


def _entry(name: str) -> Callable[[], int]:
    def main() -> int:
        return run_executable(name)
    main.__name__ = name
    main.__doc__ = f'The ``{name}`` executable: :func:`run_executable` ``({name!r})``.'
    return main


plant_simulator = _entry('plant_simulator')
hysteresis_observer = _entry('hysteresis_observer')
switching_controller = _entry('switching_controller')
current_driver = _entry('current_driver')
state_estimator = _entry('state_estimator')
bag_recorder = _entry('bag_recorder')
bag_replay = _entry('bag_replay')
live_bridge = _entry('live_bridge')
