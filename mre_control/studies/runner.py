"""Runs of a study cut into tasks, and the tasks run in this process or on Dask.

A task holds up to ``batch`` runs; its runs that share a configuration go through one
``simulate_batch`` call. Each run depends only on its own configuration and road (seed
included), never on the task it landed in or the worker that ran it, so the rows are
the same to the bit for any batch size and number of workers (test/studies).
"""
from __future__ import annotations

import contextlib
from dataclasses import dataclass
import itertools
import math
import time
from typing import Any, Callable, Iterable, Iterator, Sequence

import numpy as np

from mre_control.studies import engine as E
from mre_control.studies.metrics import STATE, UNITS, extra_metrics
from mre_control.studies.spec import Run, RunConfig

TASK_STEPS = 128_000
"""Closed-loop steps a task holds by default (128 runs of 1 s at 1 kHz, 13 of 10 s).
On the 2-core VM a task of one run cost about 10 ms of CPU in the client, the scheduler
and the worker beyond the run, a run about 3 ms per 1000 steps (docs/studies.md,
Throughput), so a task this long keeps that near 3 %; :func:`batch_size` lowers it so
every worker gets several tasks."""
TASKS_PER_WORKER = 4
"""At least this many tasks per worker where the runs allow (load balance at the end)."""
SUB_BATCH = 16
"""Runs whose columns a worker holds at once (memory: 16 x 10 s at 1 kHz is 33 MB)."""


@dataclass(frozen=True)
class Task:
    """Runs for one worker call: (run index, configuration) pairs and the engine."""

    runs: tuple[tuple[int, RunConfig], ...]
    engine: str


def batch_size(runs: int, workers: int, batch: int | None,
               steps_per_run: float = 1000.0) -> int:
    """The batch size used: ``batch`` if given, else the runs of :data:`TASK_STEPS`
    steps (``steps_per_run``: their mean), lowered to give each worker
    :data:`TASKS_PER_WORKER` tasks."""
    if batch is not None:
        return batch
    per = math.ceil(runs / max(workers * TASKS_PER_WORKER, 1))
    return max(1, min(round(TASK_STEPS / max(steps_per_run, 1.0)), per))


def make_tasks(runs: Sequence[Run], batch: int, engine: str) -> list[Task]:
    """Tasks of at most ``batch`` runs, runs of one configuration next to each other."""
    ordered = sorted(runs, key=lambda r: (repr(r.config.group), r.index))
    return [Task(tuple((r.index, r.config) for r in ordered[i:i + batch]), engine)
            for i in range(0, len(ordered), batch)]


def failed_row(index: int, error: str) -> dict[str, Any]:
    """A row for a run that did not finish: NaN metrics, the error text."""
    return {'index': index, 'status': 'failed', 'error': error,
            **{k: math.nan for k in UNITS}}


def _rows(cfg: E.SimulationConfig, indices: Sequence[int], roads: list,
          engine: str) -> list[dict[str, Any]]:
    out = []
    for result, index in zip(E.simulate_batch(cfg, roads, keep_columns=True,
                                              engine=engine), indices):
        metrics = {**result.metrics, **extra_metrics(result.columns, cfg.controller)}
        bad = int(metrics['nonfinite_samples'])
        error = ''
        if bad:
            finite = np.all([np.isfinite(result.columns[k]) for k in STATE], axis=0)
            first = float(result.columns['t'][np.argmin(finite)])
            error = f'diverged: non-finite plant state in {bad} samples from t={first:.4g} s'
        out.append({'index': index, 'status': 'failed' if bad else 'ok', 'error': error,
                    **{k: float(metrics[k]) for k in UNITS}})
    return out


def run_task(task: Task) -> list[dict[str, Any]]:
    """Run a task's runs; a run that raises, or whose plant state goes non-finite, is a
    failed row (the others are unaffected). Executed on the workers."""
    with np.errstate(all='ignore'):  # a diverging run is reported in its row
        return _run_groups(task)


def _run_groups(task: Task) -> list[dict[str, Any]]:
    rows: list[dict[str, Any]] = []
    for _, group in itertools.groupby(task.runs, key=lambda ir: ir[1].group):
        members = list(group)
        try:
            cfg = members[0][1].config()
        except Exception as exc:  # noqa: BLE001 -- one bad configuration fails its runs only
            rows += [failed_row(i, f'{type(exc).__name__}: {exc}') for i, _ in members]
            continue
        for start in range(0, len(members), SUB_BATCH):
            part = members[start:start + SUB_BATCH]
            try:
                rows += _rows(cfg, [i for i, _ in part], [rc.make_road() for _, rc in part],
                              task.engine)
            except Exception:  # noqa: BLE001 -- find which run of the batch failed
                for i, rc in part:
                    try:
                        rows += _rows(cfg, [i], [rc.make_road()], task.engine)
                    except Exception as exc:  # noqa: BLE001
                        rows.append(failed_row(i, f'{type(exc).__name__}: {exc}'))
    return rows


@dataclass
class Outcome:
    """What :func:`execute` returns: rows by run index, whether it was interrupted,
    and its wall time [s]."""

    rows: dict[int, dict[str, Any]]
    interrupted: bool
    wall_s: float


def completed(tasks: Sequence[Task], client: Any | None
              ) -> Iterator[tuple[int, list[dict[str, Any]]]]:
    """``(position in tasks, rows)`` of each task as it finishes: here in order, or on a
    Dask ``client`` in the order they finish (a task whose worker was lost gives failed
    rows). Stopping the iteration (Ctrl-C included) cancels the unfinished tasks."""
    if client is None:
        for i, task in enumerate(tasks):
            yield i, run_task(task)
        return
    from distributed import as_completed
    # one map: the scheduler takes the tasks in one message, not one message per task
    futures = client.map(run_task, list(tasks), pure=False)
    position = {f.key: i for i, f in enumerate(futures)}
    try:
        for fut in as_completed(futures):
            i = position[fut.key]
            try:
                result = fut.result()
            except Exception as exc:  # noqa: BLE001 -- a lost worker fails its task
                result = [failed_row(j, f'task failed: {type(exc).__name__}: {exc}')
                          for j, _ in tasks[i].runs]
            yield i, result
    finally:
        unfinished = [f for f in futures if not f.done()]
        if unfinished:
            client.cancel(unfinished)


def execute(tasks: Sequence[Task], client: Any | None,
            progress: Callable[[int, int], None] | None = None,
            total: int | None = None) -> Outcome:
    """Run ``tasks`` on a Dask ``client`` (or here if None); Ctrl-C stops it and keeps
    the rows finished so far."""
    total = sum(len(t.runs) for t in tasks) if total is None else total
    rows: dict[int, dict[str, Any]] = {}
    start = time.perf_counter()
    interrupted = False
    try:
        with contextlib.closing(completed(tasks, client)) as results:
            for _, result in results:
                for row in result:
                    rows[row['index']] = row
                if progress is not None:
                    progress(len(rows), total)
    except KeyboardInterrupt:
        interrupted = True
    return Outcome(rows, interrupted, time.perf_counter() - start)


def full_rows(runs: Iterable[Run], outcome: Outcome, engine: str) -> list[dict[str, Any]]:
    """Rows of the finished runs in run order, with their description (swept values,
    scenario, strategy, seed, engine) ahead of the metrics."""
    out = []
    for run in runs:
        row = outcome.rows.get(run.index)
        if row is None:
            continue
        out.append({'index': run.index, 'sample': run.sample,
                    'scenario': run.config.scenario, 'strategy': run.config.strategy,
                    **{k: v for k, v in run.values if k not in ('scenario', 'strategy')},
                    'engine': engine, 'seed': run.seed, 'status': row['status'],
                    'error': row['error'], **{k: row[k] for k in UNITS}})
    return out
