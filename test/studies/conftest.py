"""Fixtures of the study tests: one 2-worker LocalCluster shared by the tests of this
directory that ask for it, and a bit-exact row comparison."""
from __future__ import annotations

from pathlib import Path
import struct
from typing import Any, Mapping, Sequence

import pytest

HERE = Path(__file__).resolve().parent
_CLUSTER: dict[str, Any] = {}
"""The shared LocalCluster and its Client, from the first test that asks for them to the
last test of this directory."""

@pytest.fixture
def client() -> Any:
    """A Dask client of the commands' LocalCluster (cluster.local_cluster) of 2 workers:
    one for every test here (starting the workers costs seconds), closed after the last
    test of this directory, so that no idle worker outlives the study tests."""
    if not _CLUSTER:
        from distributed import Client

        from mre_control.studies.cluster import local_cluster
        cluster = local_cluster(2)
        _CLUSTER.update(cluster=cluster, client=Client(cluster))
    return _CLUSTER['client']


def pytest_runtest_teardown(item: pytest.Item, nextitem: pytest.Item | None) -> None:
    if _CLUSTER and (nextitem is None or not nextitem.path.is_relative_to(HERE)):
        _CLUSTER.pop('client').close()
        _CLUSTER.pop('cluster').close()


def _bits(value: Any) -> Any:
    return struct.pack('<d', value) if isinstance(value, float) else value


@pytest.fixture
def same_bits():
    """``same_bits(rows_a, rows_b)``: equal row for row, floats compared bit for bit
    (NaN equals NaN, -0.0 differs from 0.0)."""
    def check(a: Sequence[Mapping[str, Any]], b: Sequence[Mapping[str, Any]]) -> None:
        assert len(a) == len(b)
        for ra, rb in zip(a, b):
            assert list(ra) == list(rb)
            assert {k: _bits(v) for k, v in ra.items()} == {k: _bits(v) for k, v in rb.items()}
    return check
