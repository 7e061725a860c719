"""End to end with real processes: a ``dask scheduler`` and two ``dask worker`` on
127.0.0.1 serve ``mre study --scheduler``; Ctrl-C stops a study, or a tuning, on its
LocalCluster, keeps what finished and leaves no process behind."""
from __future__ import annotations

import os
from pathlib import Path
import signal
import socket
import subprocess
import sys
import time

import psutil
import pytest
import yaml

from mre_control.studies.output import read_table
from mre_control.studies.runner import execute, full_rows, make_tasks
from mre_control.studies.spec import parse_study
from mre_sim.simulation import config_from_settings, simulate

ROOT = Path(__file__).resolve().parents[2]
DASK = Path(sys.executable).with_name('dask')
SPEC = {'base': {'scenario': 'iso_D', 'duration': 0.5},
        'grid': {'strategy': ['skyhook', 'proposed'], 'road.speed': [15.0, 30.0]},
        'monte_carlo': {'n': 3, 'seed': 2, 'params': {'plant.ks': 'uniform(700, 1100)'}}}


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env['PYTHONPATH'] = str(ROOT) + os.pathsep + env.get('PYTHONPATH', '')
    return env


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


def _tree(procs) -> list[psutil.Process]:
    out = []
    for p in procs:
        try:
            ps = psutil.Process(p.pid)
            out += [ps, *ps.children(recursive=True)]
        except psutil.NoSuchProcess:
            pass
    return out


def _stop(procs, tree) -> None:
    for p in reversed(procs):             # the workers first: they would wait for the scheduler
        if p.poll() is None:
            p.terminate()
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5)
    _, alive = psutil.wait_procs(tree, timeout=10)
    for p in alive:
        p.kill()
    assert not alive, f'left behind: {alive}'


@pytest.fixture
def cluster(tmp_path):
    """``tcp://127.0.0.1:PORT`` of a scheduler with two single-thread workers."""
    if not DASK.exists():
        pytest.fail(f'no dask command beside {sys.executable}')
    port = _free_port()
    address = f'tcp://127.0.0.1:{port}'
    common = dict(env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                  cwd=tmp_path)
    procs = [subprocess.Popen([str(DASK), 'scheduler', '--host', '127.0.0.1', '--port',
                               str(port), '--no-dashboard'], **common)]
    procs += [subprocess.Popen([str(DASK), 'worker', address, '--nthreads', '1',
                                '--no-nanny', '--no-dashboard', '--host', '127.0.0.1'],
                               **common) for _ in range(2)]
    from distributed import Client
    try:
        with Client(address, timeout='30s') as c:
            c.wait_for_workers(2, timeout=60)
        yield address
    finally:
        _stop(procs, _tree(procs))


def test_study_on_a_started_scheduler_equals_in_process(cluster, tmp_path, same_bits):
    spec_file = tmp_path / 'spec.yaml'
    spec_file.write_text(yaml.safe_dump(SPEC, sort_keys=False))
    out = tmp_path / 'out'
    res = subprocess.run([sys.executable, '-m', 'mre_control.cli', 'study', str(spec_file),
                          '--out', str(out), '--scheduler', cluster, '--batch-size', '3',
                          '--engine', 'native'],
                         env=_env(), capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert 'runs/s' in res.stderr and 'eta' in res.stderr   # the progress display
    spec = parse_study(SPEC)
    here = full_rows(spec.runs, execute(make_tasks(spec.runs, 5, 'native'), None), 'native')
    same_bits(read_table(out / 'results.parquet'), here)
    study = yaml.safe_load((out / 'study.json').read_text())
    assert study['where']['scheduler'] == cluster and study['where']['workers'] == 2


def _interrupt(cmd: list[str], started: str) -> tuple[int, list[psutil.Process], str]:
    """Start ``mre CMD`` in its own session, wait for a stderr line containing
    ``started``, send SIGINT to its process group (what Ctrl-C in a terminal does):
    ``(exit code, its process tree just before, the rest of stderr)``."""
    proc = subprocess.Popen([sys.executable, '-m', 'mre_control.cli', *cmd], env=_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        for line in proc.stderr:
            if started in line:
                break
        time.sleep(0.3)
        tree = _tree([proc])
        os.killpg(proc.pid, signal.SIGINT)
        rc = proc.wait(60)
        return rc, tree, proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()


def test_ctrl_c_writes_finished_rows_and_leaves_no_process(tmp_path):
    spec_file = tmp_path / 'spec.yaml'
    spec_file.write_text(yaml.safe_dump({'base': {'scenario': 'iso_C', 'duration': 5.0},
                                         'grid': {'road.seed': list(range(400))}}))
    out = tmp_path / 'out'
    rc, tree, _ = _interrupt(['study', str(spec_file), '--out', str(out), '--workers', '2',
                              '--batch-size', '2'], '/400 runs')
    assert rc == 130
    rows = read_table(out / 'results.parquet')
    assert 0 < len(rows) < 400 and all(r['status'] == 'ok' for r in rows)
    assert len(tree) > 1                          # the LocalCluster's processes were there
    _, alive = psutil.wait_procs(tree, timeout=10)
    assert not alive, f'left behind: {alive}'


def test_ctrl_c_keeps_finished_trials_and_leaves_no_process(tmp_path):
    spec_file = tmp_path / 'tune.yaml'
    spec_file.write_text(yaml.safe_dump({
        'strategy': 'skyhook', 'base': {'duration': 1.0, 'set': {'road.start': 0.05}},
        'params': {'c_sky': {'low': 10.0, 'high': 5e4, 'log': True}}, 'trials': 2000,
        'training': [{'scenario': 'bump'}], 'heldout': [{'scenario': 'bump'}]}))
    out = tmp_path / 'out'
    rc, tree, err = _interrupt(['tune', str(spec_file), '--out', str(out), '--workers', '2'],
                               '/2000 trials')
    assert rc == 130 and 'interrupted' in err
    trials = read_table(out / 'trials.parquet')
    assert 0 < len(trials) < 2000
    numbers = [t['trial'] for t in trials]
    assert numbers == sorted(set(numbers))
    summary = yaml.safe_load((out / 'tune.json').read_text())
    assert summary['interrupted'] is True and summary['trials_done'] == len(trials)
    assert not (out / 'best.yaml').exists()       # the held-out roads were not run
    # a kept trial is a finished one: its objective is the plain simulation's (one road)
    first = trials[0]
    ref = simulate(config_from_settings('bump', 'skyhook', 1.0, settings=[
        f'c_sky={first["c_sky"]!r}', 'road.start=0.05']), engine='native')
    assert first['objective'] == ref.metrics['rms_acc_s']
    assert len(tree) > 1
    _, alive = psutil.wait_procs(tree, timeout=10)
    assert not alive, f'left behind: {alive}'
