"""``mre simulate``: the offline closed loop (no ROS graph), its files and figures."""
from __future__ import annotations

import argparse
import csv
import json
import math
from pathlib import Path
import sys
from typing import Any, Mapping

from mre_control.cli.progress import progress_printer
from mre_control.core.controller import STRATEGIES
from mre_sim.simulation import (
    COLUMNS,
    ENGINES,
    SCENARIOS,
    SimResult,
    config_from_settings,
    metrics_table,
    resolve_engine,
    settings_from_params_file,
    simulate,
)


def write_run(result: SimResult, out: Path) -> None:
    """Write ``timeseries.csv`` and ``run.json`` (metrics and every parameter) into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    with open(out / 'timeseries.csv', 'w', newline='') as fh:
        writer = csv.writer(fh)
        writer.writerow(COLUMNS)
        data = [result.columns[c] for c in COLUMNS]
        for row in zip(*data):
            writer.writerow([repr(float(v)) for v in row])
    (out / 'run.json').write_text(json.dumps(
        run_doc(result.config, result.metrics, result.engine), indent=2, sort_keys=False)
        + '\n')


def run_doc(config: Any, metrics: Mapping[str, float], engine: str = 'python'
            ) -> dict[str, Any]:
    """run.json's content: the metrics (NaN as null) and every parameter of ``config``."""
    clean = {k: (None if isinstance(v, float) and math.isnan(v) else v)
             for k, v in metrics.items()}
    return {'metrics': clean, **config.as_dict(), 'strategy': config.controller.strategy,
            'engine': engine, 'units': 'SI (m, s, kg, N, A)', 'columns': list(COLUMNS)}


def _simulate(args: argparse.Namespace) -> int:
    from mre_control.runtime.figures import write_figures
    out = Path(args.out)
    strategies = list(STRATEGIES) if args.compare else [args.strategy]
    results: dict[str, SimResult] = {}
    settings = (settings_from_params_file(args.params) if args.params else []) + args.set
    from mre_control.native import NativeUnavailable
    try:
        engine = resolve_engine(args.engine)
    except NativeUnavailable as exc:
        print(f'mre: error: --engine native: {exc}', file=sys.stderr)
        return 2
    for strategy in strategies:
        cfg = config_from_settings(args.scenario, strategy, args.duration, args.rate, settings)
        label = f'simulate {args.scenario}/{strategy} ({cfg.duration:g} s, {engine})'
        result = simulate(cfg, progress=progress_printer(label) if not args.quiet else None,
                          engine=engine)
        results[strategy] = result
        write_run(result, out / strategy if args.compare else out)
    print(metrics_table(results))
    if args.compare or args.figures:
        paths = write_figures({k: r.columns for k, r in results.items()}, out / 'figures',
                              title=args.scenario)
        print(f'figures: {", ".join(str(p) for p in paths)}')
    print(f'results in {out}')
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``mre simulate`` to the subcommands."""
    sim = sub.add_parser('simulate', help='offline closed-loop simulation (no ROS graph)')
    sim.add_argument('--scenario', default='bump', choices=sorted(SCENARIOS))
    sim.add_argument('--strategy', default='proposed', choices=STRATEGIES)
    sim.add_argument('--duration', type=float, default=None,
                     help='simulated time [s] (default: the scenario\'s)')
    sim.add_argument('--rate', type=float, default=1000.0, help='control rate [Hz]')
    sim.add_argument('--set', action='append', default=[], metavar='KEY=VALUE',
                     help='override a parameter: plant.ms=2.5, nominal.k0a=2e4, '
                          'k_sliding=5, observer.c6=2, road.height=0.01, substeps=4, '
                          'plant_set=table1_literal_si')
    sim.add_argument('--params', default=None, metavar='FILE',
                     help='ROS 2 params file (plant.*, nominal.*, controller fields); '
                          '--set overrides it')
    sim.add_argument('--compare', action='store_true',
                     help='run every strategy, print a table and write figures')
    sim.add_argument('--figures', action='store_true', help='write figures for one run too')
    sim.add_argument('--engine', default='auto', choices=ENGINES,
                     help='python: the reference loop; native: the same loop in C (same '
                          'columns to the bit); auto (default): native where it is built')
    sim.add_argument('--quiet', action='store_true', help='no progress display')
    sim.add_argument('--out', default='out/simulate', help='output directory')
    sim.set_defaults(func=_simulate)
