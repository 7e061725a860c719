"""``mre study`` and ``mre tune``: parameter studies and gain tuning on a Dask cluster.

Bad input (spec, options, scheduler, output directory) is refused before any run with
one line ``mre <cmd>: error: <key>: <reason>`` and exit code 2. A study exits 1 if some
runs failed (their rows say why), 130 when stopped with Ctrl-C (the finished rows are
written). See docs/studies.md.
"""
from __future__ import annotations

import argparse
from pathlib import Path
import sys
import time
from typing import Any

from mre_control.studies.setup import _fail, open_cluster, prepare

STUDY_HELP = 'parameter study (grid and/or Monte Carlo) on a Dask cluster'
TUNE_HELP = 'tune controller gains with Optuna (TPE) on a Dask cluster'
STUDY_DESCRIPTION = ('Run the offline closed loop over a grid of parameters and/or Monte '
                     'Carlo draws (SPEC.yaml, docs/studies.md) on a Dask cluster; write '
                     'results.parquet, study.json and figures. Exit code 1 if some runs '
                     'failed, 130 when stopped with Ctrl-C (the finished rows are written).')
TUNE_DESCRIPTION = ('Tune controller gains with Optuna (TPE) over the offline closed loop '
                    'on a Dask cluster (SPEC.yaml, docs/studies.md); write trials.parquet, '
                    'tune.json, history.png and the best gains as a params file (best.yaml).')


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument('spec', metavar='SPEC.yaml', help='the spec (docs/studies.md)')
    p.add_argument('--out', required=True, metavar='DIR',
                   help='output directory (required; no default)')
    p.add_argument('--scheduler', default=None, metavar='tcp://HOST:PORT',
                   help='use this Dask scheduler (default: start a LocalCluster)')
    p.add_argument('--workers', type=int, default=None, metavar='N',
                   help='LocalCluster worker processes (default: the CPU count); 0: run '
                        'in this process, without Dask')
    p.add_argument('--quiet', action='store_true', help='no progress display')


def add_study_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``mre study``."""
    from mre_control.studies.engine import ENGINES
    p = subparsers.add_parser('study', help=STUDY_HELP, description=STUDY_DESCRIPTION)
    _common(p)
    p.add_argument('--engine', default=None, choices=ENGINES,
                   help="simulation engine (default: the spec's, else auto: native where "
                        'built)')
    p.add_argument('--batch-size', type=int, default=None, metavar='B',
                   help='runs per Dask task (default: the runs of 128000 closed-loop '
                        'steps, e.g. 128 of 1 s at 1 kHz; fewer when that leaves a worker '
                        'fewer than 4 tasks)')
    p.set_defaults(func=run_study)
    return p


def add_tune_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``mre tune``."""
    p = subparsers.add_parser('tune', help=TUNE_HELP, description=TUNE_DESCRIPTION)
    _common(p)
    p.add_argument('--trials', type=int, default=None, metavar='N',
                   help="number of trials (default: the spec's)")
    p.set_defaults(func=run_tune)
    return p


def run_study(args: argparse.Namespace) -> int:
    """Run ``mre study``."""
    from mre_control.studies import output, runner
    from mre_control.studies.cluster import ClusterError, worker_count
    from mre_control.studies.progress import run_progress
    from mre_control.studies.spec import SpecError, load_study
    try:
        spec = load_study(args.spec)
    except SpecError as exc:
        return _fail('study', exc.key, exc.reason)
    if args.batch_size is not None and args.batch_size < 1:
        return _fail('study', '--batch-size', f'{args.batch_size} is not >= 1')
    engine = prepare('study', args, args.engine or spec.engine or 'auto', '--engine')
    if isinstance(engine, int):
        return engine
    out = Path(args.out)
    start = time.perf_counter()
    try:
        cluster = open_cluster(args)
        with cluster as (client, where):
            workers = worker_count(client) if client is not None else 1
            steps = sum(r.config.duration * r.config.rate_hz for r in spec.runs)
            batch = runner.batch_size(len(spec.runs), workers, args.batch_size,
                                      steps / max(len(spec.runs), 1))
            tasks = runner.make_tasks(spec.runs, batch, engine)
            if not args.quiet:
                print(f'study: {len(spec.runs)} runs in {len(tasks)} tasks of <= {batch} on '
                      f'{where["cluster"]} ({workers} workers), engine {engine}',
                      file=sys.stderr)
            progress = None if args.quiet else run_progress('study')
            outcome = runner.execute(tasks, client, progress, len(spec.runs))
    except ClusterError as exc:
        return _fail('study', '--scheduler', str(exc))
    rows = runner.full_rows(spec.runs, outcome, engine)
    output.write_table(out / 'results.parquet', rows)
    failed = sum(r['status'] != 'ok' for r in rows)
    figures = output.study_figures(rows, spec.grid, bool(spec.mc), spec.figures,
                                   out / 'figures')
    pareto = _pareto(rows, out, Path(args.spec).stem, len(spec.runs))
    steps_done = sum(r.config.duration * r.config.rate_hz for r in spec.runs
                     if r.index in outcome.rows)
    doc = {
        'command': ['mre', *sys.argv[1:]] if sys.argv[1:2] == ['study'] else None,
        'spec_file': str(args.spec), 'spec': spec.resolved(), 'versions': output.versions(),
        'machine': output.machine(), 'where': where, 'engine': engine,
        'batch_size': batch, 'tasks': len(tasks), 'runs': len(spec.runs),
        'runs_done': len(rows), 'runs_failed': failed, 'interrupted': outcome.interrupted,
        'wall_time_s': outcome.wall_s, 'total_time_s': time.perf_counter() - start,
        'runs_per_s': len(rows) / outcome.wall_s if outcome.wall_s > 0 else None,
        'steps_per_s': steps_done / outcome.wall_s if outcome.wall_s > 0 else None,
        'units': output.column_units(list(rows[0]) if rows else []),
        'figures': figures, 'pareto': pareto,
    }
    output.write_json(out / 'study.json', doc)
    print(f'{len(rows)}/{len(spec.runs)} runs ({failed} failed) in {outcome.wall_s:.2f} s, '
          f'{doc["runs_per_s"] or 0:.1f} runs/s; results in {out / "results.parquet"}')
    if outcome.interrupted:
        print('mre study: interrupted: the finished rows are written', file=sys.stderr)
        return 130
    return 1 if failed else 0


def _pareto(rows: list, out: Path, spec_name: str, runs: int) -> list[str]:
    """The comfort vs road-holding front per strategy (pareto.png, pareto.json), when
    some run finished; the files written."""
    from mre_control.runtime.pareto_report import write_pareto
    try:
        _, written = write_pareto(rows, out, f'study {spec_name}, {runs} runs')
    except ValueError:            # no finished run: nothing to draw
        return []
    return [str(p) for p in written]


def run_tune(args: argparse.Namespace) -> int:
    """Run ``mre tune``."""
    from mre_control.studies.tune_command import run_tune_command
    return run_tune_command(args)
