"""The package as a Python user installs it: ``python -m build`` makes an sdist and a
wheel (the wheel built from the sdist, so a file the sdist lacks fails here), and the
wheel goes into a fresh venv outside the repository, where the commands run.

Offline: the fresh venv gets no index. Its site-packages links the distributions the
wheel requires (``install_requires`` and the ``ros`` extra, and theirs, recursively)
from the venv running the tests, which ``make venv`` filled from the exact pins; pip
then finds them installed, installs the wheel alone and ``pip check`` verifies that
the pinned set satisfies the wheel's ranges.
"""
from __future__ import annotations

import importlib.metadata as metadata
import json
import os
from pathlib import Path
import shutil
import subprocess
import sys
import sysconfig
import zipfile

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
import pytest

REPO = Path(__file__).resolve().parents[1]
SOURCE_ENTRIES = ('package.xml', 'setup.py', 'setup.cfg', 'pyproject.toml', 'MANIFEST.in',
                  'README.md', 'resource', 'mre_control', 'mre_sim', 'config', 'launch',
                  'requirements.txt', 'requirements-dev.txt', 'requirements-ros.txt')
COPY_IGNORE = shutil.ignore_patterns('__pycache__', '*.pyc', '*.egg-info', '*.so')
EXTRAS = {'ros'}
"""The wheel's extras the commands below need (rclpy for mre run)."""
OUTSIDE_SITE = ('../../', '../../../share/')
"""Where ROS wheels put files beside site-packages that the run needs: the shared
libraries in <venv>/lib and the ament index in <venv>/share."""


def wheel_requirements(wheel: Path) -> list[Requirement]:
    """The Requires-Dist lines of a wheel's METADATA."""
    with zipfile.ZipFile(wheel) as z:
        name = next(n for n in z.namelist() if n.endswith('.dist-info/METADATA'))
        text = z.read(name).decode()
    return [Requirement(line.split(':', 1)[1].strip()) for line in text.splitlines()
            if line.startswith('Requires-Dist:')]


def closure(requirements: list[Requirement], extras: set[str]) -> set[str]:
    """Names of the installed distributions that ``requirements`` (with ``extras``)
    need, recursively."""
    todo = [(r, extras) for r in requirements]
    done: set[tuple[str, frozenset[str]]] = set()
    names: set[str] = set()
    while todo:
        req, active = todo.pop()
        if req.marker is not None and not any(req.marker.evaluate({'extra': e})
                                              for e in (active or {''})):
            continue
        key = (canonicalize_name(req.name), frozenset(req.extras))
        if key in done:
            continue
        done.add(key)
        names.add(key[0])
        dist = metadata.distribution(req.name)
        todo += [(Requirement(r), set(req.extras)) for r in dist.requires or []]
    return names


def link_distributions(names: set[str], site: Path) -> None:
    """Symlink the installed files of the distributions ``names`` into the fresh venv
    whose site-packages is ``site``: each top-level entry of site-packages, and the
    files under :data:`OUTSIDE_SITE`. (Plain string paths, each entry once: the ROS
    wheels list some 20 000 files, and a Path.resolve() for each took seconds.)"""
    here = os.path.realpath(sysconfig.get_paths()['purelib'])
    into = os.path.realpath(site)
    tops: set[str] = set()
    outside: set[str] = set()
    for name in sorted(names):
        for f in metadata.distribution(name).files or []:
            rel = str(f)
            if not rel.startswith('..'):
                tops.add(rel.split('/')[0])
            elif rel.startswith(OUTSIDE_SITE) and rel.count('/') >= 2:
                outside.add(os.path.normpath(rel))
    made: set[str] = set()
    for rel in sorted(tops) + sorted(outside):
        source = os.path.normpath(os.path.join(here, rel))
        target = os.path.normpath(os.path.join(into, rel))
        if os.path.exists(source) and not os.path.lexists(target):
            parent = os.path.dirname(target)
            if parent not in made:
                os.makedirs(parent, exist_ok=True)
                made.add(parent)
            os.symlink(source, target)


@pytest.fixture(scope='module')
def installed(tmp_path_factory):
    """(venv, environment, dist dir): the wheel built here, installed in a fresh venv."""
    tmp = tmp_path_factory.mktemp('install')
    src = tmp / 'src'
    src.mkdir()
    for entry in SOURCE_ENTRIES:
        path = REPO / entry
        if path.is_dir():
            shutil.copytree(path, src / entry, ignore=COPY_IGNORE)
        else:
            shutil.copy2(path, src / entry)
    env = {k: v for k, v in os.environ.items()
           if k not in ('PYTHONPATH', 'LD_LIBRARY_PATH', '_ROS_WHEELS_BOOTSTRAP_COMPLETE')}
    env.update(PIP_NO_INDEX='1', PIP_DISABLE_PIP_VERSION_CHECK='1')
    built = subprocess.run([sys.executable, '-m', 'build', '--no-isolation', '--outdir',
                            str(tmp / 'dist'), str(src)], env=env, capture_output=True,
                           text=True, timeout=600)
    assert built.returncode == 0, built.stdout[-3000:] + built.stderr[-3000:]
    wheel = next((tmp / 'dist').glob('mre_control-*.whl'))
    venv = tmp / 'venv'
    base = getattr(sys, '_base_executable', sys.executable)
    subprocess.run([base, '-m', 'venv', '--without-pip', str(venv)], check=True, timeout=120)
    site = Path(subprocess.run(
        [str(venv / 'bin' / 'python'), '-c', 'import sysconfig; '
         "print(sysconfig.get_paths()['purelib'])"], env=env, capture_output=True,
        text=True, check=True, timeout=60).stdout.strip())
    link_distributions(closure(wheel_requirements(wheel), EXTRAS) | {'pip'}, site)
    pip = subprocess.run([str(venv / 'bin' / 'python'), '-m', 'pip', 'install', '--no-index',
                          f'{wheel}[{",".join(sorted(EXTRAS))}]'], env=env,
                         capture_output=True, text=True, timeout=300, cwd=tmp)
    assert pip.returncode == 0, pip.stdout[-3000:] + pip.stderr[-3000:]
    return venv, env, tmp


def _run(installed, *argv: str, timeout: float = 120) -> subprocess.CompletedProcess:
    venv, env, tmp = installed
    return subprocess.run([str(venv / 'bin' / argv[0]), *argv[1:]], env=env, cwd=tmp,
                          capture_output=True, text=True, timeout=timeout)


WHERE = ('import mre_control; from mre_control.runtime.package import package_file; '
         "print(mre_control.__file__); print(package_file('config/mre_control.yaml')); "
         "print(package_file('config/fastdds.xml'))")


@pytest.fixture(scope='module')
def commands(installed) -> dict[str, subprocess.CompletedProcess]:
    """The installed commands that do not run in real time, all started at once (each
    spends most of its time starting Python and importing; none writes where another
    reads): name -> CompletedProcess."""
    venv, env, tmp = installed
    argvs = {
        'pip check': ('python', '-m', 'pip', 'check'),
        'where': ('python', '-c', WHERE),
        'help': ('mre', '--help'),
        'simulate': ('mre', 'simulate', '--scenario', 'bump', '--duration', '0.5', '--quiet',
                     '--out', str(tmp / 'sim')),
        'report': ('mre', 'report', str(REPO / 'bags' / 'bump_proposed'), '--out',
                   str(tmp / 'report')),
    }
    procs = {name: subprocess.Popen([str(venv / 'bin' / argv[0]), *argv[1:]], env=env,
                                    cwd=tmp, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                    text=True) for name, argv in argvs.items()}
    done = {}
    try:
        for name, proc in procs.items():
            out, err = proc.communicate(timeout=300)
            done[name] = subprocess.CompletedProcess(proc.args, proc.returncode, out, err)
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    return done


@pytest.mark.slow
def test_the_build_makes_an_sdist_and_a_wheel_with_the_package_data(installed):
    _, _, tmp = installed
    (sdist,) = (tmp / 'dist').glob('mre_control-*.tar.gz')
    (wheel,) = (tmp / 'dist').glob('mre_control-*.whl')
    with zipfile.ZipFile(wheel) as z:
        names = z.namelist()
    data = [n.split('.data/data/', 1)[1] for n in names if '.data/data/' in n]
    for shipped in ('share/mre_control/config/mre_control.yaml',
                    'share/mre_control/config/fastdds.xml',
                    'share/mre_control/launch/suite.launch.py',
                    'share/mre_control/package.xml',
                    'share/ament_index/resource_index/packages/mre_control'):
        assert shipped in data, shipped


@pytest.mark.slow
def test_pip_check_passes_and_the_package_is_the_installed_one(installed, commands):
    venv, _, tmp = installed
    check = commands['pip check']
    assert check.returncode == 0, check.stdout + check.stderr
    where = commands['where']
    assert where.returncode == 0, where.stderr
    lines = [Path(line) for line in where.stdout.split()]
    assert all(p.is_relative_to(venv) for p in lines), lines        # not the repository
    assert lines[1] == venv / 'share' / 'mre_control' / 'config' / 'mre_control.yaml'


@pytest.mark.slow
def test_the_commands_run_from_the_installed_wheel(installed, commands):
    _, _, tmp = installed
    helped = commands['help']
    assert helped.returncode == 0 and 'simulate' in helped.stdout, helped.stderr
    sim = commands['simulate']
    assert sim.returncode == 0, sim.stderr
    assert 'engine native' in sim.stderr                   # built with a compiler here
    doc = json.loads((tmp / 'sim' / 'run.json').read_text())
    assert doc['engine'] == 'native' and doc['duration'] == 0.5
    report = commands['report']
    assert report.returncode == 0, report.stdout + report.stderr
    assert (tmp / 'report' / 'metrics.json').is_file()


@pytest.mark.slow
@pytest.mark.ros
def test_mre_run_from_the_installed_wheel(installed):
    _, _, tmp = installed
    # alone (real time, 1 kHz); 0.5 s of it: what is checked is where it ran from
    run = _run(installed, 'mre', 'run', '--duration', '0.5', '--no-record', '--quiet',
               '--out', str(tmp / 'run'), timeout=180)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    suite = json.loads((tmp / 'run' / 'run.json').read_text())['suite']
    assert suite['end'] == 'finished'
    package = Path(suite['params_files'][0])
    assert package.is_relative_to(tmp / 'venv' / 'share'), package
