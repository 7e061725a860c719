"""`mre run`'s process layout options (no ROS graph: only the parsing)."""
from __future__ import annotations

import pytest

from mre_control.cli import build_parser
from mre_control.cli_run import run_layout


@pytest.mark.parametrize('argv, layout', [
    ([], 'nodes'),
    (['--layout', 'split'], 'split'),
    (['--single-process'], 'single'),
    (['--layout', 'single'], 'single'),
    (['--single-process', '--layout', 'single'], 'single'),
])
def test_the_layout_from_its_options(argv, layout):
    assert run_layout(build_parser().parse_args(['run', *argv])) == layout


def test_single_process_and_another_layout_are_refused(capsys):
    args = build_parser().parse_args(['run', '--single-process', '--layout', 'split'])
    with pytest.raises(ValueError, match='give one of them'):
        run_layout(args)
    assert args.func(args) == 2                       # before anything starts
    assert 'give one of them' in capsys.readouterr().err
    with pytest.raises(SystemExit):
        build_parser().parse_args(['run', '--layout', 'ring'])
