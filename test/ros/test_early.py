"""mre_control.ros.early: which processes are node processes; a signal while a node
imports is noted, not raised (the exit code stays 0)."""
from __future__ import annotations

import os
from pathlib import Path
import re
import signal
import subprocess
import sys

import pytest

from mre_control.ros.early import NODE_EXECUTABLES, is_node_process

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize('argv, node', [
    (['python', '-m', 'mre_control.nodes.current_driver', '--ros-args'], True),
    (['python', '-m', 'mre_sim.nodes.plant_simulator'], True),
    (['python', '-m', 'mre_control.runtime.suite_process', '--nodes', 'a'], True),
    (['python', '/x/lib/mre_control/hysteresis_observer', '--ros-args'], True),
    (['python', '-u', '/x/lib/mre_control/bag_recorder'], True),
    (['python', '-m', 'mre_control.cli', 'run'], False),
    (['python', '/x/bin/mre', 'run'], False),
    (['python', '-m', 'pytest', 'test'], False),
    (['python', '-c', 'import mre_control'], False),
])
def test_node_processes_are_the_node_executables_and_modules(argv, node):
    assert is_node_process(argv) is node


def test_the_node_executables_are_setup_pys_console_scripts_but_mre():
    text = (ROOT / 'setup.py').read_text()
    block = text[text.index('CONSOLE_SCRIPTS = ['):text.index(']', text.index('CONSOLE_SCRIPTS'))]
    names = set(re.findall(r"'(\w+) = ", block))
    assert names - {'mre'} == NODE_EXECUTABLES


def test_a_signal_during_the_imports_is_a_clean_exit():
    """SIGTERM while the node still imports (the handler of ros.early is on from the
    package's first line): the process exits 0 without starting a node."""
    code = ('import os, signal, sys; sys.orig_argv[1:] = ["-m", '
            '"mre_control.nodes.current_driver"]; import mre_control; '
            'os.kill(os.getpid(), signal.SIGTERM); os.kill(os.getpid(), signal.SIGINT); '
            'from mre_control.ros import early; print(early.received); '
            'from mre_control.ros.process import run_nodes; '
            'sys.exit(run_nodes([lambda: 1 / 0]))')
    done = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          timeout=60, env={**os.environ, 'MRE_RT_PRIORITY': '0'})
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == str([int(signal.SIGTERM), int(signal.SIGINT)])
