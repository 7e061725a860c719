"""The Dask cluster of a command: a given scheduler, or a LocalCluster the command
starts and closes."""
from __future__ import annotations

import contextlib
import os
from typing import Any, Iterator

CONNECT_TIMEOUT_S = 3.0
"""How long to try to reach a ``--scheduler`` before refusing it [s]."""

CLUSTER_CONFIG = {
    'distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_': None,
    'distributed.worker.profile.enabled': False,
    'distributed.admin.tick.interval': '1s',
}
"""Dask settings of the LocalCluster (docs/studies.md, Throughput): only what costs the
runs time and buys nothing here.

Dask's nanny starts a worker with ``MALLOC_TRIM_THRESHOLD_=65536``; setting it turns off
glibc's sliding mmap threshold, so every array over 128 KiB (a run's columns, the metric
temporaries) is mapped and unmapped anew: over 100 page faults per 1 s run. None leaves
glibc's defaults. The statistical profiler samples a worker's stacks every 10 ms for a
dashboard the commands do not start (2 % of a core per idle worker). Every server checks
every 20 ms that its event loop is not blocked, to log a warning the commands silence;
once a second halves the idle cost of the cluster (from 12 % to 5 % of a core with 2
workers)."""


class ClusterError(RuntimeError):
    """The scheduler cannot be reached or the local cluster cannot start."""


def local_cluster(workers: int) -> Any:
    """A started ``LocalCluster`` of ``workers`` single-thread worker processes with
    :data:`CLUSTER_CONFIG`, no dashboard, quiet logs."""
    import dask
    from distributed import LocalCluster
    # the scheduler and the nannies read these when they are made, inside the constructor
    with dask.config.set(CLUSTER_CONFIG):
        return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                            dashboard_address=None, silence_logs=40)


@contextlib.contextmanager
def dask_client(scheduler: str | None, workers: int | None) -> Iterator[tuple[Any, dict]]:
    """``(client, where)``: a Client of ``scheduler`` (``tcp://HOST:PORT``) or of a new
    :func:`local_cluster` of ``workers`` (default ``os.cpu_count()``), closed on exit
    with its worker processes. ``where`` describes it for study.json."""
    import dask
    from distributed import Client
    if scheduler is not None:
        try:
            with dask.config.set({'distributed.comm.timeouts.connect':
                                  f'{CONNECT_TIMEOUT_S}s'}):
                client = Client(scheduler, timeout=f'{CONNECT_TIMEOUT_S}s')
        except (OSError, TimeoutError, ValueError) as exc:
            raise ClusterError(f'cannot reach {scheduler} within {CONNECT_TIMEOUT_S:g} s '
                               f'({type(exc).__name__}: {str(exc).splitlines()[0]})') \
                from None
        try:
            n = len(client.scheduler_info().get('workers', {}))
            yield client, {'scheduler': scheduler, 'cluster': 'external', 'workers': n}
        finally:
            client.close()
        return
    n = workers or os.cpu_count() or 1
    cluster = local_cluster(n)
    client = Client(cluster)
    try:
        yield client, {'scheduler': cluster.scheduler_address, 'cluster': 'LocalCluster',
                       'workers': n}
    finally:
        client.close()
        cluster.close()


def worker_count(client: Any) -> int:
    """Workers the scheduler knows now (at least 1)."""
    return max(1, len(client.scheduler_info().get('workers', {})))
