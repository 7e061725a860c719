"""``mre``: the user's front door (simulate offline; run, report and bench come with the
node suite)."""
from __future__ import annotations

import argparse
import csv
import json
import math
from pathlib import Path
import sys
from typing import Sequence

from mre_control.core.controller import STRATEGIES
from mre_control.core.errors import ParameterError
from mre_control.progress import progress_printer
from mre_control.simulation import (
    COLUMNS,
    SCENARIOS,
    SimResult,
    config_from_settings,
    metrics_table,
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
    metrics = {k: (None if isinstance(v, float) and math.isnan(v) else v)
               for k, v in result.metrics.items()}
    doc = {'metrics': metrics, **result.config.as_dict(),
           'strategy': result.config.controller.strategy,
           'units': 'SI (m, s, kg, N, A)', 'columns': list(COLUMNS)}
    (out / 'run.json').write_text(json.dumps(doc, indent=2, sort_keys=False) + '\n')


def _simulate(args: argparse.Namespace) -> int:
    from mre_control.figures import write_figures
    out = Path(args.out)
    strategies = list(STRATEGIES) if args.compare else [args.strategy]
    results: dict[str, SimResult] = {}
    settings = (settings_from_params_file(args.params) if args.params else []) + args.set
    for strategy in strategies:
        cfg = config_from_settings(args.scenario, strategy, args.duration, args.rate, settings)
        label = f'simulate {args.scenario}/{strategy} ({cfg.duration:g} s)'
        result = simulate(cfg, progress=progress_printer(label) if not args.quiet else None)
        results[strategy] = result
        write_run(result, out / strategy if args.compare else out)
    print(metrics_table(results))
    if args.compare or args.figures:
        paths = write_figures({k: r.columns for k, r in results.items()}, out / 'figures',
                              title=args.scenario)
        print(f'figures: {", ".join(str(p) for p in paths)}')
    print(f'results in {out}')
    return 0


def _bench(args: argparse.Namespace) -> int:
    from mre_control.bench import run_bench
    run_bench(Path(args.out), args.repeats)
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``mre``."""
    parser = argparse.ArgumentParser(
        prog='mre', description='Semiactive MRE vibration control: simulate, run, report, bench.')
    sub = parser.add_subparsers(dest='command', required=True)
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
    sim.add_argument('--quiet', action='store_true', help='no progress display')
    sim.add_argument('--out', default='out/simulate', help='output directory')
    sim.set_defaults(func=_simulate)
    bench = sub.add_parser('bench', help='benchmarks: print a table, write JSON')
    bench.add_argument('--repeats', type=int, default=5, help='repeats per figure (median)')
    bench.add_argument('--out', default='out/bench.json', help='JSON output file')
    bench.set_defaults(func=_bench)
    from mre_control.cli_bag import register as _rb
    _rb(sub)
    from mre_control.cli_identify import register as _ri
    _ri(sub)
    from mre_control.cli_run import register as _rr
    _rr(sub)
    from mre_control.cli_param import register as _rp
    _rp(sub)
    from mre_control.cli_live import register as _rl
    _rl(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``mre``."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ParameterError as exc:
        print(f'mre: error: {exc}', file=sys.stderr)
        return 2


if __name__ == '__main__':
    sys.exit(main())
