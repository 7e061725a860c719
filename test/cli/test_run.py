"""`mre run`'s process layout and CPU options (no ROS graph: only the parsing)."""
from __future__ import annotations

import pytest

from mre_control.cli import build_parser
from mre_control.cli.run import run_cpu_plan, run_layout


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


@pytest.mark.parametrize('argv, env, spec', [
    ([], {}, None),                    # auto under the default SCHED_FIFO 50: unpinned
    (['--rt-priority', '0'], {}, '1/0'),                     # auto, normal scheduling
    ([], {'MRE_RT_PRIORITY': '0'}, '1/0'),
    ([], {'MRE_CPUS': '0/1'}, '0/1'),                        # the environment's
    (['--cpus', '1/'], {'MRE_CPUS': '0/1'}, '1/'),           # the option beats it
    (['--cpus', 'none'], {}, None),
    (['--rt-priority', '50'], {'MRE_RT_PRIORITY': '0'}, None),   # the option beats it
    ([], {'MRE_RT_PRIORITY': '50'}, None),
    (['--layout', 'single', '--rt-priority', '0'], {}, None),
    (['--rt-priority', '50', '--cpus', '1/0'], {}, '1/0'),   # asked for: pinned anyway
])
def test_the_cpu_plan_from_its_options(monkeypatch, argv, env, spec):
    import os
    monkeypatch.setattr(os, 'sched_getaffinity', lambda pid: {0, 1})
    args = build_parser().parse_args(['run', *argv])
    plan = run_cpu_plan(args, run_layout(args), 1000.0, env)
    assert (plan.spec() if plan else None) == spec


def test_a_cpu_plan_that_cannot_be_used_is_refused_before_anything_starts(capsys, tmp_path):
    import os
    missing = max(os.sched_getaffinity(0)) + 1
    args = build_parser().parse_args(['run', '--cpus', f'{missing}/0', '--duration', '1',
                                      '--out', str(tmp_path / 'out')])
    assert args.func(args) == 2
    assert f'CPU {missing} is not available here' in capsys.readouterr().err
    with pytest.raises(SystemExit):
        build_parser().parse_args(['run', '--cpus', 'fast'])
