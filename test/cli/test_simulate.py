"""`mre simulate`: the files it writes and what they contain."""
import contextlib
import csv
import io
import json

import pytest

from mre_control.cli import main
from mre_control.core.params import PLANT_KEYS

REQUIRED = ('t', 'zr', 'xs', 'vs', 'xu', 'vu', 'acc_s', 'z', 'phi', 'phi_hat', 'force_cmd',
            'current', 'eta', 'b1_hat', 'b2_hat', 'b3_hat', 'S')


def test_simulate_writes_timeseries_and_run_json(tmp_path, capsys):
    out = tmp_path / 'run'
    rc = main(['simulate', '--scenario', 'bump', '--strategy', 'skyhook', '--duration', '0.3',
               '--rate', '500', '--set', 'road.start=0.05', '--set', 'nominal.ms=2.6',
               '--quiet', '--out', str(out)])
    assert rc == 0
    with open(out / 'timeseries.csv') as fh:
        rows = list(csv.reader(fh))
    header, data = rows[0], rows[1:]
    assert set(REQUIRED) <= set(header)
    assert len(data) == 150                                  # 0.3 s at 500 Hz
    t = [float(r[header.index('t')]) for r in data]
    assert t[1] - t[0] == pytest.approx(1 / 500)
    current = [float(r[header.index('current')]) for r in data]
    assert max(current) > 0.0 and all(0.0 <= c <= 4.0 for c in current)
    doc = json.loads((out / 'run.json').read_text())
    assert set(PLANT_KEYS) <= set(doc['plant'])
    assert set(PLANT_KEYS) <= set(doc['controller'])
    assert doc['controller']['ms'] == 2.6 and doc['plant']['ms'] == 2.45
    assert doc['strategy'] == 'skyhook' and doc['rate_hz'] == 500.0
    for key in ('rms_acc_s', 'peak_acc_s', 'rms_xs', 'peak_xs', 'peak_deflection',
                'rms_force', 'peak_force', 'rms_current', 'settling_time'):
        assert key in doc['metrics']
    assert 'rms_acc_s' in capsys.readouterr().out


@pytest.fixture(scope='module')
def compared(tmp_path_factory):
    """One ``mre simulate --compare`` (every strategy and its figures; most of the time
    goes into drawing them), read by the tests below: (exit code, stdout, out dir)."""
    out = tmp_path_factory.mktemp('compare')
    table = io.StringIO()
    with contextlib.redirect_stdout(table):
        rc = main(['simulate', '--compare', '--scenario', 'bump', '--duration', '0.2',
                   '--quiet', '--set', 'road.start=0.02', '--out', str(out)])
    return rc, table.getvalue(), out


def test_compare_runs_every_strategy_and_writes_figures(compared):
    rc, table, out = compared
    assert rc == 0
    for strategy in ('proposed', 'adaptive', 'ann', 'passive', 'skyhook', 'groundhook'):
        assert (out / strategy / 'run.json').exists()
        assert strategy in table
    for name in ('displacement', 'acceleration', 'switching', 'force', 'estimates',
                 'hysteresis', 'current'):
        png = out / 'figures' / f'{name}.png'
        assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


def test_bad_setting_is_a_clear_error(tmp_path, capsys):
    rc = main(['simulate', '--duration', '0.1', '--set', 'k_sliding=-3', '--quiet',
               '--out', str(tmp_path)])
    assert rc == 2
    assert 'k_sliding' in capsys.readouterr().err


def test_engines_write_the_same_files_and_say_which_ran(tmp_path):
    from mre_control.native import available
    if not available('loop'):
        pytest.skip('the native loop is not built here (test_packaging says if it should be)')
    args = ['simulate', '--scenario', 'random', '--duration', '0.3', '--quiet', '--out']
    assert main([*args, str(tmp_path / 'py'), '--engine', 'python']) == 0
    assert main([*args, str(tmp_path / 'c'), '--engine', 'native']) == 0
    assert main([*args, str(tmp_path / 'auto')]) == 0
    csvs = {k: (tmp_path / k / 'timeseries.csv').read_bytes() for k in ('py', 'c', 'auto')}
    assert csvs['py'] == csvs['c'] == csvs['auto']
    docs = {k: json.loads((tmp_path / k / 'run.json').read_text()) for k in csvs}
    assert [docs[k]['engine'] for k in ('py', 'c', 'auto')] == ['python', 'native', 'native']
    assert docs['py']['metrics'] == docs['c']['metrics']


def test_native_engine_not_built_is_a_clear_error(tmp_path, capsys, monkeypatch):
    import mre_control.native as native

    def missing(name):
        raise native.NativeUnavailable(f'mre_control.native._{name} is not built (test)')
    monkeypatch.setattr(native, 'load', missing)
    rc = main(['simulate', '--engine', 'native', '--duration', '0.1', '--quiet',
               '--out', str(tmp_path / 'x')])
    assert rc == 2
    assert 'not built' in capsys.readouterr().err
    assert not (tmp_path / 'x').exists()
    assert main(['simulate', '--duration', '0.1', '--quiet', '--out',   # auto falls back
                 str(tmp_path / 'y')]) == 0
    assert json.loads((tmp_path / 'y' / 'run.json').read_text())['engine'] == 'python'
    said = capsys.readouterr().err               # and says so, with --quiet too
    assert 'engine python' in said and 'not built' in said


def test_sensors_ideal_is_the_default_run_and_a_grade_adds_the_estimates(tmp_path):
    from mre_sim.rig_loop import RIG_COLUMNS
    args = ['simulate', '--scenario', 'bump', '--duration', '0.3', '--quiet',
            '--engine', 'python', '--set', 'road.start=0.05', '--out']
    assert main([*args, str(tmp_path / 'plain')]) == 0
    assert main([*args, str(tmp_path / 'ideal'), '--sensors', 'ideal']) == 0
    assert ((tmp_path / 'plain' / 'timeseries.csv').read_bytes()
            == (tmp_path / 'ideal' / 'timeseries.csv').read_bytes())
    args[args.index('--engine') + 1] = 'auto'
    assert main([*args, str(tmp_path / 'rig'), '--sensors', 'poor', '--sensor-seed', '4']) == 0
    with open(tmp_path / 'rig' / 'timeseries.csv') as fh:
        header = next(csv.reader(fh))
    assert header[:len(REQUIRED)] == list(REQUIRED) and header[-len(RIG_COLUMNS):] == list(
        RIG_COLUMNS)
    doc = json.loads((tmp_path / 'rig' / 'run.json').read_text())
    assert doc['sensors']['grade'] == 'poor' and doc['sensors']['seed'] == 4
    assert doc['engine'] == 'python-rig' and 'deflection_range' in doc['counters']


def test_sensors_with_the_native_engine_is_a_clear_error(tmp_path, capsys):
    rc = main(['simulate', '--duration', '0.1', '--sensors', 'typical', '--engine', 'native',
               '--quiet', '--out', str(tmp_path)])
    assert rc == 2
    assert '--sensors typical' in capsys.readouterr().err


def _table(out: str) -> tuple[list[str], dict[str, list[str]]]:
    """Header and rows (metric -> [unit, cells...]) of the metrics table in ``out``."""
    lines = out.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith('metric '))
    header = lines[start].split()
    rows = {}
    for line in lines[start + 1:]:
        if not line or line.startswith(('figures:', 'results in', 'response:')):
            break
        key, *rest = line.split(None, 2)
        rows[key] = rest
    return header, rows


def test_table_names_the_strategy_that_ran(tmp_path, capsys):
    rc = main(['simulate', '--strategy', 'proposed', '--set', 'strategy=skyhook',
               '--duration', '0.2', '--quiet', '--out', str(tmp_path)])
    assert rc == 0
    header, _ = _table(capsys.readouterr().out)
    assert header == ['metric', 'unit', 'skyhook']
    assert json.loads((tmp_path / 'run.json').read_text())['strategy'] == 'skyhook'


def test_compare_refuses_a_strategy_setting(tmp_path, capsys):
    rc = main(['simulate', '--compare', '--set', 'strategy=skyhook', '--duration', '0.1',
               '--quiet', '--out', str(tmp_path)])
    assert rc == 2 and 'strategy' in capsys.readouterr().err


def test_every_metric_is_in_the_table_with_its_unit_scaled(tmp_path, capsys):
    from mre_control.core.measures import UNITS
    assert main(['simulate', '--scenario', 'random', '--strategy', 'skyhook', '--duration',
                 '1.0', '--quiet', '--out', str(tmp_path)]) == 0
    _, rows = _table(capsys.readouterr().out)
    doc = json.loads((tmp_path / 'run.json').read_text())
    assert set(UNITS) == set(rows) == set(doc['metrics'])
    assert doc['metric_units'] == {k: unit for k, (unit, _) in UNITS.items()}
    # lengths in mm, ratios and fractions in %, the rest in SI; JSON stays SI
    expected = {'rms_xs': ('mm', 1e3), 'peak_defl': ('mm', 1e3), 'rms_acc_w': ('m/s²', 1.0),
                'rms_tyre_load': ('N', 1.0), 'rms_tyre_load_ratio': ('%', 100.0),
                'peak_defl_ratio': ('%', 100.0), 'rms_current': ('A', 1.0),
                'mean_coil_power': ('W', 1.0), 'coil_energy': ('J', 1.0),
                'vdv': ('m/s^1.75', 1.0), 'crest_factor': ('-', 1.0)}
    for key, (unit, factor) in expected.items():
        shown_unit, value = rows[key]
        assert shown_unit == unit, key
        assert float(value) == pytest.approx(doc['metrics'][key] * factor, rel=5e-4), key


def test_settling_time_not_settled_is_said_and_null(tmp_path, capsys):
    # the random road never lets the car settle
    assert main(['simulate', '--scenario', 'random', '--duration', '1.0', '--quiet',
                 '--out', str(tmp_path)]) == 0
    _, rows = _table(capsys.readouterr().out)
    assert rows['settling_time'] == ['s', 'not settled']
    assert json.loads((tmp_path / 'run.json').read_text())['metrics']['settling_time'] is None


def test_compare_table_has_units_and_every_strategy(compared):
    rc, table, _ = compared
    assert rc == 0
    header, rows = _table(table)
    assert header[:2] == ['metric', 'unit'] and len(header) == 2 + 6
    assert rows['peak_xs'][0] == 'mm' and rows['contact_loss_fraction'][0] == '%'


def _linear_gain(f, p):
    """|xs/zr| of the linear 2-DOF car, small strokes (z = A x) at 0 A."""
    import math

    import numpy as np
    s = 2j * math.pi * f
    k = p.ks + p.alpha_a * p.k0a + (1.0 - p.alpha_a) * p.k0a * p.A_a
    c = p.cs + p.c0a
    system = np.array([[p.ms * s * s + c * s + k, -(c * s + k)],
                       [-(c * s + k), p.mu * s * s + c * s + k + p.kt]])
    return float(abs(np.linalg.solve(system, np.array([0.0, p.kt]))[0]))


def test_response_draws_each_run_and_the_passive_envelope(tmp_path, capsys):
    import numpy as np

    from mre_control.core.params import PlantParams
    assert main(['simulate', '--scenario', 'chirp', '--response', '--strategy', 'skyhook',
                 '--quiet', '--out', str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert 'peak |xs/zr|' in out
    assert (tmp_path / 'figures' / 'response.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    doc = json.loads((tmp_path / 'figures' / 'response.json').read_text())
    assert list(doc['runs']) == ['skyhook', 'passive 0 A', 'passive I_max']
    soft = doc['runs']['passive 0 A']
    f, gain = np.array(soft['frequency']), np.array(soft['gain_xs'])
    # above the wheel hop the passive car at 0 A follows the small-stroke linear car
    # (docs/metrics.md: within 2 % from 8 Hz); 10 Hz +- 0.25 Hz bins, within 5 %
    near = np.abs(f - 10.0) <= 0.25
    assert np.mean(gain[near]) == pytest.approx(_linear_gain(10.0, PlantParams()), rel=0.05)
    assert doc['units']['gain_acc'] == '1/s^2'


def test_response_needs_a_broadband_road(tmp_path, capsys):
    assert main(['simulate', '--scenario', 'bump', '--response', '--quiet',
                 '--out', str(tmp_path)]) == 2
    assert 'broadband' in capsys.readouterr().err
