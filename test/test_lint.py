"""Style gates: ruff over the Python packages, mypy over the pure core."""
from pathlib import Path
import shutil
import subprocess
import sys

import pytest

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def _tool(name: str) -> str:
    path = BIN / name
    if not path.exists():
        found = shutil.which(name)
        if not found:
            pytest.skip(f'{name} is not installed (make venv installs it)')
        return found
    return str(path)


# Every file under these paths is held to ruff.toml (99 columns, sorted imports).
LINTED = ['mre_control', 'mre_sim', 'test', 'tools']


def test_ruff_clean():
    proc = subprocess.run([_tool('ruff'), 'check', *LINTED], cwd=ROOT, capture_output=True,
                          text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_mypy_core():
    proc = subprocess.run([_tool('mypy'), '--ignore-missing-imports', 'mre_control/core'],
                          cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
