"""mre tune finds the optimum region of a toy problem whose landscape an exhaustive
sweep of plain simulations gives, respects a constraint, and writes a params file that
mre simulate loads."""
from __future__ import annotations

import json
import math

import numpy as np
import pyarrow.parquet as pq
import yaml

from mre_control.cli import main
from mre_control.studies.tune import best_record, optimise, parse_tune
from mre_sim.simulation import config_from_settings, settings_from_params_file, simulate

CURRENT_LIMIT = 2.05   # rms current [A]; the sweep below puts c_sky ~ 50 N s/m on the edge
TOY = {
    'strategy': 'skyhook', 'base': {'duration': 1.0, 'set': {'road.start': 0.05}},
    'params': {'c_sky': {'low': 10.0, 'high': 5e4, 'log': True}},
    'objective': 'rms_acc_s', 'constraints': {'rms_current': CURRENT_LIMIT},
    'trials': 16, 'seed': 3,
    'training': [{'scenario': 'bump'}],
    'heldout': [{'scenario': 'bump', 'road.speed': 4.0}],
}


def _sweep():
    """(c_sky [N s/m], rms_acc_s [m/s^2], rms_current [A]) by plain simulation."""
    out = []
    for c in map(float, np.geomspace(10.0, 5e4, 41)):
        r = simulate(config_from_settings('bump', 'skyhook', 1.0,
                                          settings=[f'c_sky={c!r}', 'road.start=0.05']),
                     engine='native')
        out.append((c, r.metrics['rms_acc_s'], r.metrics['rms_current']))
    return out


def test_tune_finds_the_constrained_optimum_region(client):
    sweep = _sweep()
    feasible = [s for s in sweep if s[2] <= CURRENT_LIMIT]
    infeasible = [s for s in sweep if s[2] > CURRENT_LIMIT]
    assert feasible and infeasible            # the constraint cuts the range
    f_all = [s[1] for s in feasible]
    threshold = min(f_all) + 0.2 * (max(f_all) - min(f_all))
    good = [s[0] for s in feasible if s[1] <= threshold]
    step = sweep[1][0] / sweep[0][0]
    spec = parse_tune(TOY)
    _, records, interrupted = optimise(spec, client, 2, 'native')
    assert len(records) == 16 and not interrupted
    best = best_record(records)
    assert best is not None and best['feasible']
    assert best['means']['rms_current'] <= CURRENT_LIMIT
    assert best['objective'] <= threshold
    assert min(good) / step <= best['c_sky'] <= max(good) * step
    # an infeasible trial with a better objective exists and was not chosen
    assert any(not r['feasible'] for r in records)


def test_tune_command_outputs(tmp_path, capsys):
    spec = tmp_path / 'tune.yaml'
    spec.write_text(yaml.safe_dump({**TOY, 'trials': 4, 'constraints': {}}))
    out = tmp_path / 'out'
    assert main(['tune', str(spec), '--out', str(out), '--workers', '0', '--quiet']) == 0
    printed = capsys.readouterr().out
    assert 'rms_acc_s [m/s^2]' in printed and 'held-out road' in printed
    doc = yaml.safe_load((out / 'best.yaml').read_text())
    assert set(doc) == {'switching_controller'}           # node-specific, not /** alone
    gains = doc['switching_controller']['ros__parameters']
    assert gains['strategy'] == 'skyhook'
    settings = settings_from_params_file(str(out / 'best.yaml'))
    cfg = config_from_settings('bump', 'proposed', 1.0, settings=settings)
    assert cfg.controller.strategy == 'skyhook' and cfg.controller.c_sky == gains['c_sky']
    from mre_control.ros.params_files import read_layers
    from mre_control.runtime.suite import default_params_file, effective_params
    layered = effective_params(layer.sections for layer in read_layers(
        [default_params_file(), out / 'best.yaml']))['switching_controller']
    assert (layered['strategy'], layered['c_sky']) == ('skyhook', gains['c_sky'])
    trials = pq.read_table(out / 'trials.parquet').to_pylist()
    assert len(trials) == 4 and [t['trial'] for t in trials] == [0, 1, 2, 3]
    held = json.loads((out / 'heldout.json').read_text())
    assert held['gains']['tuned']['c_sky'] == gains['c_sky']
    assert held['units']['rms_acc_s'] == 'm/s^2'
    ref = simulate(config_from_settings('bump', 'skyhook', 1.0, settings=[
        f'c_sky={gains["c_sky"]!r}', 'road.start=0.05', 'road.speed=4.0']), engine='native')
    assert math.isclose(held['roads'][0]['tuned']['rms_acc_s'], ref.metrics['rms_acc_s'],
                        rel_tol=0, abs_tol=0)
    assert (out / 'history.png').stat().st_size > 0


def test_shared_gain_goes_to_both_sections():
    from mre_control.studies.tune import params_yaml
    spec = parse_tune({**TOY, 'strategy': 'adaptive',
                       'params': {'lam': {'low': 0.5, 'high': 5.0}}})
    doc = yaml.safe_load(params_yaml(spec, {'lam': 3.0}, ['x']))
    # lam in the section of each node that declares it (the observer's must equal the
    # controller's), strategy in the controller's only; no /** block that could lose
    assert doc == {'hysteresis_observer': {'ros__parameters': {'lam': 3.0}},
                   'switching_controller': {'ros__parameters': {'strategy': 'adaptive',
                                                                'lam': 3.0}}}


def test_reference_divides_each_road_by_the_reference_strategy():
    """With ``reference: passive`` the objective is the mean over roads of the metric
    divided by the passive run's on the same road: checked against plain simulations."""
    from mre_control.studies.runner import run_task
    from mre_control.studies.tune import reference_values, score, task_of
    doc = {**TOY, 'reference': 'passive',
           'training': [{'scenario': 'bump'}, {'scenario': 'bump', 'road.height': 0.01}]}
    spec = parse_tune(doc)
    ref = reference_values(spec, spec.training, None, 'native')
    gains = {'c_sky': 500.0}
    rows = run_task(task_of(spec, spec.training, gains, 'native'))
    got = score(spec, rows, ref)['objective']
    expected = []
    for height in (0.005, 0.01):
        sets = ['road.start=0.05', f'road.height={height}']
        sky = simulate(config_from_settings('bump', 'skyhook', 1.0,
                                            settings=sets + ['c_sky=500']), engine='native')
        passive = simulate(config_from_settings('bump', 'passive', 1.0, settings=sets),
                           engine='native')
        expected.append(sky.metrics['rms_acc_s'] / passive.metrics['rms_acc_s'])
    assert math.isclose(got, sum(expected) / 2, rel_tol=1e-12)
    assert score(spec, rows)['objective'] != got       # without it: the plain mean


def test_unknown_reference_is_refused():
    import pytest

    from mre_control.studies.spec import SpecError
    with pytest.raises(SpecError, match='reference'):
        parse_tune({**TOY, 'reference': 'bang_bang'})


def test_params_file_carries_the_base_controller_settings():
    """Gains tuned with ``adaptation: gradient`` in the base are written with it: the file
    alone reproduces the tuned configuration."""
    from mre_control.studies.tune import params_yaml
    spec = parse_tune({**TOY, 'strategy': 'proposed', 'params': {
        'k_sliding': {'low': 1.0, 'high': 10.0}},
        'base': {'duration': 1.0, 'set': {'adaptation': 'gradient', 'road.start': 0.05}}})
    doc = yaml.safe_load(params_yaml(spec, {'k_sliding': 3.0}, ['header']))
    node = doc['switching_controller']['ros__parameters']
    assert node == {'strategy': 'proposed', 'adaptation': 'gradient', 'k_sliding': 3.0}


def test_field_metrics_are_objectives_and_constraints():
    """Every metric of a run can be tuned on: the objective and a constraint on the
    W_k comfort and the tyre load equal the plain simulation's."""
    from mre_control.studies.tune import evaluate, score, task_of
    spec = parse_tune({**TOY, 'objective': 'rms_acc_w',
                       'constraints': {'rms_tyre_load_ratio': 0.3, 'peak_defl_ratio': 1.0}})
    rows = evaluate([task_of(spec, spec.training, {'c_sky': 100.0}, 'native')], None)[0]
    s = score(spec, rows)
    ref = simulate(config_from_settings('bump', 'skyhook', 1.0,
                                        settings=['c_sky=100.0', 'road.start=0.05']),
                   engine='native').metrics
    assert math.isclose(s['objective'], ref['rms_acc_w'], rel_tol=1e-12)
    assert math.isclose(s['constraints']['rms_tyre_load_ratio'],
                        ref['rms_tyre_load_ratio'] - 0.3, rel_tol=1e-9)
    assert math.isclose(s['means']['peak_defl_ratio'], ref['peak_defl_ratio'], rel_tol=1e-12)
