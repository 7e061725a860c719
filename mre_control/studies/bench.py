"""Study throughput on Dask: numbers, never pass/fail (docs/studies.md).

``mre bench --study`` (or ``python -m mre_control.studies.bench [--runs N] [--out FILE]``)
measures, on a
LocalCluster of 1 and of 2 workers, runs/s and closed-loop steps/s of a fixed set of
runs for several batch sizes, the scaling efficiency from 1 to 2 workers, the round trip
of an empty task (the overhead per task), and, for tuning, ask-and-tell batches against
optuna-integration's DaskStorage where that is installed.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path
import sys
import time
from typing import Any, Sequence

from mre_control.studies.runner import execute, make_tasks
from mre_control.studies.spec import parse_study

BATCHES = (1, 8, 32, 128)


def _spec(runs: int):
    return parse_study({'base': {'scenario': 'iso_C', 'duration': 1.0},
                        'grid': {'road.seed': list(range(runs))}})


def _noop(x: int) -> int:
    return x


def task_overhead(client: Any, n: int = 200) -> float:
    """Mean wall time of one empty task submitted with ``n`` others [s]."""
    t0 = time.perf_counter()
    client.gather([client.submit(_noop, i, pure=False) for i in range(n)])
    return (time.perf_counter() - t0) / n


def throughput(client: Any | None, runs: int, batch: int) -> dict[str, float]:
    """runs/s and steps/s of ``runs`` 1 s ISO C runs (proposed, 1 kHz) in tasks of
    ``batch``."""
    spec = _spec(runs)
    tasks = make_tasks(spec.runs, batch, 'native')
    outcome = execute(tasks, client)
    steps = sum(r.config.duration * r.config.rate_hz for r in spec.runs)
    return {'batch': batch, 'tasks': len(tasks), 'wall_s': outcome.wall_s,
            'runs_per_s': runs / outcome.wall_s, 'steps_per_s': steps / outcome.wall_s}


def tune_methods(client: Any, workers: int, trials: int) -> dict[str, Any]:
    """trials/s of ask-and-tell batches (this package) and of DaskStorage with one
    ``study.optimize`` per worker, on the same toy (skyhook c_sky, bump + 2 ISO roads)."""
    from mre_control.studies.runner import run_task
    from mre_control.studies.tune import make_study, optimise, parse_tune, score, task_of
    spec = parse_tune({
        'strategy': 'skyhook', 'base': {'duration': 1.0},
        'params': {'c_sky': {'low': 10.0, 'high': 5e4, 'log': True}}, 'trials': trials,
        'training': [{'scenario': 'bump'}, {'scenario': 'iso_C', 'road.seed': [1, 2]}],
        'heldout': [{'scenario': 'bump'}]})
    t0 = time.perf_counter()
    optimise(spec, client, workers, 'native')
    ask_tell = trials / (time.perf_counter() - t0)
    out: dict[str, Any] = {'trials': trials, 'ask_and_tell_trials_per_s': ask_tell}
    try:
        from optuna_integration import DaskStorage
    except ImportError:
        out['dask_storage_trials_per_s'] = None
        return out
    import optuna
    storage = DaskStorage(client=client)
    study = optuna.create_study(storage=storage, direction='minimize',
                                sampler=make_study(0).sampler)

    def objective(trial):
        gains = {'c_sky': trial.suggest_float('c_sky', 10.0, 5e4, log=True)}
        return score(spec, run_task(task_of(spec, spec.training, gains, 'native')))['objective']

    per = [trials // workers + (i < trials % workers) for i in range(workers)]
    t0 = time.perf_counter()
    client.gather([client.submit(study.optimize, objective, n_trials=n, pure=False)
                   for n in per])
    out['dask_storage_trials_per_s'] = trials / (time.perf_counter() - t0)
    return out


def run(runs: int, batches: Sequence[int], trials: int) -> dict[str, Any]:
    """Every figure of the module doc, as a JSON-ready dict."""
    from distributed import Client, LocalCluster

    from mre_control.bench.main import machine_info
    from mre_control.studies.output import versions
    result: dict[str, Any] = {'machine': machine_info(), 'versions': versions(),
                              'runs': runs, 'scenario': 'iso_C, 1 s at 1 kHz, proposed',
                              'in_process': throughput(None, runs, runs), 'workers': {}}
    for n in (1, 2):
        with LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                          dashboard_address=None, silence_logs=40) as cluster, \
                Client(cluster) as client:
            throughput(client, min(runs, 32), 8)              # warm the workers up
            result['workers'][n] = {
                'task_overhead_s': task_overhead(client),
                'batches': [throughput(client, runs, b) for b in batches]}
            if n == 2 and trials:
                result['tune'] = tune_methods(client, n, trials)
    best = {n: max(b['runs_per_s'] for b in w['batches']) for n, w in result['workers'].items()}
    result['scaling_efficiency_1_to_2'] = best[2] / (2 * best[1])
    return result


def report(result: dict[str, Any]) -> str:
    """The figures as a text table."""
    m = result['machine']
    lines = [f'{m["cpu"]}, {m["cores"]} cores, Python {m["python"]}, {m["date"]}',
             f'{result["runs"]} runs of {result["scenario"]}; in process (no Dask): '
             f'{result["in_process"]["runs_per_s"]:.0f} runs/s',
             'workers  batch  tasks  runs/s   steps/s     task overhead']
    for n, w in result['workers'].items():
        for b in w['batches']:
            lines.append(f'{n:7d}  {b["batch"]:5d}  {b["tasks"]:5d}  {b["runs_per_s"]:6.0f}  '
                         f'{b["steps_per_s"]:9.3g}   {1e3 * w["task_overhead_s"]:.2f} ms')
    lines.append(f'scaling efficiency 1 -> 2 workers (best batch): '
                 f'{100 * result["scaling_efficiency_1_to_2"]:.0f} %')
    if 'tune' in result:
        t = result['tune']
        ds = t['dask_storage_trials_per_s']
        lines.append(f'tune, {t["trials"]} trials on 2 workers: ask-and-tell '
                     f'{t["ask_and_tell_trials_per_s"]:.1f} trials/s, DaskStorage '
                     + (f'{ds:.1f} trials/s' if ds else 'not installed'))
    return '\n'.join(lines)


def main(argv: Sequence[str] | None = None, command: Sequence[str] | None = None) -> int:
    """Entry point: print the table, write the JSON."""
    p = argparse.ArgumentParser(prog='python -m mre_control.studies.bench',
                                description=__doc__.split('\n\n')[0])
    p.add_argument('--runs', type=int, default=512, help='runs per measurement')
    p.add_argument('--batches', default=','.join(map(str, BATCHES)), help='batch sizes')
    p.add_argument('--trials', type=int, default=24, help='tuning trials (0: skip)')
    p.add_argument('--out', default='out/bench_study.json', help='JSON output')
    args = p.parse_args(argv)
    result = run(args.runs, [int(b) for b in args.batches.split(',')], args.trials)
    result['command'] = list(command or ['python', '-m', 'mre_control.studies.bench',
                                         *(sys.argv[1:] if argv is None else argv)])
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2, default=str) + '\n')
    print(report(result))
    return 0


if __name__ == '__main__':
    sys.exit(main())
