"""mre_control.ros.loop_gc: automatic collection off, young and full collections on the
node's timer, counted; the mode from MRE_LOOP_GC, a bad one refused."""
from __future__ import annotations

import gc

import pytest

from mre_control.ros.loop_gc import LoopGc, loop_gc_mode
from mre_control.ros.loop_stats import LoopStats


class _Node:
    def __init__(self):
        self.timers = []
        self.stats = LoopStats(1_000_000)

    def create_timer(self, period, callback, **kwargs):
        self.timers.append((period, callback, kwargs))
        return object()


def test_collections_run_on_the_timer_young_then_full():
    node = _Node()
    seen = []
    real = gc.collect
    try:
        gc.collect = lambda generation=2: seen.append(generation) or 0
        loop = LoopGc(node, young_period=0.1, full_period=0.5)
        assert not gc.isenabled()
        (period, callback, kwargs), = node.timers
        assert period == 0.1 and kwargs == {}           # (a node without a control path)
        for _ in range(10):
            callback()
    finally:
        gc.collect = real
        loop.stop()
    assert gc.isenabled()
    assert seen == [0, 0, 0, 0, 2] * 2
    assert node.stats.totals['gc_collections'] == 10 and node.stats.totals['gc_max_us'] >= 0


def test_the_mode_comes_from_the_environment():
    assert loop_gc_mode({}) == 'controlled'
    assert loop_gc_mode({'MRE_LOOP_GC': 'python'}) == 'python'
    with pytest.raises(ValueError, match="MRE_LOOP_GC='often' is invalid"):
        loop_gc_mode({'MRE_LOOP_GC': 'often'})
