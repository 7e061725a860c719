"""Bad input to any ``mre`` subcommand: one line ``mre <command>: error: ...`` on stderr,
exit code 2, no traceback; a bad ``--set`` names the key as written and lists every
valid key."""
from __future__ import annotations

import os
from pathlib import Path
import subprocess
import sys

import pytest

from mre_control.cli import main

ROOT = Path(__file__).resolve().parents[2]
MISSING = 'no/such/path'


def mre(argv: list[str], capsys) -> tuple[int, list[str]]:
    """Exit code and stderr lines of ``mre argv`` (argparse's own errors exit)."""
    try:
        rc = main(argv)
    except SystemExit as exc:
        rc = exc.code
    return rc, capsys.readouterr().err.splitlines()


def one_error(argv: list[str], capsys, command: str) -> str:
    rc, err = mre(argv, capsys)
    assert rc == 2, (argv, rc, err)
    assert len(err) == 1, err
    assert err[0].startswith(f'mre {command}: error: '), err[0]
    assert 'Traceback' not in err[0] and 'PosixPath' not in err[0]
    return err[0]


@pytest.fixture
def not_yaml(tmp_path) -> Path:
    path = tmp_path / 'notes.txt'
    path.write_text('just a line of text\n')
    return path


CASES = [
    (['top', '--bag', MISSING, '--once'], 'top', MISSING),
    (['top', '--window', '0', '--bag', MISSING], 'top', '--window'),
    (['simulate', '--params', MISSING], 'simulate', f'{MISSING}: no such file'),
    (['report', MISSING, '--no-output'], 'report', MISSING),
    (['bag', 'info', MISSING], 'bag info', MISSING),
    (['bag', 'repair', MISSING], 'bag repair', MISSING),
    (['simulate', '--set', 'plant.ms=-2'], 'simulate', 'plant.ms=-2'),
    (['simulate', '--set', 'nominal.k0a=x'], 'simulate', "nominal.k0a='x'"),
    (['simulate', '--set', 'controller.k_sliding=-1'], 'simulate', 'controller.k_sliding='),
    (['simulate', '--set', 'observer.c6=-1'], 'simulate', 'observer.c6=-1'),
    (['simulate', '--set', 'road.height=abc'], 'simulate', "road.height='abc'"),
    (['simulate', '--set', 'substeps=0.5'], 'simulate', 'substeps=0.5'),
    (['simulate', '--set', 'plant_set=nope'], 'simulate', "plant_set='nope'"),
    (['simulate', '--set', 'no_equals_sign'], 'simulate', 'key=value'),
    (['simulate', '--strategy', 'nope'], 'simulate', "invalid choice: 'nope'"),
    (['simulate', '--duration', '-1'], 'simulate', 'duration=-1'),
    (['run', '--params', MISSING], 'run', f'{MISSING}: no such file'),
    (['run', '--set', 'plant.ms=-2'], 'run', 'plant.ms=-2'),
    (['run', '--set', 'observer.c6=abc'], 'run', "observer.c6='abc'"),
    (['run', '--single-process', '--layout', 'split'], 'run', '--single-process'),
    (['identify', MISSING], 'identify', MISSING),
    (['study', MISSING, '--workers', '0'], 'study', MISSING),
    (['tune', MISSING, '--workers', '0'], 'tune', MISSING),
    (['bench', '--repeats', '0'], 'bench', '--repeats'),
    (['bench', '--study', '--suite'], 'bench', '--study'),
    (['bench', '--study', '--study-runs', '0'], 'bench', '--study-runs'),
    (['bench', '--study', '--study-batches', '2.5'], 'bench', '--study-batches'),
    (['bench', '--study', '--study-repeats', '0'], 'bench', '--study-repeats'),
    (['bench', '--study', '--study-trials', '-1'], 'bench', '--study-trials'),
    (['bench', '--study', '--study-batches', 'x'], 'bench', '--study-batches'),
    ([], '', 'required'),
]


@pytest.mark.parametrize('argv,command,shown', CASES, ids=[' '.join(c[0]) for c in CASES])
def test_bad_input_is_one_line_and_exit_2(argv, command, shown, capsys, tmp_path,
                                          monkeypatch):
    monkeypatch.chdir(tmp_path)           # whatever a command would write lands here
    if argv[:1] in (['study'], ['tune']):
        argv = [*argv, '--out', str(tmp_path / 'o')]
    line = one_error(argv, capsys, command) if command else mre(argv, capsys)[1][0]
    assert shown in line, line


def test_a_file_that_is_not_a_params_file(not_yaml, capsys, tmp_path):
    for cmd in ('simulate', 'run'):
        line = one_error([cmd, '--params', str(not_yaml), '--out', str(tmp_path / cmd)],
                         capsys, cmd)
        assert str(not_yaml) in line and 'ros__parameters' in line


def test_a_directory_that_is_not_a_bag(tmp_path, capsys):
    line = one_error(['report', str(tmp_path), '--no-output'], capsys, 'report')
    assert 'metadata.yaml' in line and 'mre bag repair' in line


def test_an_output_directory_that_is_a_file(not_yaml, capsys):
    line = one_error(['simulate', '--duration', '0.01', '--quiet', '--out', str(not_yaml)],
                     capsys, 'simulate')
    assert str(not_yaml) in line


GROUPS = ('plant.{', 'nominal.{', 'observer.{', 'road.{', 'k_sliding', 'lam', 'strategy',
          'substeps', 'plant_set', 'nominal_set')


@pytest.mark.parametrize('command', ['simulate', 'run'])
def test_an_unknown_key_lists_every_group_and_the_nearest(command, capsys, tmp_path):
    line = one_error([command, '--set', 'k_slidng=5', '--out', str(tmp_path)], capsys,
                     command)
    assert "k_slidng='5'" in line and 'did you mean k_sliding' in line
    for group in GROUPS:
        assert group in line, group


@pytest.mark.parametrize('key,nearest', [('plant.mss', 'plant.ms'), ('ms', 'plant.ms'),
                                         ('road.hieght', 'road.height'),
                                         ('observer.c7', 'observer.c6')])
def test_did_you_mean_looks_within_the_group(key, nearest, capsys, tmp_path):
    line = one_error(['simulate', '--set', f'{key}=1', '--out', str(tmp_path)], capsys,
                     'simulate')
    assert f'{key}=' in line and f'did you mean {nearest}' in line
    assert all(group in line for group in GROUPS)


def test_road_keys_follow_the_scenario(capsys, tmp_path):
    # road.height is the bump's; the sine road has amplitude and frequency
    line = one_error(['simulate', '--scenario', 'sine', '--set', 'road.height=1', '--out',
                      str(tmp_path)], capsys, 'simulate')
    assert 'road.{amplitude, frequency}' in line


@pytest.mark.parametrize('argv', [['top', '--bag', MISSING, '--once'],
                                  ['simulate', '--params', MISSING]])
def test_the_executable_prints_no_traceback(argv, tmp_path):
    env = {**os.environ, 'PYTHONPATH': str(ROOT)}
    proc = subprocess.run([sys.executable, '-m', 'mre_control.cli', *argv], cwd=tmp_path,
                          env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.count('\n') == 1 and 'Traceback' not in proc.stderr, proc.stderr
    assert proc.stderr.startswith(f'mre {argv[0]}: error: {MISSING}: ')
