"""``mre tune`` as a command: optimise on the cluster, then write trials.parquet,
history.png and tune.json (also when Ctrl-C stopped it: the finished trials, marked
interrupted, exit code 130), and after a full run heldout.json and best.yaml."""
from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path
import sys
import time
from typing import Any, Mapping, Sequence

from mre_control.studies import engine as E
from mre_control.studies.metrics import UNITS
from mre_control.studies.spec import SpecError
from mre_control.studies.tune import (
    TuneSpec,
    best_record,
    evaluate,
    finite_mean,
    load_tune,
    objective_text,
    optimise,
    params_yaml,
    reference_values,
    road_label,
    score,
    task_of,
)


def heldout_table(spec: TuneSpec, best: Sequence[Mapping[str, Any]],
                  baseline: Sequence[Mapping[str, Any]]) -> tuple[list[dict[str, Any]], str]:
    """Per held-out road: the objective and constraint metrics of the tuned and the
    baseline (the spec's base) gains; and that as a text table with units."""
    metrics = list(dict.fromkeys([spec.objective, *(n for n, _ in spec.constraints)]))
    rows = []
    for rc, b, o in zip(spec.heldout, sorted(best, key=lambda r: r['index']),
                        sorted(baseline, key=lambda r: r['index'])):
        rows.append({'road': road_label(rc), 'tuned': {m: b[m] for m in metrics},
                     'baseline': {m: o[m] for m in metrics},
                     'tuned_status': b['status'], 'baseline_status': o['status']})
    width = max(len(r['road']) for r in rows)
    head = ''.join(f'  {m + " [" + UNITS[m] + "]":>26s}' for m in metrics)
    lines = [f'{"held-out road":{width}s}  {"gains":8s}' + head]
    for r in rows:
        for which in ('tuned', 'baseline'):
            cells = ''.join(f'  {r[which][m]:26.4g}' for m in metrics)
            lines.append(f'{r["road"] if which == "tuned" else "":{width}s}  {which:8s}' + cells)
    return rows, '\n'.join(lines)


def trial_columns(spec: TuneSpec) -> list[str]:
    """Columns of trials.parquet (so a table with no finished trial has them too)."""
    return ['trial', *(g.name for g in spec.gains), 'objective', 'feasible',
            *(f'violation.{k}' for k in ('failed_runs', *(n for n, _ in spec.constraints))),
            *(f'mean.{k}' for k in UNITS)]


def trial_rows(spec: TuneSpec, records: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """One row of trials.parquet per trial record, in trial order."""
    return [{'trial': r['trial'], **{g.name: r[g.name] for g in spec.gains},
             'objective': r['objective'], 'feasible': r['feasible'],
             **{f'violation.{k}': v for k, v in r['constraints'].items()},
             **{f'mean.{k}': v for k, v in r['means'].items()}}
            for r in sorted(records, key=lambda r: r['trial'])]


def run_tune_command(args: argparse.Namespace) -> int:
    """``mre tune``: parse, check, optimise, write best.yaml, trials.parquet, history.png,
    heldout.json and tune.json."""
    from mre_control.studies import output
    from mre_control.studies.cluster import ClusterError, worker_count
    from mre_control.studies.progress import run_progress
    from mre_control.studies.setup import _fail, open_cluster, prepare
    try:
        spec = load_tune(args.spec)
    except SpecError as exc:
        return _fail('tune', exc.key, exc.reason)
    if args.trials is not None:
        if args.trials < 1:
            return _fail('tune', '--trials', f'{args.trials} is not >= 1')
        spec = replace(spec, trials=args.trials)
    engine = prepare('tune', args, spec.engine or 'auto', 'engine')
    if isinstance(engine, int):
        return engine
    out = Path(args.out)
    start = time.perf_counter()
    try:
        with open_cluster(args) as (client, where):
            parallel = worker_count(client) if client is not None else 1
            if not args.quiet:
                print(f'tune: {spec.trials} trials of {len(spec.training)} training runs, '
                      f'{parallel} at a time on {where["cluster"]}, engine {engine}',
                      file=sys.stderr)
            progress = None if args.quiet else run_progress('tune', 'trials')
            t0 = time.perf_counter()
            _, records, interrupted = optimise(spec, client, parallel, engine, progress)
            wall = time.perf_counter() - t0
            best = best_record(records)
            base_gains = {g.name: spec.base.get(g.name, getattr(
                E.ControllerParams(), g.name)) for g in spec.gains}
            chosen = {g.name: best[g.name] for g in spec.gains} if best else None
            held = held_ref = None
            if not interrupted:
                try:
                    held = evaluate([task_of(spec, spec.heldout, chosen or base_gains,
                                             engine),
                                     task_of(spec, spec.heldout, base_gains, engine)], client)
                    held_ref = reference_values(spec, spec.heldout, client, engine)
                except KeyboardInterrupt:
                    interrupted = True
    except ClusterError as exc:
        return _fail('tune', '--scheduler', str(exc))
    except KeyboardInterrupt:                 # before the first trial or while closing
        print('mre tune: interrupted', file=sys.stderr)
        return 130
    output.write_table(out / 'trials.parquet', trial_rows(spec, records),
                       trial_columns(spec))
    output.history_figure([r['objective'] for r in records], [r['feasible'] for r in records],
                          spec.objective, out / 'history.png')
    summary = {
        'spec_file': str(args.spec), 'spec': spec.resolved(), 'versions': output.versions(),
        'machine': output.machine(), 'where': where, 'engine': engine,
        'method': f'ask-and-tell, batches of {parallel} trials (one Dask task per trial)',
        'constraints_handling': 'Trial.set_constraint (read by TPESampler): infeasible '
                                'trials are kept and never chosen as best; failed_runs <= 0 '
                                'is added',
        'best': best and {'trial': best['trial'], 'gains': chosen,
                          'objective': best['objective']},
        'interrupted': interrupted, 'trials_done': len(records),
        'trials_feasible': sum(r['feasible'] for r in records),
        'wall_time_s': wall, 'trials_per_s': len(records) / wall if wall > 0 else None,
        'total_time_s': time.perf_counter() - start}
    output.write_json(out / 'tune.json', summary)
    if interrupted:
        print(f'mre tune: interrupted: {len(records)}/{spec.trials} trials finished, written '
              f'to {out / "trials.parquet"} and tune.json; the held-out roads were not run '
              f'and best.yaml is not written', file=sys.stderr)
        return 130
    rows, table = heldout_table(spec, held[0], held[1])
    output.write_json(out / 'heldout.json', {
        'gains': {'tuned': chosen, 'baseline': base_gains}, 'roads': rows,
        'units': {m: UNITS[m] for m in rows[0]['tuned']},
        'mean': {which: {m: finite_mean([r[which][m] for r in rows])
                         for m in rows[0]['tuned']} for which in ('tuned', 'baseline')},
        'objective': {which: score(spec, rows_, held_ref)['objective']
                      for which, rows_ in (('tuned', held[0]), ('baseline', held[1]))},
        'reference': spec.reference})
    print(table)
    if best is None:
        print(f'mre tune: no feasible trial in {len(records)}: best.yaml not written; the '
              f'held-out table shows the baseline gains', file=sys.stderr)
        return 1
    header = [f'mre tune {args.spec}: {spec.strategy}, trial {best["trial"]} of '
              f'{len(records)} (TPE seed {spec.seed}, batches of {parallel})',
              f'objective: mean {objective_text(spec)} over {len(spec.training)} training '
              f'roads = {best["objective"]:.6g}', 'SI units. Layer it after '
              'the package file: mre run --params FILE, ros2 launch mre_control '
              'suite.launch.py extra_params_file:=FILE; offline: mre simulate --params FILE']
    (out / 'best.yaml').write_text(params_yaml(spec, chosen, header))
    gains_text = ', '.join(f'{k}={v:.6g}' for k, v in chosen.items())
    print(f'best: trial {best["trial"]}: {gains_text}; mean {objective_text(spec)} '
          f'{best["objective"]:.4g} (training)\n'
          f'written: {out / "best.yaml"}, trials.parquet, history.png, heldout.json')
    return 0
