"""Fixtures of the study tests: one 2-worker LocalCluster shared by the module that
asks for it, and a bit-exact row comparison."""
from __future__ import annotations

import struct
from typing import Any, Iterator, Mapping, Sequence

import pytest


@pytest.fixture(scope='module')
def client() -> Iterator[Any]:
    """A Dask client of the commands' LocalCluster (cluster.local_cluster) of 2 workers."""
    from distributed import Client

    from mre_control.studies.cluster import local_cluster
    cluster = local_cluster(2)
    c = Client(cluster)
    yield c
    c.close()
    cluster.close()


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
