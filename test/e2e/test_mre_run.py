"""`mre run` with the nodes as separate processes: the loop closes in real time, a
lockstep run equals `mre simulate` sample for sample, parameters are tuned live from
another process, Ctrl-C and a dying node are handled."""
from __future__ import annotations

import csv
import json
import os
from pathlib import Path
import signal
import subprocess
import time

import numpy as np
import psutil
import pytest

from mre_control.ros.cpus import auto_plan
from mre_control.ros.process import rt_permitted
from mre_control.runtime.suite import NODE_NAMES
from mre_sim.simulation import COLUMNS, config_from_settings, simulate

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def _read(out: Path):
    doc = json.loads((out / 'run.json').read_text())
    with open(out / 'timeseries.csv') as fh:
        rows = list(csv.DictReader(fh))
    cols = {c: np.array([float(r[c]) for r in rows]) for c in COLUMNS}
    return doc, cols


@pytest.fixture(scope='module')
def real_time_run(ros_env, tmp_path_factory):
    """One 3 s real-time ``mre run`` (the default suite, real-time scheduling as by
    default: no MRE_RT_PRIORITY), shared by the tests below: the CompletedProcess,
    run.json and the time series."""
    import sys
    out = tmp_path_factory.mktemp('rt') / 'out'
    env = {k: v for k, v in ros_env.items() if k != 'MRE_RT_PRIORITY'}
    done = subprocess.run([sys.executable, '-m', 'mre_control.cli', 'run', '--duration', '3',
                           '--out', str(out), '--quiet'], env=env, text=True,
                          cwd=Path(__file__).resolve().parents[2], capture_output=True,
                          timeout=120)
    assert done.returncode == 0, done.stdout + done.stderr
    doc, cols = _read(out)
    return done, doc, cols


def test_real_time_run_closes_the_loop(real_time_run):
    done, doc, cols = real_time_run
    suite = doc['suite']
    assert suite['end'] == 'finished' and suite['died'] == []
    plan = _auto_plan({})                     # --cpus auto, the real-time default
    assert suite['cpus']['plan'] == (plan.spec() if plan else 'none'), suite['cpus']
    assert set(suite['exit_codes'].values()) == {0}
    # real time by default where permitted (SCHED_FIFO 50), else the documented fallback
    want = 50 if rt_permitted(50) is None else 0
    assert suite['rt_priority'] == want, suite['rt_priority']
    # every node reported on /diagnostics
    assert set(suite['diagnostics']) >= {'plant_simulator', 'hysteresis_observer',
                                         'switching_controller', 'current_driver'}
    # The currents reached the plant: the state stream carries a driven coil.
    assert suite['applied_current_max'] > 0.5
    # Every period of the 3 s ran: the monitor's stamps span them all (a period whose
    # sample the plant skipped while catching up on a stalled machine is a gap).
    assert suite['samples'] + suite['state_gaps'] >= 2990, suite
    assert 'rms_acc_s' in done.stdout and 'loop:' in done.stdout


def test_real_time_response_is_nearer_the_closed_loop_than_passive(real_time_run):
    """The sprung response differs from a passive (0 A) run of the same road, and is
    nearer the offline closed loop than the passive one (time series, not a metric: the
    RMS accelerations of the two differ by only ~10 %)."""
    _, doc, cols = real_time_run
    plant = doc['suite']['diagnostics']['plant_simulator']
    degraded = (int(plant['missed_periods']) + int(plant['late_currents'])) / 3000
    if degraded > 0.02:
        # A loop that missed or applied late more than 2 % of its periods (a machine
        # overloaded by other jobs) is another closed loop than the offline one: the
        # comparison would measure the machine, not the code.
        pytest.skip(f'host overloaded: {plant["missed_periods"]} missed periods and '
                    f'{plant["late_currents"]} late currents of 3000 ({degraded:.1%} > 2 %)')
    idx = np.round(cols['t'] * 1000).astype(int)

    def rel_diff(ref):
        d = cols['xs'] - ref.columns['xs'][idx]
        return np.sqrt(np.nanmean(d * d) / np.mean(ref.columns['xs'] ** 2))

    passive = rel_diff(simulate(config_from_settings('bump', 'passive', duration=3.0)))
    closed = rel_diff(simulate(config_from_settings('bump', 'proposed', duration=3.0)))
    assert passive > 0.1 and closed < passive, (passive, closed)


@pytest.mark.parametrize('layout', [[], ['--single-process'], ['--layout', 'split'],
                                    ['--no-record']],
                         ids=['processes', 'single-process', 'split', 'unrecorded'])
def test_lockstep_run_equals_simulate(run_mre, tmp_path, layout):
    """timeseries.csv equals the offline loop: read from the bag (a recorded run) or
    collected by the run monitor itself (--no-record)."""
    out = tmp_path / 'ls'
    args = ['run', '--lockstep', '--scenario', 'sine', '--duration', '0.5', '--out', str(out),
            '--quiet', '--set', 'k_sliding=20']
    done = run_mre(*args, *layout)
    assert done.returncode == 0, done.stdout + done.stderr
    doc, cols = _read(out)
    reference = simulate(config_from_settings('sine', duration=0.5, settings=['k_sliding=20']))
    assert doc['suite']['samples'] == 500
    loop = {'split': {'plant_simulator', 'controller_side'}, 'single-process': {'suite'}}
    recorder = set() if '--no-record' in layout or '--single-process' in layout else {
        'bag_recorder'}
    key = 'split' if 'split' in layout else ('single-process' if '--single-process' in layout
                                              else 'nodes')
    assert set(doc['suite']['exit_codes']) == loop.get(key, set(NODE_NAMES)) | recorder
    assert doc['suite']['layout'] == {'split': 'split', 'single-process': 'single'}.get(key, key)
    for name in COLUMNS:
        np.testing.assert_array_equal(cols[name], reference.columns[name], err_msg=name)
    # run.json writes NaN (a run that does not settle) as null, as `mre simulate` does;
    # the run's metrics are running sums over the streamed rows (another order of the
    # same additions as numpy's): equal to within a few ulp
    want = reference.metrics
    assert set(doc['metrics']) == set(want)
    for k, v in want.items():
        if v != v:
            assert doc['metrics'][k] is None, k
        else:
            assert doc['metrics'][k] == pytest.approx(v, rel=1e-12), k
    assert doc['controller']['gains']['k_sliding'] == 20.0


def _auto_plan(environ=None):
    """``--cpus auto``'s plan for a 1 kHz run here with ``environ`` (default: this
    process's): none under real-time scheduling (the default: SCHED_FIFO 50 where
    permitted), else the loop on one CPU."""
    from mre_control.ros.cpus import env_rt_priority
    prio = env_rt_priority(os.environ if environ is None else environ)
    if prio and rt_permitted(prio) is not None:
        prio = 0                                  # the fallback: normal scheduling
    return auto_plan(os.sched_getaffinity(0), 1000.0, 'nodes', prio)


def _assert_pinned_as_planned(out):
    """Every thread of the run's processes on the CPUs of ``--cpus auto``'s plan: the
    loop's (plant, controller, driver) on one CPU, the observer and recorder on the rest."""
    plan = _auto_plan()
    if plan is None:
        return                                          # one CPU: nothing is pinned
    pids = json.loads((out / 'pids.json').read_text())
    loop = {'plant_simulator', 'switching_controller', 'current_driver'}
    assert set(pids) >= loop | {'hysteresis_observer'}, pids
    for name, pid in pids.items():
        want = plan.cpus_for(name in loop)
        got = {os.sched_getaffinity(int(t)) == want for t in os.listdir(f'/proc/{pid}/task')}
        assert got == {True}, (name, want)


def _wait_pinned_as_planned(out, timeout: float = 30.0):
    """:func:`_assert_pinned_as_planned` once start-up is over: the controller's
    parameter services can answer before the plant (the last node to start, it waits for
    its readers) has pinned the threads it started with."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            _assert_pinned_as_planned(out)
            return
        except (AssertionError, FileNotFoundError):
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def _mre_param_here(*args: str) -> subprocess.CompletedProcess:
    """``mre param ARGS`` in this process: its exit code, stdout and stderr (captured in
    files: rclpy's EventsExecutor enables faulthandler on sys.stderr, which needs a
    file descriptor)."""
    import contextlib
    import tempfile

    from mre_control.cli import main
    with tempfile.TemporaryFile('w+') as out, tempfile.TemporaryFile('w+') as err:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            rc = main(['param', *args])
        out.seek(0)
        err.seek(0)
        return subprocess.CompletedProcess(['mre', 'param', *args], rc, out.read(),
                                           err.read())


def _wait_for_parameter_services(client, name: str, timeout: float = 30.0):
    from rclpy.parameter_client import AsyncParameterClient
    pc = AsyncParameterClient(client.node, name)
    assert client.spin_until(pc.services_are_ready, timeout), f'{name} never came up'
    return pc


def test_live_parameters_from_another_process_and_ctrl_c(start_mre, ros_client, ros_env,
                                                         tmp_path):
    from rclpy.parameter import Parameter
    out = tmp_path / 'live'
    proc = start_mre('run', '--duration', '0', '--out', str(out), '--quiet')
    pc = _wait_for_parameter_services(ros_client, '/switching_controller')
    _wait_pinned_as_planned(out)

    ok = ros_client.call(pc.set_parameters([Parameter('k_sliding', value=5.0)]))
    assert ok.results[0].successful
    got = ros_client.call(pc.get_parameters(['k_sliding']))
    assert got.values[0].double_value == 5.0
    for name, value, reason in (('k_sliding', -1.0, 'out of range'),
                                ('passive_current', 9.0, 'passive_current=9.0 is invalid'),
                                ('strategy', 'bang_bang', 'strategy')):
        res = ros_client.call(pc.set_parameters([Parameter(name, value=value)])).results[0]
        assert res.successful is False and reason in res.reason, res.reason
    got = ros_client.call(pc.get_parameters(['k_sliding', 'passive_current', 'strategy']))
    assert [got.values[0].double_value, got.values[1].double_value,
            got.values[2].string_value] == [5.0, 0.0, 'proposed']
    # a live strategy switch is accepted
    assert ros_client.call(pc.set_parameters(
        [Parameter('strategy', value='skyhook')])).results[0].successful

    # `mre param`, as `ros2 param` would be used: once as a process, then in this one
    # (each call has a Context and a DDS participant of its own either way; a process
    # would add a Python start-up and the imports, while the suite runs at 1 kHz)
    import sys
    r = subprocess.run([sys.executable, '-m', 'mre_control.cli', 'param', 'set',
                        '/switching_controller', 'k_sliding', '6.0'], env=ros_env, text=True,
                       capture_output=True, timeout=60)
    assert r.returncode == 0 and r.stdout.strip() == 'Set parameter successful', r.stderr
    mre_param = _mre_param_here
    r = mre_param('get', 'switching_controller', 'k_sliding')
    assert r.stdout.strip() == 'Double value is: 6.0', r.stderr
    r = mre_param('set', 'switching_controller', 'passive_current', '9.0')
    assert r.returncode == 1
    assert r.stderr.strip().startswith('Setting parameter failed: passive_current=9.0')
    r = mre_param('set', 'switching_controller', 'k_sliding', '5')
    assert 'Setting parameter failed: Wrong parameter type' in r.stderr
    r = mre_param('list', 'switching_controller')
    assert '  k_sliding' in r.stdout.splitlines() and '  nominal.ms' in r.stdout.splitlines()
    r = mre_param('describe', 'switching_controller', 'k_sliding')
    assert 'Parameter name: k_sliding' in r.stdout and 'Min value: 0.0' in r.stdout
    import yaml
    dump = yaml.safe_load(mre_param('dump', 'switching_controller').stdout)
    params = dump['/switching_controller']['ros__parameters']
    assert params['k_sliding'] == 6.0 and params['nominal']['ms'] == 2.45
    assert params['strategy'] == 'skyhook'
    r = mre_param('get', 'no_such_node', 'x', '--timeout', '1')
    assert r.returncode == 1 and 'Node not found' in r.stderr

    # Ctrl-C: everything stops cleanly, the run so far is written, exit code 130.
    kids = psutil.Process(proc.pid).children(recursive=True)
    assert len(kids) >= 4
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=30)
    assert proc.returncode == 130, stdout + stderr
    gone, alive = psutil.wait_procs(kids, timeout=5)
    assert not alive, alive
    doc, cols = _read(out)
    assert doc['suite']['end'] == 'interrupted' and doc['suite']['died'] == []
    assert set(doc['suite']['exit_codes'].values()) == {0}
    assert doc['suite']['samples'] > 100
    assert int(doc['suite']['diagnostics']['switching_controller']['parameter_sets']) >= 3


def test_a_dying_node_fails_the_run(start_mre, ros_client, tmp_path):
    out = tmp_path / 'die'
    proc = start_mre('run', '--duration', '0', '--out', str(out), '--quiet')
    _wait_for_parameter_services(ros_client, '/hysteresis_observer')
    time.sleep(0.5)
    kids = psutil.Process(proc.pid).children(recursive=True)
    victim = next(k for k in kids if 'hysteresis_observer' in ' '.join(k.cmdline()))
    victim.kill()
    stdout, stderr = proc.communicate(timeout=30)
    assert proc.returncode == 1, stdout + stderr
    assert 'hysteresis_observer exited with code -9' in stderr
    gone, alive = psutil.wait_procs(kids, timeout=5)
    assert not alive
