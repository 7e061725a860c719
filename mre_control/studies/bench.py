"""Study throughput on Dask: numbers, never pass/fail (docs/studies.md, Throughput).

``mre bench --study`` (or ``python -m mre_control.studies.bench [--runs N] [--out FILE]``)
measures runs/s and closed-loop steps/s of a fixed set of runs for several batch sizes
(runs per task) in this process without Dask (the same tasks, run one after the other:
the reference a worker is compared with) and on the commands' LocalCluster of 1 and of
2 workers; the three are alternated ``repeats`` times, since other jobs on the machine
make single figures unreliable, and each figure is kept with the load average at its
end. For each it also counts the CPU time per run of each process (the command's own:
client, scheduler and nannies; the workers), which does not depend on the machine's
load as much as the wall time does and shows what bounds the rate on few cores. It
also measures the round trip of an empty task (the overhead per task), the scaling
efficiency from 1 to 2 workers and, for tuning, ask-and-tell batches against
optuna-integration's DaskStorage where that is installed.
"""
from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import statistics
import sys
import time
from typing import Any, Callable, Sequence
import warnings

from mre_control.studies.runner import execute, make_tasks
from mre_control.studies.spec import parse_study

BATCHES = (1, 8, 32, 128)
IN_PROCESS = 'in_process'


def _spec(runs: int):
    return parse_study({'base': {'scenario': 'iso_C', 'duration': 1.0},
                        'grid': {'road.seed': list(range(runs))}})


def _noop(x: int) -> int:
    return x


def load() -> float:
    """The 1-minute load average (runnable processes; the machine has os.cpu_count())."""
    return os.getloadavg()[0]


def task_overhead(client: Any, n: int = 200) -> float:
    """Mean wall time of one empty task mapped with ``n`` others [s]."""
    t0 = time.perf_counter()
    client.gather(client.map(_noop, range(n), pure=False))
    return (time.perf_counter() - t0) / n


def _cpu_s(pid: int) -> float:
    import psutil
    t = psutil.Process(pid).cpu_times()
    return t.user + t.system


def _machine_s() -> dict[str, float]:
    """Busy and stolen CPU time of the whole machine so far [s] (all cores)."""
    import psutil
    t = psutil.cpu_times()
    return {'busy': sum(t) - t.idle - getattr(t, 'iowait', 0.0) - getattr(t, 'steal', 0.0),
            'steal': getattr(t, 'steal', 0.0)}


def _cpu_clocks(client: Any | None) -> Callable[[], dict[str, float]]:
    """``() -> {'command': s, 'workers': s}``: CPU time so far of this process (with a
    LocalCluster: the client, the scheduler and the nannies) and of the workers."""
    pids = [] if client is None else list(client.run(os.getpid).values())

    def clocks() -> dict[str, float]:
        return {'command': _cpu_s(os.getpid()), 'workers': sum(_cpu_s(p) for p in pids)}
    return clocks


def throughput(client: Any | None, runs: int, batch: int) -> dict[str, Any]:
    """runs/s and steps/s of ``runs`` 1 s ISO C runs (proposed, 1 kHz) in tasks of
    ``batch``; the CPU time per run [ms] of the command and of the workers; the cores
    that other processes kept busy, and that the hypervisor stole, meanwhile (mean over
    the wall time); the load average at the end."""
    spec = _spec(runs)
    tasks = make_tasks(spec.runs, batch, 'native')
    clocks = _cpu_clocks(client)
    before, machine = clocks(), _machine_s()
    outcome = execute(tasks, client)
    after, machine_after = clocks(), _machine_s()
    ours = sum(after.values()) - sum(before.values())
    wall = outcome.wall_s
    steps = sum(r.config.duration * r.config.rate_hz for r in spec.runs)
    return {'batch': batch, 'tasks': len(tasks), 'wall_s': wall,
            'runs_per_s': runs / wall, 'steps_per_s': steps / wall,
            'cpu_ms_per_run': {k: 1e3 * (after[k] - before[k]) / runs for k in after},
            'other_cores': max(0.0, machine_after['busy'] - machine['busy'] - ours) / wall,
            'stolen_cores': (machine_after['steal'] - machine['steal']) / wall,
            'load': load()}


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
    out: dict[str, Any] = {'trials': trials, 'ask_and_tell_trials_per_s': ask_tell,
                           'load': load()}
    try:
        from optuna_integration import DaskStorage
    except ImportError:
        out['dask_storage_trials_per_s'] = None
        return out
    import optuna

    def quiet() -> None:
        # the workers would log every trial, and warn that DaskStorage is experimental
        optuna.logging.set_verbosity(optuna.logging.WARNING)
        warnings.simplefilter('ignore', optuna.exceptions.ExperimentalWarning)
    client.run(quiet)
    quiet()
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


def _on_cluster(workers: int, runs: int, batches: Sequence[int],
                trials: int) -> dict[str, Any]:
    """One pass over the batch sizes on a fresh LocalCluster of ``workers``."""
    from distributed import Client

    from mre_control.studies.cluster import local_cluster
    with local_cluster(workers) as cluster, Client(cluster) as client:
        throughput(client, min(runs, 32), 8)              # warm the workers up
        out = {'task_overhead_s': task_overhead(client),
               'batches': [throughput(client, runs, b) for b in batches]}
        if trials:
            out['tune'] = tune_methods(client, workers, trials)
        return out


def summary(samples: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The repeats of one configuration and batch: median, min and max runs/s, the
    median CPU per run of each process and of other processes' cores, and every
    sample's rate with its load."""
    rates = [s['runs_per_s'] for s in samples]
    cpu = {k: statistics.median(s['cpu_ms_per_run'][k] for s in samples)
           for k in samples[0]['cpu_ms_per_run']}
    return {'batch': samples[0]['batch'], 'tasks': samples[0]['tasks'],
            'runs_per_s': statistics.median(rates), 'runs_per_s_min': min(rates),
            'runs_per_s_max': max(rates),
            'steps_per_s': statistics.median(s['steps_per_s'] for s in samples),
            'cpu_ms_per_run': cpu,
            'other_cores': statistics.median(s['other_cores'] for s in samples),
            'samples': [{k: s[k] for k in ('runs_per_s', 'load', 'other_cores', 'stolen_cores')}
                        for s in samples]}


def run(runs: int, batches: Sequence[int], trials: int, repeats: int = 3) -> dict[str, Any]:
    """Every figure of the module doc, as a JSON-ready dict."""
    from mre_control.bench.main import machine_info
    from mre_control.studies.output import versions
    result: dict[str, Any] = {'machine': machine_info(), 'versions': versions(),
                              'runs': runs, 'scenario': 'iso_C, 1 s at 1 kHz, proposed',
                              'repeats': repeats, 'load_at_start': load()}
    samples: dict[Any, list[list[dict[str, Any]]]] = {IN_PROCESS: [], 1: [], 2: []}
    overhead: dict[int, list[float]] = {1: [], 2: []}
    throughput(None, min(runs, 32), 8)                    # import and warm up here too
    for rep in range(repeats):
        order = (IN_PROCESS, 1, 2) if rep % 2 == 0 else (2, 1, IN_PROCESS)
        for where in order:
            if where == IN_PROCESS:
                samples[where].append([throughput(None, runs, b) for b in batches])
                continue
            last = rep == repeats - 1 and where == 2
            one = _on_cluster(where, runs, batches, trials if last else 0)
            samples[where].append(one['batches'])
            overhead[where].append(one['task_overhead_s'])
            if 'tune' in one:
                result['tune'] = one['tune']
    per = {where: [summary([rep[i] for rep in reps]) for i in range(len(batches))]
           for where, reps in samples.items()}
    result[IN_PROCESS] = {'batches': per[IN_PROCESS]}
    result['workers'] = {n: {'task_overhead_s': statistics.median(overhead[n]),
                             'batches': per[n]} for n in (1, 2)}
    best = {n: max(b['runs_per_s'] for b in per[n]) for n in (IN_PROCESS, 1, 2)}
    result['scaling_efficiency_1_to_2'] = best[2] / (2 * best[1])
    result['one_worker_of_in_process'] = best[1] / best[IN_PROCESS]
    top = max(per[2], key=lambda b: b['runs_per_s'])
    cpu = sum(top['cpu_ms_per_run'].values())
    cores = os.cpu_count() or 1
    free = max(cores - top['other_cores'], 0.0)
    result['two_workers_cpu_bound'] = {
        'batch': top['batch'], 'cpu_ms_per_run': cpu, 'other_cores': top['other_cores'],
        'runs_per_s': 1e3 * cores / cpu if cpu > 0 else None,
        'runs_per_s_left_by_others': 1e3 * free / cpu if cpu > 0 else None}
    result['load_at_end'] = load()
    return result


def _rate(b: dict[str, Any]) -> str:
    return f'{b["runs_per_s"]:4.0f} ({b["runs_per_s_min"]:.0f}-{b["runs_per_s_max"]:.0f})'


def report(result: dict[str, Any]) -> str:
    """The figures as a text table."""
    m = result['machine']
    lines = [f'{m["cpu"]}, {m["cores"]} cores, Python {m["python"]}, {m["date"]}, load '
             f'average {result["load_at_start"]:.2f} at the start, '
             f'{result["load_at_end"]:.2f} at the end',
             f'{result["runs"]} runs of {result["scenario"]}; runs/s: median (min-max) of '
             f'{result["repeats"]} alternated repeats; CPU ms per run: command '
             '(client, scheduler, nannies) + workers',
             'batch  in process       1 worker         2 workers        CPU here  CPU 1w      '
             '  CPU 2w        other processes [cores] here/1w/2w']
    rows = zip(result[IN_PROCESS]['batches'], *(result['workers'][n]['batches']
                                                for n in (1, 2)))
    for here, one, two in rows:
        cpu = ['{command:.2f}+{workers:.2f}'.format(**b['cpu_ms_per_run']) for b in (one, two)]
        others = '/'.join(f'{b["other_cores"]:.2f}' for b in (here, one, two))
        lines.append(f'{here["batch"]:5d}  {_rate(here):15s}  {_rate(one):15s}  '
                     f'{_rate(two):15s}  {here["cpu_ms_per_run"]["command"]:8.2f}  '
                     f'{cpu[0]:12s}  {cpu[1]:12s}  {others}')
    w = result['workers']
    bound = result['two_workers_cpu_bound']
    lines += [f'empty task round trip: {1e3 * w[1]["task_overhead_s"]:.2f} ms (1 worker), '
              f'{1e3 * w[2]["task_overhead_s"]:.2f} ms (2 workers)',
              f'1 worker / in process (best batch each): '
              f'{100 * result["one_worker_of_in_process"]:.0f} %',
              f'scaling efficiency 1 -> 2 workers (best batch each): '
              f'{100 * result["scaling_efficiency_1_to_2"]:.0f} %',
              f'2 workers, batch {bound["batch"]}: {bound["cpu_ms_per_run"]:.2f} ms CPU per '
              f'run in all processes; {m["cores"]} cores allow at most '
              f'{bound["runs_per_s"] or 0:.0f} runs/s, the {m["cores"] - bound["other_cores"]:.2f}'
              f' that other processes left {bound["runs_per_s_left_by_others"] or 0:.0f} runs/s']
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
    p.add_argument('--repeats', type=int, default=3, help='alternated repeats')
    p.add_argument('--trials', type=int, default=24, help='tuning trials (0: skip)')
    p.add_argument('--out', default='out/bench_study.json', help='JSON output')
    args = p.parse_args(argv)
    result = run(args.runs, [int(b) for b in args.batches.split(',')], args.trials,
                 args.repeats)
    result['command'] = list(command or ['python', '-m', 'mre_control.studies.bench',
                                         *(sys.argv[1:] if argv is None else argv)])
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2, default=str) + '\n')
    print(report(result))
    return 0


if __name__ == '__main__':
    sys.exit(main())
