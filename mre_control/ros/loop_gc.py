"""The garbage collector of a process on the loop (plant, controller, driver): its
collections run between two samples, not where an allocation happens to trigger one.

Python collects generation 0 whenever allocations outnumber deallocations by 700, in
whatever callback that happens, and now and then the older generations with it: a
multi-millisecond stop inside a period, where the driver's 5 ms watchdog is watching.
With ``MRE_LOOP_GC=controlled`` (the default) the start-up objects are frozen
(:func:`~mre_control.ros.process.freeze_start_up_objects`), automatic collection is off,
and a timer collects generation 0 every :data:`YOUNG_PERIOD` s and every generation every
:data:`FULL_PERIOD` s, between samples (the control path's ``between_samples``: on the
native transport the hub's thread runs it once a period's messages are served). Memory
held by a reference cycle waits at most FULL_PERIOD to be freed.
``MRE_LOOP_GC=python`` leaves Python's automatic collection on (for comparisons).
Collections are counted and timed on the node's /diagnostics (``gc_collections``,
``gc_max_us``).
"""
from __future__ import annotations

import gc
import os
import time
from typing import Any, Mapping

LOOP_GC_ENV = 'MRE_LOOP_GC'
"""Environment variable: ``controlled`` (default) or ``python``."""
LOOP_GC_MODES = ('controlled', 'python')
YOUNG_PERIOD = 0.1
"""Seconds between the collections of generation 0 [s]."""
FULL_PERIOD = 60.0
"""Seconds between full collections [s] (of what was made since start-up)."""


def loop_gc_mode(environ: Mapping[str, str] = os.environ) -> str:
    """``$MRE_LOOP_GC``, ``controlled`` if unset; ValueError (one line) if invalid."""
    mode = environ.get(LOOP_GC_ENV, '').strip() or LOOP_GC_MODES[0]
    if mode not in LOOP_GC_MODES:
        raise ValueError(f'{LOOP_GC_ENV}={mode!r} is invalid: must be one of '
                         f'{", ".join(LOOP_GC_MODES)}')
    return mode


class LoopGc:
    """Collects between samples for ``node`` (see the module doc); its counts go into
    ``node.stats`` (a :class:`~mre_control.ros.loop_stats.LoopStats`) where it has one."""

    def __init__(self, node: Any, young_period: float = YOUNG_PERIOD,
                 full_period: float = FULL_PERIOD):
        self.node = node
        self.full_every = max(int(round(full_period / young_period)), 1)
        self.ticks = 0
        self.collections = 0
        self.max_ns = 0
        gc.disable()
        kwargs = {'between_samples': True} if getattr(node, 'path', None) is not None else {}
        self.timer = node.create_timer(young_period, self.collect, **kwargs)

    def collect(self) -> None:
        """One collection: generation 0, or every generation each ``full_every``-th."""
        self.ticks += 1
        generation = 2 if self.ticks % self.full_every == 0 else 0
        t0 = time.perf_counter_ns()
        gc.collect(generation)
        spent = time.perf_counter_ns() - t0
        self.collections += 1
        self.max_ns = max(self.max_ns, spent)
        totals = getattr(getattr(self.node, 'stats', None), 'totals', None)
        if isinstance(totals, dict):          # a LoopStats (not the recorder's stats())
            totals['gc_collections'] = self.collections
            totals['gc_max_us'] = self.max_ns // 1000

    def stop(self) -> None:
        """Automatic collection on again (the process is stopping)."""
        gc.enable()
