"""Rows of a study are the same to the bit on a Dask cluster, in this process, and for
any batch size; a diverging run is a failed row and the study goes on."""
from __future__ import annotations

import math

import numpy as np

from mre_control.studies.runner import execute, full_rows, make_tasks
from mre_control.studies.spec import parse_study
from mre_sim.simulation import config_from_settings, simulate

GRID = {
    'base': {'scenario': 'iso_C', 'duration': 0.5},
    'grid': {'strategy': ['passive', 'skyhook', 'proposed'], 'road.speed': [10.0, 25.0]},
    'monte_carlo': {'n': 3, 'seed': 4, 'params': {'plant.ms': 'relative(0.2)'}},
    'seed': 7,
}


def _rows(spec, batch, client=None):
    return full_rows(spec.runs, execute(make_tasks(spec.runs, batch, 'native'), client),
                     'native')


def test_cluster_equals_in_process_bit_for_bit(client, same_bits):
    spec = parse_study(GRID)
    assert len(spec.runs) == 3 * 2 * 3
    here = _rows(spec, 4)
    same_bits(_rows(spec, 4, client), here)
    assert all(r['status'] == 'ok' for r in here)


def test_batch_size_does_not_change_rows(same_bits):
    spec = parse_study(GRID)
    same_bits(_rows(spec, 1), _rows(spec, 7))


def test_a_row_is_the_plain_simulation_of_its_run():
    """Independent oracle: mre_sim.simulation.simulate of the same configuration."""
    spec = parse_study(GRID)
    run = spec.runs[5]
    row = _rows(spec, 7)[5]
    cfg = config_from_settings('iso_C', run.config.strategy, 0.5,
                               settings=[f'plant.ms={row["plant.ms"]!r}',
                                         f'road.speed={row["road.speed"]!r}',
                                         f'road.seed={row["seed"]}'])
    ref = simulate(cfg, engine='native')
    assert row['rms_acc_s'] == ref.metrics['rms_acc_s']
    assert row['peak_current'] == float(np.max(np.abs(ref.columns['current'])))
    # every metric of the run is a column, the field's measures among them
    from mre_control.core.measures import UNITS
    for key in UNITS:
        assert math.isclose(row[key], ref.metrics[key], rel_tol=1e-12, abs_tol=1e-15) or (
            math.isnan(row[key]) and math.isnan(ref.metrics[key])), key


def test_seed_depends_on_sample_only():
    """Every grid point of a sample drives on the same road; samples differ."""
    spec = parse_study(GRID)
    by_sample = {}
    for run in spec.runs:
        by_sample.setdefault(run.sample, set()).add(run.seed)
    assert all(len(s) == 1 for s in by_sample.values())
    assert len({next(iter(s)) for s in by_sample.values()}) == 3


def test_diverging_run_is_a_failed_row_and_the_others_finish():
    # RK4 at 1 kHz is unstable with a 1e9 N/m tyre (tyre mode far above the Nyquist rate)
    spec = parse_study({'base': {'scenario': 'bump', 'duration': 0.3,
                                 'set': {'road.start': 0.05}},
                        'grid': {'plant.kt': [2500.0, 1e9]}})
    rows = _rows(spec, 2)
    assert [r['status'] for r in rows] == ['ok', 'failed']
    assert 'non-finite' in rows[1]['error'] and math.isnan(rows[1]['rms_acc_s'])
    assert math.isfinite(rows[0]['rms_acc_s'])


def test_default_batch_holds_a_task_of_steps_and_feeds_every_worker():
    from mre_control.studies.runner import TASK_STEPS, TASKS_PER_WORKER, batch_size
    assert batch_size(10_000, 2, 7) == 7                  # --batch-size wins
    for runs in (1, 5, 64, 1000, 100_000):
        for workers in (1, 2, 16):
            for steps in (300.0, 1000.0, 10_000.0, 2e6):
                b = batch_size(runs, workers, None, steps)
                assert b >= 1
                assert b == 1 or (b - 0.5) * steps <= TASK_STEPS   # about TASK_STEPS at most
                # a batch no larger than an even share of workers x TASKS_PER_WORKER
                assert b <= math.ceil(runs / (workers * TASKS_PER_WORKER))
    # long studies of 1 s runs at 1 kHz get the full task
    assert batch_size(100_000, 2, None, 1000.0) * 1000 == TASK_STEPS
