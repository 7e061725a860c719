"""``mre bench``: benchmarks that print numbers (never pass/fail), with the machine.

Offline part: the single-run real-time factor and the batch closed-loop throughput,
each the median of several repeats with its spread (these machines are noisy).
"""
from __future__ import annotations

import json
import os
from pathlib import Path
import platform
import statistics
import time
from typing import Any, Callable

import numpy as np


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
    return {'cpu': model or platform.processor(), 'cores': os.cpu_count(),
            'python': platform.python_version(), 'numpy': np.__version__,
            'platform': platform.platform(), 'date': time.strftime('%Y-%m-%d %H:%M:%S')}


def repeat(fn: Callable[[], float], n: int) -> dict[str, float]:
    """Median, min and max of ``n`` runs of ``fn`` (which returns one figure)."""
    values = [fn() for _ in range(n)]
    return {'median': statistics.median(values), 'min': min(values), 'max': max(values),
            'n': n}


def bench_single_run(duration: float = 10.0, strategy: str = 'proposed') -> float:
    """Real-time factor of one scenario at 1 kHz on Python floats (one core)."""
    from mre_control.simulation import config_from_settings, simulate
    cfg = config_from_settings('bump', strategy, duration)
    t0 = time.perf_counter()
    simulate(cfg)
    return duration / (time.perf_counter() - t0)


def bench_batch(runs: int = 2000, duration: float = 1.0, workers: int = 1) -> float:
    """Closed-loop steps per second of ``runs`` bump runs vectorised (metrics only)."""
    from mre_control.simulation import config_from_settings, simulate_batch
    from mre_sim.roads import Bump
    cfg = config_from_settings('bump', 'proposed', duration, settings=['road.start=0.05'])
    roads = [Bump(height=0.002 + 0.006 * i / runs, start=0.05) for i in range(runs)]
    t0 = time.perf_counter()
    simulate_batch(cfg, roads, workers=workers, keep_columns=False)
    return runs * cfg.steps / (time.perf_counter() - t0)


def offline(repeats: int = 5) -> dict[str, Any]:
    """All offline figures."""
    cores = os.cpu_count() or 1
    return {
        'single_run_rt_factor': {s: repeat(lambda s=s: bench_single_run(10.0, s), repeats)
                                 for s in ('proposed', 'passive')},
        'batch_steps_per_s': {f'{w}_process': repeat(lambda w=w: bench_batch(workers=w),
                                                     max(repeats // 2, 2))
                              for w in sorted({1, min(2, cores)})},
    }


def _fmt(stat: dict[str, float], unit: str) -> str:
    return (f'{stat["median"]:.4g} {unit} (min {stat["min"]:.4g}, max {stat["max"]:.4g}, '
            f'n={stat["n"]})')


def run_bench(out: Path, repeats: int = 5) -> dict[str, Any]:
    """Run the benchmarks, print a table and write ``out`` (JSON)."""
    result = {'machine': machine_info(), 'offline': offline(repeats)}
    print(f'machine: {result["machine"]["cpu"]} x{result["machine"]["cores"]}, '
          f'python {result["machine"]["python"]}, numpy {result["machine"]["numpy"]}')
    for strategy, stat in result['offline']['single_run_rt_factor'].items():
        print(f'offline single run, 10 s bump at 1 kHz, {strategy:9s}: '
              f'{_fmt(stat, "x real time")}')
    for workers, stat in result['offline']['batch_steps_per_s'].items():
        print(f'offline batch, 2000 runs x 1000 steps, {workers}: '
              f'{_fmt(stat, "steps/s")}')
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + '\n')
    print(f'written {out}')
    return result
