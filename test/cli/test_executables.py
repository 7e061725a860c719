"""The node executables: every console script but ``mre`` goes through
:mod:`mre_control.cli.executables`, and without rclpy each says so in one line, exit 2."""
from __future__ import annotations

import ast
import os
from pathlib import Path
import subprocess
import sys

import pytest

from mre_control.cli.executables import NODE_MODULES

REPO = Path(__file__).resolve().parents[2]


def _console_scripts() -> dict[str, str]:
    tree = ast.parse((REPO / 'setup.py').read_text())
    node = next(n for n in tree.body if isinstance(n, ast.Assign)
                and getattr(n.targets[0], 'id', None) == 'CONSOLE_SCRIPTS')
    pairs = (line.split(' = ') for line in ast.literal_eval(node.value))
    return {name: target for name, target in pairs}


def test_every_node_executable_goes_through_the_launcher():
    scripts = _console_scripts()
    assert scripts.pop('mre') == 'mre_control.cli:main'
    assert scripts == {name: f'mre_control.cli.executables:{name}' for name in NODE_MODULES}
    for name, module in NODE_MODULES.items():     # executable and module names agree
        assert module.rsplit('.', 1)[1] == name
        assert (REPO / (module.replace('.', '/') + '.py')).is_file(), module


@pytest.fixture
def no_rclpy(tmp_path) -> dict[str, str]:
    """An environment whose ``import rclpy`` fails as it does where rclpy is not
    installed (a package that raises ModuleNotFoundError first on the path)."""
    fake = tmp_path / 'shadow' / 'rclpy'
    fake.mkdir(parents=True)
    (fake / '__init__.py').write_text(
        "raise ModuleNotFoundError(\"No module named 'rclpy'\", name='rclpy')\n")
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join([str(fake.parent), str(REPO)])
    return env


@pytest.mark.parametrize('name', sorted(NODE_MODULES))
def test_without_rclpy_an_executable_is_one_line_and_exit_2(name, no_rclpy, tmp_path):
    exe = Path(sys.executable).with_name(name)
    if not exe.is_file():
        pytest.fail(f'{exe} is not installed: pip install -e . installs the executables')
    done = subprocess.run([str(exe)], env=no_rclpy, cwd=tmp_path, capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert lines == [f'{name}: needs the Python module rclpy, not installed here: '
                     'pip install "mre_control[ros]"'], done.stderr
