"""`mre run`'s process layout, CPU options and the parameter overrides it gives the nodes
(no ROS graph: only the parsing)."""
from __future__ import annotations

import argparse

import pytest

from mre_control.cli import build_parser
from mre_control.cli.run import run_cpu_plan, run_layout
from mre_control.core.errors import ParameterError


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


def _overrides(argv, monitor_subscribes=True, extra_readers=()):
    from mre_control.cli.run import build_overrides
    from mre_control.runtime.suite import default_params_file, read_params_file
    args = build_parser().parse_args(['run', *argv])
    return build_overrides(args, read_params_file(default_params_file()),
                           extra_readers=list(extra_readers),
                           monitor_subscribes=monitor_subscribes)


def test_default_sensors_leave_the_loop_as_it_was():
    out = _overrides([])
    assert 'state_estimator' not in out
    assert 'sensors' not in out['plant_simulator'] and 'state_source' not in out[
        'plant_simulator']
    assert out['plant_simulator']['wait_for_nodes'].split(',') == [
        'hysteresis_observer', 'switching_controller', 'current_driver', 'mre_run_monitor']


def test_rig_sensors_put_the_estimator_between_plant_and_controller():
    out = _overrides(['--sensors', 'rig', '--strategy', 'passive', '--set', 'passive_current=1.5'],
                     monitor_subscribes=False, extra_readers=['bag_recorder'])
    plant, est = out['plant_simulator'], out['state_estimator']
    assert plant['sensors'] == est['sensors'] == 'typical'
    assert plant['state_source'] == 'estimator'
    # the plant waits for the estimator (sensors) and the recorder (truth); the estimator
    # for the loop's readers of /mre/state
    assert plant['wait_for_nodes'].split(',') == ['state_estimator', 'bag_recorder']
    assert plant['min_subscribers'] == 2
    assert est['wait_for_nodes'].split(',') == [
        'hysteresis_observer', 'switching_controller', 'current_driver', 'bag_recorder']
    # the passive strategy's initial current reaches the estimator too (its applied current)
    assert est['initial_current'] == plant['initial_current'] > 0.0


@pytest.mark.parametrize('argv, plant', [([], 'simulator'), (['--plant', 'external'], 'external'),
                                         (['--no-plant'], 'external')])
def test_the_plant_option(argv, plant):
    assert build_parser().parse_args(['run', *argv]).plant == plant


def _args(**kw):
    base = dict(set=[], scenario=None, strategy=None, rate=None, lockstep=False,
                duration=None)
    return argparse.Namespace(**{**base, **kw})


def test_mre_run_settings_become_node_overrides():
    from mre_control.cli.run import build_overrides
    from mre_control.runtime.suite import default_params_file, read_params_file
    base = read_params_file(default_params_file())
    ov = build_overrides(_args(set=['k_sliding=5', 'nominal.k0a=2e4', 'road.frequency=3.5',
                                    'lam=3', 'observer.c6=2', 'plant.ms=3', 'substeps=2'],
                               strategy='passive', lockstep=True, scenario='sine'), base)
    ctrl, obs, drv, plant = (ov[n] for n in ('switching_controller', 'hysteresis_observer',
                                               'current_driver', 'plant_simulator'))
    assert ctrl['k_sliding'] == 5.0 and isinstance(ctrl['k_sliding'], float)
    assert ctrl['nominal.k0a'] == obs['nominal.k0a'] == drv['nominal.k0a'] == 2e4
    assert ctrl['lam'] == obs['lam'] == 3.0 and obs['c6'] == ctrl['observer.c6'] == 2.0
    assert plant['road'] == 'frequency=3.5' and plant['plant.ms'] == 3.0
    assert plant['substeps'] == 2 and plant['scenario'] == 'sine'
    assert plant['duration'] == 5.0                      # the scenario's default
    assert all(ov[n]['lockstep'] is True for n in ov)
    assert plant['initial_current'] == 0.0 and plant['min_subscribers'] == 4
    assert plant['wait_for_nodes'] == ('hysteresis_observer,switching_controller,'
                                       'current_driver,mre_run_monitor')
    recorded = build_overrides(_args(), base, extra_readers=['bag_recorder'],
                               monitor_subscribes=False)['plant_simulator']
    assert recorded['min_subscribers'] == 4 and recorded['wait_for_nodes'] == (
        'hysteresis_observer,switching_controller,current_driver,bag_recorder')
    with pytest.raises(ParameterError, match='no_such_gain'):
        build_overrides(_args(set=['no_such_gain=1']), base)
    with pytest.raises(ParameterError, match='substeps'):
        build_overrides(_args(set=['substeps=two']), base)
    # an option of another road would stop the plant node at its start: refused here
    with pytest.raises(ParameterError, match=r"road\.start='0.2'.*road\.\{amplitude, freq"):
        build_overrides(_args(set=['road.start=0.2'], scenario='sine'), base)


def test_mre_run_warns_once_and_runs_every_process_normally(monkeypatch, capsys):
    import argparse

    from mre_control.cli import run as run_cli
    from mre_control.ros import process
    monkeypatch.setattr(process, 'rt_permitted', lambda prio: 'Operation not permitted')
    monkeypatch.delenv('MRE_RT_PRIORITY', raising=False)
    args = argparse.Namespace(rt_priority=None)
    run_cli._rt_fallback(args)
    err = capsys.readouterr().err.strip().splitlines()
    assert args.rt_priority == 0                       # every child: MRE_RT_PRIORITY=0
    assert len(err) == 1 and 'SCHED_FIFO priority 50 not permitted' in err[0]
    args = argparse.Namespace(rt_priority=0)           # off: nothing to say
    run_cli._rt_fallback(args)
    assert capsys.readouterr().err == ''


def test_a_run_longer_than_the_read_back_limit_keeps_to_the_running_metrics(
        tmp_path, monkeypatch, capsys):
    """Past READBACK_MAX_SAMPLES, timeseries.csv is not read back (memory would grow
    with the run): the metrics are the writer's running ones, with one line saying so;
    below it, every metric of the whole series, whose ride metrics agree with them."""
    import numpy as np

    from mre_control.bag.stream import TimeseriesWriter
    from mre_control.cli import run as run_cli
    from mre_sim.simulation import config_from_settings, simulate
    cfg = config_from_settings('bump', 'skyhook', duration=0.5)
    res = simulate(cfg)
    csv_path = tmp_path / 'timeseries.csv'
    writer = TimeseriesWriter(csv_path, 1.0 / cfg.dt)
    cols = {**res.columns, 'applied_current': res.columns['current']}
    rows = np.column_stack([cols[c] for c in writer.columns])
    for k, row in enumerate(rows):
        writer.add(1_000_000_000 + k * int(round(cfg.dt * 1e9)), row.copy())
    writer.close()
    assert writer.rows_written == len(rows)
    full, _ = run_cli._final_metrics(writer, csv_path, cfg)
    monkeypatch.setattr(run_cli, 'READBACK_MAX_SAMPLES', len(rows) - 1)
    running, _ = run_cli._final_metrics(writer, csv_path, cfg)
    assert f'{len(rows)} samples (more than {len(rows) - 1})' in capsys.readouterr().err
    assert set(running) < set(full)            # the comfort and spectral ones left out
    for key in running:
        assert running[key] == pytest.approx(full[key], rel=1e-9, nan_ok=True), key


def test_the_trip_a_finished_run_ends_on_is_not_counted_as_a_trip():
    """The plant finishes and stops publishing: the driver trips and commands its
    fail-safe current (as it must), with no state coming either. run.json's
    watchdog_trips leaves that one out and names the node in watchdog_at_end; a trip
    while the state still came (the controller went quiet) stays counted."""
    from mre_control.cli.run import watchdog_at_end, watchdog_trips
    ended = {'current_driver': {'watchdog_trips': '3', 'tripped': 'True',
                                'tripped_without_state': 'True'},
             'plant_simulator': {'missed_periods': '0'}}
    assert watchdog_trips(ended) == {'current_driver': 2}
    assert watchdog_at_end(ended) == ['current_driver']
    quiet = {'current_driver': {'watchdog_trips': '3', 'tripped': 'True',
                                'tripped_without_state': 'False'}}
    assert watchdog_trips(quiet) == {'current_driver': 3} and watchdog_at_end(quiet) == []
    assert watchdog_trips({'current_driver': {'watchdog_trips': 'x'}}) == {}
