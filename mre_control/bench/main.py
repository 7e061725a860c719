"""``mre bench``: benchmarks that print numbers (never pass/fail), with the machine.

Offline part: the single-run real-time factor and the batch closed-loop throughput,
each the median of several repeats with its spread (these machines are noisy).
Suite part (``--suite``) and soak (``--soak``): :mod:`mre_control.bench.suite`; floor
(``--floor``): :mod:`mre_control.bench.floor`; replay timing (``--replay``):
:mod:`mre_control.bench.replay`. ``mre bench`` with none of these flags runs all but the
soak.
"""
from __future__ import annotations

import json
import os
from pathlib import Path
import platform
import statistics
import sys
import time
from typing import Any, Callable, Sequence

import numpy as np

QUICK = {'repeats': 1, 'suite_duration': 2.0, 'rates': (1000.0,), 'jitter_duration': 1.0}
"""``--quick``: a smoke configuration (one repeat, 2 s runs, 1000 Hz only)."""
DEFAULTS = {'repeats': 5, 'suite_duration': 5.0, 'rates': (500.0, 1000.0, 2000.0),
            'jitter_duration': 5.0}


def measure_jitter(duration: float) -> dict[str, Any]:
    """The machine's wake-up jitter at 1 ms (:mod:`mre_control.bench.jitter`), printed."""
    from mre_control.bench import jitter as bj
    rows = bj.machine_jitter(duration, 1e-3)
    print(bj.format_jitter(rows, duration, 1e-3))
    return {'duration_s': duration, 'period_s': 1e-3, 'cpus': rows}


def machine_info() -> dict[str, Any]:
    """What the numbers were measured on."""
    model = ''
    try:
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                model = line.split(':', 1)[1].strip()
                break
    except OSError:
        pass
    versions = {}
    from importlib import metadata
    for key, dist in (('rclpy', 'ros-jazzy-rclpy'), ('psutil', 'psutil')):
        try:
            versions[key] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            versions[key] = None
    return {'cpu': model or platform.processor(), 'cores': os.cpu_count(),
            'python': platform.python_version(), 'numpy': np.__version__, **versions,
            'rmw': os.environ.get('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp (default)'),
            'platform': platform.platform(), 'date': time.strftime('%Y-%m-%d %H:%M:%S')}


def repeat(fn: Callable[[], float], n: int) -> dict[str, float]:
    """Median, min and max of ``n`` runs of ``fn`` (which returns one figure)."""
    values = [fn() for _ in range(n)]
    return {'median': statistics.median(values), 'min': min(values), 'max': max(values),
            'n': n}


SINGLE_RUNS = (('bump', 'proposed'), ('bump', 'passive'), ('random', 'proposed'))
"""(scenario, strategy) of the offline single-run rows."""


def bench_single_run(duration: float = 10.0, strategy: str = 'proposed',
                     engine: str = 'python', scenario: str = 'bump') -> float:
    """Real-time factor of one run at 1 kHz (one core), road and metrics included;
    ``engine`` as :func:`mre_sim.simulation.simulate`'s."""
    from mre_sim.simulation import config_from_settings, simulate
    cfg = config_from_settings(scenario, strategy, duration)
    t0 = time.perf_counter()
    simulate(cfg, engine=engine)
    return duration / (time.perf_counter() - t0)


def bench_batch(runs: int = 2000, duration: float = 1.0, workers: int = 1,
                engine: str = 'python') -> float:
    """Closed-loop steps per second of ``runs`` bump runs (metrics only): vectorised over
    runs in ``workers`` processes (python), or one C loop per run on ``workers`` threads
    (native)."""
    from mre_sim.roads import Bump
    from mre_sim.simulation import config_from_settings, simulate_batch
    cfg = config_from_settings('bump', 'proposed', duration, settings=['road.start=0.05'])
    roads = [Bump(height=0.002 + 0.006 * i / runs, start=0.05) for i in range(runs)]
    t0 = time.perf_counter()
    simulate_batch(cfg, roads, workers=workers, keep_columns=False, engine=engine)
    return runs * cfg.steps / (time.perf_counter() - t0)


def offline(repeats: int = 5) -> dict[str, Any]:
    """All offline figures."""
    from mre_sim.simulation import native_available
    cores = os.cpu_count() or 1
    engines = ('native', 'python') if native_available() else ('python',)
    return {
        'single_run_rt_factor': {
            e: {f'{sc}/{st}': repeat(lambda sc=sc, st=st, e=e: bench_single_run(10.0, st, e, sc),
                                     repeats)
                for sc, st in SINGLE_RUNS} for e in engines},
        'batch_steps_per_s': {
            e: {f'{w}_{"thread" if e == "native" else "process"}':
                repeat(lambda w=w, e=e: bench_batch(workers=w, engine=e), max(repeats // 2, 2))
                for w in sorted({1, min(2, cores)})} for e in engines},
    }


def _fmt(stat: dict[str, float], unit: str) -> str:
    return (f'{stat["median"]:.4g} {unit} (min {stat["min"]:.4g}, max {stat["max"]:.4g}, '
            f'n={stat["n"]})')


def print_offline(result: dict[str, Any]) -> None:
    """The offline figures, one line each."""
    for engine, per_run in result['single_run_rt_factor'].items():
        for run, stat in per_run.items():
            print(f'offline single run, 10 s at 1 kHz, {engine:6s} {run:15s}: '
                  f'{_fmt(stat, "x real time")}')
    for engine, per_workers in result['batch_steps_per_s'].items():
        for workers, stat in per_workers.items():
            print(f'offline batch, 2000 runs x 1000 steps, {engine:6s} {workers}: '
                  f'{_fmt(stat, "steps/s")}')


def _header(machine: dict[str, Any]) -> str:
    return (f'machine: {machine["cpu"]} x{machine["cores"]}, python {machine["python"]}, '
            f'numpy {machine["numpy"]}, rclpy {machine.get("rclpy")}, load average '
            f'{" ".join(f"{x:.2f}" for x in os.getloadavg())}')


def _write(out: Path, result: dict[str, Any]) -> None:
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2, default=str) + '\n')
    print(f'written {out}')


def run_bench(out: Path, repeats: int | None = 5, *, offline_part: bool = True,
              suite_part: bool = False, floor_part: bool = False, quick: bool = False,
              suite_duration: float | None = None, rates: Sequence[float] | None = None,
              executors: Sequence[str] | None = None, runs_dir: Path | None = None,
              transports: Sequence[str] | None = None, replay_part: bool = False,
              command: Sequence[str] | None = None,
              sensors: Sequence[str] = ()) -> dict[str, Any]:
    """Run the benchmarks, print a table and write ``out`` (JSON).

    ``quick`` fills what is not given from :data:`QUICK` instead of :data:`DEFAULTS`.
    """
    preset = QUICK if quick else DEFAULTS
    reps = int(repeats if repeats is not None else preset['repeats'])
    result: dict[str, Any] = {
        'machine': machine_info(), 'command': list(command if command is not None
                                                    else sys.argv),
        'date': time.strftime('%Y-%m-%d %H:%M:%S %z'), 'quick': quick,
        'loadavg_start': os.getloadavg()}
    print(_header(result['machine']))
    if offline_part:
        result['offline'] = offline(reps)
        print_offline(result['offline'])
    duration = float(suite_duration or preset['suite_duration'])
    if floor_part or suite_part:     # what every loop on this machine inherits
        result['machine_jitter'] = measure_jitter(float(preset['jitter_duration']))
    if floor_part:
        from mre_control.bench import floor as bf
        rates_f = rates or (1000.0,)
        print(f'floor: {len(rates_f)} rate(s) x {"/".join(bf.default_layouts())} x {reps} '
              f'repeats, {duration:g} s each')
        result['floor'] = bf.run_floor(rates_f, reps, duration)
        print(bf.format_floor(result['floor']))
    if suite_part:
        from mre_control.bench import suite as bs
        configs = bs.matrix(rates or preset['rates'], executors or bs.EXECUTORS,
                            bs.comparison_transports() if transports is None
                            else transports, sensors)
        print(f'suite: {len(configs)} configurations x {reps} repeats, {duration:g} s each, '
              'round robin')
        suite = bs.run_suite(configs, reps, duration, runs_dir)
        result['suite'] = suite
        print(bs.format_suite(suite['summary'], suite['goals'], suite.get('goals_also')))
    if replay_part:
        from mre_control.bench import replay as br
        print(f'replay: {len(br.TOPIC_SETS)} topic sets x rates '
              f'{"/".join(f"{r:g}" for r in br.RATES)} x {reps} repeats')
        result['replay'] = br.run_replay(reps)
        print(br.format_replay(result['replay']))
    result['loadavg_end'] = os.getloadavg()
    _write(out, result)
    return result


def run_soak_bench(out: Path, seconds: float = 600.0, interval: float = 5.0,
                   runs_dir: Path | None = None,
                   command: Sequence[str] | None = None, record: bool = True
                   ) -> dict[str, Any]:
    """``mre bench --soak``: one long real-time run (recording, or not); print the
    summary, write JSON."""
    from mre_control.bench import suite as bs
    machine = machine_info()
    print(_header(machine))
    jitter = measure_jitter(float(DEFAULTS['jitter_duration']))
    print(f'soak: starting {seconds:g} s at 1000 Hz '
          f'{"with" if record else "without"} recording (one line a minute)')
    soak = bs.run_soak(seconds, interval, runs_dir=runs_dir, record=record)
    result = {'machine': machine, 'command': list(command if command is not None
                                                  else sys.argv),
              'date': time.strftime('%Y-%m-%d %H:%M:%S %z'), 'machine_jitter': jitter,
              **soak}
    print(bs.format_soak(soak))
    _write(out, result)
    return result
