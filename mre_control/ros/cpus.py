"""Which CPUs the suite's processes run on (``mre run --cpus``, ``$MRE_CPUS``).

A plan names two CPU sets: the **loop**'s (the plant, controller and driver, or the
split layout's two processes) and the **side**'s (the observer, the recorder, the
bridge, ``mre run`` itself). Written ``LOOP/SIDE``, each a list such as ``1`` or
``0-2,5``; an empty side (``1`` or ``1/``) leaves the side's processes where they were.
``none`` pins nothing.

``auto`` (the default of ``mre run``) puts the loop on one CPU, the highest this process
may use, and the side on the others, where that was measured to pay on the 2-vCPU VM at
1 kHz, one process per node (docs/benchmarks.md, "Node suite"): p99 0.8-1.0 against
1.4-1.5 ms, missed or late periods 0.06-0.34 against 2.0-3.4 %. The loop is serial
(plant, controller, driver, plant), so one CPU costs it no parallelism, while its hops
stay on that CPU and the processes beside it stay off it. ``auto`` pins nothing:

* on fewer than two CPUs;
* above :data:`AUTO_MAX_RATE_HZ`: the loop's three processes take about 0.7 of a core at
  1 kHz here, and at 2 kHz pinned missed 70 % of the periods against 20-46 % unpinned;
* under real-time priority: SCHED_FIFO already wakes the loop at once, and pinned it
  was no better (missed or late 0.16-0.26 against 0.02-0.06 %);
* in the single-process layout: one process, measured no different.

Pure (no rclpy): the nodes apply a plan from ``$MRE_CPUS`` (``mre_control.ros.process``).
"""
from __future__ import annotations

from dataclasses import dataclass
import os
from typing import AbstractSet, Any, Callable, Iterable, Mapping

CPUS_ENV = 'MRE_CPUS'
"""The plan the suite's processes apply at start-up (``LOOP/SIDE`` or ``none``)."""
RT_PRIORITY_ENV = 'MRE_RT_PRIORITY'
"""Environment variable: SCHED_FIFO priority (1-99) for the processes on the control
path (plant, controller, driver, the single-process suite). The suite's other processes
(observer, recorder, bridge, the run monitor) go under SCHED_FIFO at
``ros.process.SIDE_RT_PRIORITY`` (1), or nice ``ros.process.SIDE_NICE`` where that is
refused, so they beat ordinary load but never preempt the loop.
Unset: :data:`DEFAULT_RT_PRIORITY`. 0: normal scheduling for the loop, and SCHED_BATCH
for those (see ``ros.process.apply_rt_priority``, which applies it and refuses a
malformed value)."""
DEFAULT_RT_PRIORITY = 50
"""SCHED_FIFO priority of the loop's processes when ``$MRE_RT_PRIORITY`` is unset: as
ros2_control's controller_manager, real time where permitted (with one warning and
normal scheduling where not); ``MRE_RT_PRIORITY=0`` turns it off."""
AUTO, NONE = 'auto', 'none'
AUTO_MAX_RATE_HZ = 1000.0
"""``auto`` pins the loop up to this control rate [Hz] (above, one CPU is too few)."""


@dataclass(frozen=True)
class CpuPlan:
    """CPU sets for the loop's processes and the side's; an empty set: not pinned."""

    loop: frozenset[int]
    side: frozenset[int] = frozenset()

    def __post_init__(self) -> None:
        for name in ('loop', 'side'):
            cpus = getattr(self, name)
            if not isinstance(cpus, frozenset) or not all(
                    isinstance(c, int) and not isinstance(c, bool) and c >= 0 for c in cpus):
                raise ValueError(f'CpuPlan.{name}: a frozenset of CPU numbers >= 0, '
                                 f'got {cpus!r}')
        if not self.loop:
            raise ValueError('CpuPlan.loop: at least one CPU (no plan: none)')

    def cpus_for(self, control_path: bool) -> frozenset[int]:
        """The set a process on the loop (``control_path``) or beside it takes."""
        return self.loop if control_path else self.side

    def spec(self) -> str:
        """``LOOP/SIDE`` as :func:`parse_plan` reads it: ``1/0``, ``2-3/0-1``."""
        return f'{format_cpu_list(self.loop)}/{format_cpu_list(self.side)}'

    def describe(self) -> str:
        """For a log line: ``loop on CPU 1, the rest on 0``."""
        side = (f'the rest on {format_cpu_list(self.side)}' if self.side
                else 'the rest unpinned')
        return f'loop on CPU {format_cpu_list(self.loop)}, {side}'


def each_thread(call: Callable[[int], Any]) -> None:
    """``call(tid)`` for every thread of this process: on Linux, policy, nice value and
    affinity belong to a thread, and the threads already started (numpy's, at import;
    a DDS participant's) would keep what they had. A thread that ended meanwhile is
    skipped; where /proc is missing, only the calling thread (tid 0)."""
    try:
        tids = [int(t) for t in os.listdir('/proc/self/task')]
    except OSError:
        tids = [0]
    for tid in tids:
        try:
            call(tid)
        except ProcessLookupError:
            pass


def env_rt_priority(environ: Mapping[str, str]) -> int:
    """``$RT_PRIORITY_ENV`` as ``auto`` reads it: :data:`DEFAULT_RT_PRIORITY` if unset,
    0 if malformed (the nodes refuse a malformed one, with the reason)."""
    try:
        return int(environ.get(RT_PRIORITY_ENV, '').strip() or DEFAULT_RT_PRIORITY)
    except ValueError:
        return 0


def parse_cpu_list(text: str) -> frozenset[int]:
    """``0-2,5`` -> {0, 1, 2, 5}; empty -> the empty set. ValueError with the reason."""
    cpus: set[int] = set()
    for part in (p.strip() for p in text.split(',')):
        if not part:
            continue
        lo, sep, hi = part.partition('-')
        try:
            first, last = int(lo), int(hi if sep else lo)
        except ValueError:
            raise ValueError(f'{part!r} is not a CPU number or range (such as 1 or 0-3)'
                             ) from None
        if first < 0 or last < first:
            raise ValueError(f'{part!r} is not a CPU range (such as 0-3)')
        cpus.update(range(first, last + 1))
    return frozenset(cpus)


def format_cpu_list(cpus: Iterable[int]) -> str:
    """{0, 1, 2, 5} -> ``0-2,5`` (the inverse of :func:`parse_cpu_list`)."""
    out: list[str] = []
    run: list[int] = []
    for c in sorted(cpus):
        if run and c == run[-1] + 1:
            run.append(c)
            continue
        if run:
            out.append(_span(run))
        run = [c]
    if run:
        out.append(_span(run))
    return ','.join(out)


def _span(run: list[int]) -> str:
    return str(run[0]) if len(run) == 1 else f'{run[0]}-{run[-1]}'


def parse_plan(text: str) -> CpuPlan | None:
    """``LOOP[/SIDE]`` -> a plan; ``none`` or empty -> None. ``auto`` is not a plan
    (:func:`resolve_plan` turns it into one). ValueError with the reason."""
    text = text.strip()
    if text.lower() in ('', NONE):
        return None
    if text.lower() == AUTO:
        raise ValueError(f'{AUTO!r} needs the run\'s rate and layout: mre run resolves it; '
                         'give LOOP/SIDE (such as 1/0) or none')
    loop_text, _, side_text = text.partition('/')
    if '/' in side_text:
        raise ValueError(f'{text!r}: one / at most (LOOP/SIDE, such as 1/0)')
    loop = parse_cpu_list(loop_text)
    if not loop:
        raise ValueError(f'{text!r}: no loop CPU before the / (LOOP/SIDE, such as 1/0)')
    return CpuPlan(loop, parse_cpu_list(side_text))


def auto_plan(allowed: AbstractSet[int], rate_hz: float, layout: str,
              rt_priority: int = 0) -> CpuPlan | None:
    """``auto``: the loop on the highest of ``allowed``, the side on the others; None
    where pinning was not measured to pay (see the module doc)."""
    if (len(allowed) < 2 or not 0.0 < rate_hz <= AUTO_MAX_RATE_HZ or layout == 'single'
            or rt_priority > 0):
        return None
    loop = max(allowed)
    return CpuPlan(frozenset({loop}), frozenset(allowed) - {loop})


def resolve_plan(text: str, allowed: AbstractSet[int], rate_hz: float, layout: str,
                 rt_priority: int = 0) -> CpuPlan | None:
    """``auto``, ``none`` or ``LOOP[/SIDE]`` for a run; ValueError if a named CPU is not
    in ``allowed`` (the CPUs this process may run on)."""
    if text.strip().lower() == AUTO:
        return auto_plan(allowed, rate_hz, layout, rt_priority)
    plan = parse_plan(text)
    if plan is not None:
        missing = (plan.loop | plan.side) - frozenset(allowed)
        if missing:
            raise ValueError(f'CPU {format_cpu_list(missing)} is not available here '
                             f'(this process may use {format_cpu_list(allowed)})')
    return plan
