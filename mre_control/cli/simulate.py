"""``mre simulate``: the offline closed loop (no ROS graph), its files and figures."""
from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path
import sys
from typing import Any, Mapping, Sequence

from mre_control.cli.parser import fail
from mre_control.cli.progress import progress_printer
from mre_control.core.controller import STRATEGIES
from mre_control.runtime.gains import gain_set_settings
from mre_sim.rig_loop import SENSOR_CHOICES, sensor_grade, simulate_rig
from mre_sim.simulation import (
    COLUMNS,
    ENGINES,
    SCENARIOS,
    SimResult,
    SimulationConfig,
    config_from_settings,
    resolve_engine,
    settings_from_params_file,
    simulate,
)

STRATEGY_HELP = ('control law: proposed (the switching controller), adaptive (its adaptive '
                 'linearizing law alone), ann (its RBF network law alone), passive (a '
                 'constant current), skyhook, groundhook')
SCENARIO_HELP = ('road under the tyre: the paper\'s bump or random road, an ISO 8608 class '
                 '(iso_A .. iso_H), a sine, a chirp, or a flat road')
CHIRP_SETTLE = 2.0
"""Time after a chirp's sweep that ``--response`` adds to the record by default [s]: the
ratio of spectra needs the whole response inside the record."""


def engine_text(engine: str, asked: str) -> str:
    """What ``mre simulate`` says about the ``engine`` it runs for ``--engine asked``."""
    if engine == 'native':
        return 'native: the closed loop in C (mre_control.native._loop)'
    if engine == 'python-rig':
        return 'python-rig: the reference loop with the sensor models and the estimator'
    if asked == 'python':
        return 'python: the reference loop'
    return ('python: the reference loop; the C loop is not built here (an install with a C '
            'compiler builds it): the same columns, slower')


def write_run(result: SimResult, out: Path, extra: Mapping[str, Any] | None = None) -> None:
    """Write ``timeseries.csv`` (:data:`COLUMNS`, then any further columns of the result,
    such as a rig run's estimates) and ``run.json`` (metrics and their SI units, every
    parameter, the result's counters and ``extra``) into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    names = COLUMNS + tuple(c for c in result.columns if c not in COLUMNS)
    with open(out / 'timeseries.csv', 'w', newline='') as fh:
        writer = csv.writer(fh)
        writer.writerow(names)
        data = [result.columns[c] for c in names]
        for row in zip(*data):
            writer.writerow([repr(float(v)) for v in row])
    doc = run_doc(result.config, result.metrics, result.engine, names, extra)
    if result.counters:
        doc['counters'] = result.counters
    (out / 'run.json').write_text(json.dumps(doc, indent=2, sort_keys=False) + '\n')


def run_doc(config: Any, metrics: Mapping[str, float], engine: str = 'python',
            columns: Sequence[str] = COLUMNS, extra: Mapping[str, Any] | None = None
            ) -> dict[str, Any]:
    """run.json's content: the metrics (NaN as null) and their SI units, every parameter
    of ``config``, the columns of timeseries.csv and ``extra``."""
    from mre_control.runtime.tables import json_metrics, si_units
    units = si_units()
    return {'metrics': json_metrics(metrics),
            'metric_units': {k: units[k] for k in metrics if k in units},
            **config.as_dict(), 'strategy': config.controller.strategy, 'engine': engine,
            'units': 'SI (m, s, kg, N, A)', 'columns': list(columns), **(extra or {})}


def _run(cfg: SimulationConfig, engine: str, quiet: bool, what: str = '',
         sensors: tuple[str, int] | None = None) -> SimResult:
    """One run on ``engine``, or the rig loop when ``sensors`` = (grade, seed)."""
    label = (f'simulate {cfg.scenario}/{what or cfg.controller.strategy} '
             f'({cfg.duration:g} s, {engine})')
    progress = progress_printer(label) if not quiet else None
    if sensors is None:
        return simulate(cfg, progress=progress, engine=engine)
    from mre_control.core.sensors import sensor_suite
    return simulate_rig(cfg, sensor_suite(sensors[0]), seed=sensors[1], progress=progress)


def _response(args: argparse.Namespace, settings: list[str], engine: str,
              results: dict[str, SimResult], out: Path) -> list[Path]:
    """The passive envelope runs, the transmissibility of every run, its table and
    figure (``--response``)."""
    from mre_control.runtime.labels import scenario_title
    from mre_control.runtime.response_figure import (
        ENVELOPE,
        WELCH_BAND,
        method_for,
        response_table,
        responses,
        write_response,
    )
    first = next(iter(results.values())).config
    runs = {label: r.columns for label, r in results.items()}
    for label, current in zip(ENVELOPE, (0.0, first.controller.i_max)):
        cfg = config_from_settings(args.scenario, 'passive', first.duration, args.rate,
                                   settings + [f'passive_current={current!r}'])
        runs[label] = _run(cfg, engine, args.quiet, label).columns
    method = method_for(SCENARIOS[args.scenario][0])
    road = first.road()
    band = (road.f0, road.f1) if method == 'chirp' else WELCH_BAND
    curves = responses(runs, first.dt, method, band)
    print(response_table(curves))
    return write_response(curves, out / 'figures', scenario_title(first))


def _simulate(args: argparse.Namespace) -> int:
    from mre_control.runtime.figures import write_figures
    from mre_control.runtime.labels import run_label, scenario_title, unique
    from mre_control.runtime.response_figure import BROADBAND
    from mre_control.runtime.tables import metrics_table
    out = Path(args.out)
    # an unreadable file: OSError or ParameterError, one line from mre_control.cli.app.main
    settings = (settings_from_params_file(args.params) if args.params else []) + args.set
    if args.compare and any(s.split('=', 1)[0] in ('strategy', 'controller.strategy')
                            for s in settings):
        return fail(args, '--compare runs every strategy: drop --set strategy=...')
    if args.response and SCENARIOS[args.scenario][0] not in BROADBAND + ('iso',):
        return fail(args, f'--response needs a broadband road (chirp, random or iso_*), not '
                          f'{args.scenario}')
    from mre_control.native import NativeUnavailable
    try:
        engine = resolve_engine(args.engine)
    except NativeUnavailable as exc:
        return fail(args, f'--engine native: {exc}')
    grade = sensor_grade(args.sensors)
    sensors, rig = None, None
    if grade != 'ideal':
        if args.engine == 'native':
            return fail(args, f'--engine native runs the loop on the true state only; '
                              f'--sensors {args.sensors} runs the python rig loop')
        from dataclasses import asdict

        from mre_control.core.estimator import EstimatorParams
        engine, sensors = 'python-rig', (grade, args.sensor_seed)
        rig = {'sensors': {'grade': grade, 'seed': args.sensor_seed,
                           'estimator': asdict(EstimatorParams())}}
    duration = args.duration
    if duration is None and args.response and args.scenario == 'chirp':
        duration = SCENARIOS['chirp'][2] + CHIRP_SETTLE
    strategies = list(STRATEGIES) if args.compare else [args.strategy]
    configs = [config_from_settings(  # every setting checked before any output
        args.scenario, strategy, duration, args.rate,
        (gain_set_settings(args.gains, strategy) if args.gains else []) + settings)
        for strategy in strategies]
    out.mkdir(parents=True, exist_ok=True)      # (an --out that is a file: one line)
    print(f'mre simulate: engine {engine_text(engine, args.engine)}', file=sys.stderr)
    results: dict[str, SimResult] = {}
    for cfg in configs:
        result = _run(cfg, engine, args.quiet, sensors=sensors)
        ran = result.config.controller.strategy      # --set strategy=... wins over --strategy
        write_run(result, out / ran if args.compare else out, rig)
        results[ran] = result
    labels = unique(run_label(r.config) for r in results.values())
    by_label = dict(zip(labels, results.values()))
    title = scenario_title(next(iter(results.values())).config)
    print(f'{title}, {engine} engine')
    print(metrics_table({label: r.metrics for label, r in by_label.items()}))
    if args.compare or args.figures:
        paths = write_figures({k: r.columns for k, r in by_label.items()}, out / 'figures',
                              title=title)
        print(f'figures: {", ".join(str(p) for p in paths)}')
    if args.response:
        paths = _response(args, settings, engine, by_label, out)
        print(f'response: {", ".join(str(p) for p in paths)}')
    print(f'results in {out}')
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``mre simulate`` to the subcommands."""
    sim = sub.add_parser(
        'simulate', help='offline closed-loop simulation (no ROS graph)',
        description='Run the closed loop (plant, observer, controller, current driver) '
                    'offline, without a ROS graph, exactly as the node suite steps it; '
                    'write the time series and every parameter, print the metrics.')
    sim.add_argument('--scenario', default='bump', choices=sorted(SCENARIOS),
                     help=SCENARIO_HELP)
    sim.add_argument('--strategy', default='proposed', choices=STRATEGIES,
                     help=STRATEGY_HELP)
    sim.add_argument('--duration', type=float, default=None,
                     help='simulated time [s] (default: the scenario\'s)')
    sim.add_argument('--rate', type=float, default=1000.0, help='control rate [Hz]')
    sim.add_argument('--set', action='append', default=[], metavar='KEY=VALUE',
                     help='override a parameter, repeatable: plant.ms=2.5, nominal.k0a=2e4, '
                          'k_sliding=5, observer.c6=2, road.height=0.01, substeps=4, '
                          'plant_set=table1_literal_si; an unknown key lists the valid ones '
                          '(default: none)')
    sim.add_argument('--params', action='extend', nargs='+', default=[], metavar='FILE',
                     help='ROS 2 params files, layered in order as the nodes apply them '
                          '(plant.* from the plant_simulator\'s section, nominal.* and the '
                          'gains from the switching_controller\'s; a node\'s own section '
                          'beats /** in any file order); --set overrides them (default: none)')
    sim.add_argument('--gains', default=None, metavar='NAME',
                     help='named gain set, config/gains/NAME/<strategy>.yaml (e.g. tuned), '
                          'applied before --params and --set (default: none, the built-in gains)')
    sim.add_argument('--compare', action='store_true',
                     help='run every strategy, print a table and write figures')
    sim.add_argument('--figures', action='store_true', help='write figures for one run too')
    sim.add_argument('--response', action='store_true',
                     help='frequency response |xs/zr|, |acc/zr| of each run beside the passive '
                          'car at 0 A and at I_max (chirp: ratio of spectra, the record '
                          f'{CHIRP_SETTLE:g} s longer than the sweep; random/iso: Welch)')
    sim.add_argument('--engine', default='auto', choices=ENGINES,
                     help='python: the reference loop; native: the same loop in C (same '
                          'columns to the bit); auto: native where it is built')
    sim.add_argument('--sensors', default='ideal', choices=SENSOR_CHOICES,
                     help='ideal (default): the controller sees the true state; typical, '
                          'poor: it sees the Kalman estimate from modelled accelerometers '
                          'and a deflection sensor of that grade (docs/estimation.md), and '
                          'timeseries.csv adds the raw signals and the estimates; rig: '
                          'typical')
    sim.add_argument('--sensor-seed', type=int, default=0, metavar='N',
                     help='seed of the sensor noise (--sensors typical|poor; default 0)')
    sim.add_argument('--quiet', action='store_true', help='no progress display')
    sim.add_argument('--out', default='out/simulate', metavar='DIR',
                     help='output directory: timeseries.csv, run.json and figures/ (with '
                          '--compare one subdirectory per strategy)')
    sim.set_defaults(func=_simulate)
