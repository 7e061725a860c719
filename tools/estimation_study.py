"""The tables of docs/estimation.md and docs/results.md ("Control on the estimated state").

    .venv/bin/python tools/estimation_study.py filter        # NIS and errors, road x grade
    .venv/bin/python tools/estimation_study.py after-steps   # NIS by sample after a step
    .venv/bin/python tools/estimation_study.py loop          # every strategy x grade
    .venv/bin/python tools/estimation_study.py imperfections # one typical flaw at a time
    .venv/bin/python tools/estimation_study.py cost          # StateEstimator.update

``filter``: a true-state run of ``--strategy`` (default skyhook) per road, default
durations, through the sensors of each grade (sensor seed 1) and the default estimator
(``estimate_run``): mean NIS, its median, the share above 3.84 (the 95 % point of
chi²(1)), the 95 % band of the mean, and the rms / peak error of each state. It only
uses the library's public API, so ``PYTHONPATH=<another checkout>`` measures that one.

``loop``: ``simulate_rig`` (the controller on the estimate) for every strategy and grade
on ``--road`` (default random, 10 s, sensor seed 1) beside the true-state run: rms
sprung acceleration [m/s²] and rms tyre load / static [%].

``imperfections``: the same on exact sensors (the estimator's own cost), then with the
``--grade``'s parts (default typical) switched on one at a time: noise (noise
density), offset (offset and its drift), LSB, delay, range; then all of them.

``cost``: ``StateEstimator.update`` timed one call at a time (``perf_counter_ns``) over
the random road's samples, p50 / p99 / mean [us], with the 1-minute load average before
and after (the machine is shared).
"""
from __future__ import annotations

import argparse
from dataclasses import replace
import os
import time

import numpy as np

from mre_control.core.controller import STRATEGIES
from mre_control.core.estimator import EstimatorParams, StateEstimator, nis_band
from mre_control.core.rig import estimate_run, estimation_errors, truth_signals
from mre_control.core.sensors import CHANNELS, SensorSuite, sense, sensor_suite
from mre_sim.rig_loop import simulate_rig
from mre_sim.simulation import config_from_settings, simulate

GRADES = ('ideal', 'typical', 'poor')
ROADS = ('bump', 'random', 'iso_C')
IMPERFECTIONS = {
    'noise': ('noise_density',),
    'offset': ('bias', 'bias_drift'),
    'LSB': ('resolution',),
    'delay': ('delay',),
    'range': ('range',),
}
"""A typical-grade imperfection -> the channel fields that make it."""


def _truth(road: str, strategy: str):
    cfg = config_from_settings(road, strategy)
    return cfg, simulate(cfg, engine='native').columns


def filter_table(strategy: str, seed: int) -> None:
    print(f'truth: {strategy}; NIS mean / median / share > 3.84 [band of the mean]; '
          'error rms / peak')
    print('| road | grade | NIS | xs [mm] | vs [mm/s] | xu [mm] | vu [mm/s] | rejected |')
    print('|---|---|---|---|---|---|---|---|')
    for road in ROADS:
        cfg, cols = _truth(road, strategy)
        for grade in GRADES:
            e = estimate_run(cols, cfg.plant, cfg.dt, sensor_suite(grade), EstimatorParams(),
                             seed=seed)
            nis = e['nis'][np.isfinite(e['nis'])]
            lo, hi = nis_band(len(nis), 1)
            err = estimation_errors(cols, e)
            rejected = ', '.join(f'{n} {k}' for k, n in e['counters'].items() if n) or '0'
            cells = ' | '.join(f'{1e3 * rms:.3g} / {1e3 * peak:.3g}'
                               for rms, peak in err.values())
            print(f'| {road} | {grade} | {nis.mean():.4g} / {np.median(nis):.2g} / '
                  f'{100 * np.mean(nis > 3.841):.1f} % [{lo:.3f}, {hi:.3f}] | {cells} | '
                  f'{rejected} |')


def after_steps(strategy: str, seed: int, road: str, grade: str, span: int = 30) -> None:
    """Mean NIS k samples after a current change, with the step-noise fit off and on."""
    cfg, cols = _truth(road, strategy)
    changed = np.flatnonzero(np.diff(cols['current']) != 0.0) + 1   # I_k != I_{k-1}
    print(f'{road}, {strategy}, {grade}: {len(changed)} current changes; mean NIS k '
          'samples after the period the change starts')
    print('| k | ' + ' | '.join(str(k) for k in range(0, span, 3)) + ' | elsewhere |')
    print('|---|' + '---|' * (len(range(0, span, 3)) + 1))
    for rate in (0.0, EstimatorParams().noise_fit_rate):
        e = estimate_run(cols, cfg.plant, cfg.dt, sensor_suite(grade),
                         EstimatorParams(noise_fit_rate=rate), seed=seed)
        nis = e['nis']
        lag = max(sensor_suite(grade).channel(c).delay for c in CHANNELS)
        # the period (k, k+1] after change k ends at sample k + 1; its NIS comes lag later
        near = np.zeros(len(nis), bool)
        row = []
        for k in range(span):
            idx = changed + 1 + lag + k
            idx = idx[idx < len(nis)]
            near[idx] = True
            if k % 3 == 0:
                row.append(f'{np.nanmean(nis[idx]):.2f}')
        rest = nis[~near & np.isfinite(nis)]
        print(f'| fit rate {rate} | ' + ' | '.join(row) + f' | {rest.mean():.2f} '
              f'(median {np.median(rest):.2f}) |')


def _ride(result) -> tuple[float, float]:
    return result.metrics['rms_acc_s'], 100 * result.metrics['rms_tyre_load_ratio']


def _one_flaw(fields: tuple[str, ...], grade: str) -> SensorSuite:
    parts = sensor_suite(grade)
    return SensorSuite(*(replace(SensorSuite().channel(c),
                                 **{f: getattr(parts.channel(c), f) for f in fields})
                         for c in CHANNELS))


def _ride_table(road: str, seed: int, strategies, suites: dict[str, SensorSuite],
                with_tyre: bool) -> None:
    """One row per strategy: the true-state ride, then the ride on each suite's estimate
    (rms sprung acceleration and its change; with ``with_tyre`` the rms tyre load)."""
    print('| strategy | true state | ' + ' | '.join(suites) + ' |')
    print('|---|---|' + '---|' * len(suites))
    for strategy in strategies:
        cfg = config_from_settings(road, strategy)
        acc0, tyre0 = _ride(simulate(cfg, engine='python'))
        cells = []
        for suite in suites.values():
            acc, tyre = _ride(simulate_rig(cfg, suite, seed=seed))
            change = f'{100 * (acc / acc0 - 1):+.1f} %'
            cells.append(f'{acc:.3f} ({change}) / {tyre:.2f}' if with_tyre else change)
        base = f'{acc0:.3f} / {tyre0:.2f}' if with_tyre else f'{acc0:.3f}'
        print(f'| {strategy} | {base} | ' + ' | '.join(cells) + ' |')


def loop_table(road: str, seed: int, strategies) -> None:
    print(f'{road}: rms sprung acceleration [m/s²] (change vs the true state) / rms tyre '
          'load over static [%]')
    _ride_table(road, seed, strategies, {g: sensor_suite(g) for g in GRADES}, True)


def imperfections_table(road: str, seed: int, strategies, grade: str) -> None:
    suites = {'none (ideal)': sensor_suite('ideal')}
    suites.update({name: _one_flaw(f, grade) for name, f in IMPERFECTIONS.items()})
    suites[f'all ({grade})'] = sensor_suite(grade)
    print(f'{road}: rms sprung acceleration [m/s²], change vs the true-state run, one '
          f'{grade}-grade imperfection at a time over exact sensors')
    _ride_table(road, seed, strategies, suites, False)


def cost(seed: int) -> None:
    cfg, cols = _truth('random', 'skyhook')
    truth = truth_signals(cols, cfg.plant)
    current = np.concatenate([[0.0], cols['current'][:-1]]).tolist()
    print(f'load average before: {os.getloadavg()[0]:.2f}')
    print('| grade | p50 [us] | p99 [us] | mean [us] | samples |')
    print('|---|---|---|---|---|')
    for grade in GRADES:
        suite = sensor_suite(grade)
        raw = sense(truth['acc_s'], truth['acc_u'], truth['deflection'], suite, cfg.dt, seed)
        est = StateEstimator(EstimatorParams(), suite, cfg.dt)
        rows = list(zip(raw['acc_s'].tolist(), raw['acc_u'].tolist(),
                        raw['deflection'].tolist(), current))
        ns = np.empty(len(rows))
        clock = time.perf_counter_ns
        for k, (a_s, a_u, d, i) in enumerate(rows):
            t0 = clock()
            est.update(a_s, a_u, d, i)
            ns[k] = clock() - t0
        us = ns / 1e3
        print(f'| {grade} | {np.percentile(us, 50):.0f} | {np.percentile(us, 99):.0f} | '
              f'{us.mean():.0f} | {len(us)} |')
    print(f'load average after: {os.getloadavg()[0]:.2f}')


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('what', choices=('filter', 'after-steps', 'loop', 'imperfections',
                                         'cost'))
    parser.add_argument('--strategy', default='skyhook', choices=STRATEGIES,
                        help='truth run of filter / after-steps (default skyhook)')
    parser.add_argument('--strategies', default=','.join(STRATEGIES),
                        help='loop / imperfections: comma-separated (default all)')
    parser.add_argument('--road', default='random', help='loop / imperfections / after-steps')
    parser.add_argument('--seed', type=int, default=1, help='sensor noise seed')
    parser.add_argument('--grade', default='typical', choices=GRADES,
                        help='imperfections: whose parts; after-steps: the sensors '
                             '(default typical)')
    args = parser.parse_args()
    strategies = [s for s in args.strategies.split(',') if s]
    if args.what == 'filter':
        filter_table(args.strategy, args.seed)
    elif args.what == 'after-steps':
        after_steps(args.strategy, args.seed, args.road, args.grade)
    elif args.what == 'loop':
        loop_table(args.road, args.seed, strategies)
    elif args.what == 'imperfections':
        imperfections_table(args.road, args.seed, strategies, args.grade)
    else:
        cost(args.seed)


if __name__ == '__main__':
    main()
