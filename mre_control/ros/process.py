"""The process runtime of the suite's executables: the executor, scheduling priority,
CPU affinity and the ``main()`` runner.

Nothing here does control math; the nodes call :mod:`mre_control.core` for that.

Measured with ``mre run --duration 3 --no-record`` at 1 kHz on the 2-core
project machine (shared with other jobs: load average 0.5-2.5 during the runs), end to
end = sensor sample stamp -> current applied in the plant:


* executor: ``rclpy.experimental.EventsExecutor`` (p50 2.5-3.5 ms, p99 11-15 ms with 4
  processes) over SingleThreadedExecutor (``MRE_EXECUTOR=single``: p50 9-13 ms,
  p99 29-34 ms, a third of the samples missed); in one process (``--single-process``)
  p50 0.76-0.95 ms, p99 3.1-5.6 ms.
* lockstep through 4 processes: round trip p50 1.2-1.5 ms, p99 2.6-2.8 ms.
"""
from __future__ import annotations

import errno
import os
import sys
import threading
import time
from typing import Any, Callable, Mapping, Sequence

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node

from mre_control.core.errors import ParameterError
from mre_control.ros.cpus import (
    CPUS_ENV,
    DEFAULT_RT_PRIORITY,
    RT_PRIORITY_ENV,
    each_thread,
    format_cpu_list,
    parse_plan,
)
from mre_control.ros.loop_gc import LoopGc, loop_gc_mode

EXECUTORS = ('events', 'single')
EXIT_GRACE = 5.0
"""Seconds a stopping node may spend cleaning up before it exits regardless."""


def make_executor(context=None, kind: str | None = None):
    """The suite's executor: ``rclpy.experimental.EventsExecutor`` by default (measured
    about a third of the CPU of SingleThreadedExecutor at 1 kHz, see docs); the
    environment variable ``MRE_EXECUTOR=single`` selects SingleThreadedExecutor for
    comparisons."""
    kind = kind or os.environ.get('MRE_EXECUTOR', 'events')
    if kind not in EXECUTORS:
        raise ValueError(f'MRE_EXECUTOR={kind!r} is invalid: must be one of {EXECUTORS}')
    if kind == 'single':
        return SingleThreadedExecutor(context=context)
    from rclpy.experimental import EventsExecutor
    return EventsExecutor(context=context)


def spin_nodes(executor, nodes: Sequence[Node], context=None,
               should_stop: Callable[[], bool] | None = None,
               timeout_sec: float = 0.1) -> None:
    """Drive ``executor`` with ``spin_once`` until the context shuts down, a node sets
    ``finished`` or ``should_stop()`` is true.

    ``executor.spin()`` of the EventsExecutor in this build never returned to Python
    (timers stalled, SIGINT/SIGTERM were ignored), so the loop hands control back at
    least every ``timeout_sec``.
    """
    ok = (lambda: context.ok()) if context is not None else rclpy.ok
    while ok():
        if any(getattr(n, 'finished', False) for n in nodes):
            return
        if should_stop is not None and should_stop():
            return
        executor.spin_once(timeout_sec=timeout_sec)


def _stopping(wait: float = 1.0, signalled: threading.Event | None = None) -> bool:
    """True if the default context is shutting down (rclpy's signal handling shuts it
    down from another thread, a moment after the signal): wait up to ``wait`` s. With
    ``stop_hooks`` (see :func:`run_nodes`) a received signal counts as stopping."""
    if signalled is not None and signalled.is_set():
        return True
    deadline = time.monotonic() + wait
    while rclpy.ok():
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.01)
    return True


SIDE_NICE = -10
"""Nice value of the processes off the control path under a real-time loop where
SCHED_FIFO is refused to them."""


SIDE_RT_PRIORITY = 1
"""SCHED_FIFO priority of the processes off the control path when the loop has one:
below the loop, above all ordinary load. At nice -10 instead, the recorder and the
monitor took in 40-75 % of the state samples of a 20 s run on the loaded 2-core VM
(the loop at FIFO 50 and other jobs: load 7-12); at FIFO 1, all of them, and the loop
missed fewer periods too (docs/benchmarks.md, "Long runs")."""


def apply_rt_priority(environ: Mapping[str, str] = os.environ,
                      control_path: bool = True, background: bool = False) -> int:
    """Put every thread of this process (and those it starts afterwards: call it before
    ``rclpy.init`` so the DDS threads inherit it) under SCHED_FIFO at the priority
    ``$MRE_RT_PRIORITY`` (default :data:`DEFAULT_RT_PRIORITY`; ``control_path``, with
    :func:`lock_memory`), or under SCHED_FIFO at :data:`SIDE_RT_PRIORITY`, else at nice
    :data:`SIDE_NICE` (otherwise); return the priority set (off the control path: the
    FIFO priority, or the nice value), 0 if none.

    Without ``$MRE_RT_PRIORITY``, a ``background`` process (off the loop: the observer,
    the recorder, the bridge, the run monitor) goes under SCHED_BATCH, which needs no
    privilege: it keeps its fair share of the CPU (it cannot be starved, as under
    SCHED_IDLE) but its wake-ups do not preempt the loop's; the loop's processes run
    under SCHED_OTHER. Measured on the 2-core VM, one process per node, 4 alternating
    rounds: missed or late periods 2.7 against 6.1 %, p99 1.46 against 1.74 ms; with
    the loop under SCHED_BATCH too, no better than neither.

    Raises ValueError for a value outside 0..99. Without the privilege (CAP_SYS_NICE or
    an RLIMIT_RTPRIO) it warns on stderr and leaves the process as it was: a run must
    not fail because it could not get real-time priority."""
    text = environ.get(RT_PRIORITY_ENV, '').strip() or str(DEFAULT_RT_PRIORITY)
    try:
        prio = int(text)
    except ValueError:
        prio = -1
    if not 0 <= prio <= 99:
        raise ValueError(f'{RT_PRIORITY_ENV}={text!r} is invalid: must be an integer in '
                         '0..99 (0: normal scheduling)')
    if prio == 0:
        _normal_scheduling(batch=background)
        return 0
    try:
        if not control_path:
            try:        # below the loop, above everything else: it cannot be starved
                each_thread(lambda tid: os.sched_setscheduler(
                    tid, os.SCHED_FIFO, os.sched_param(SIDE_RT_PRIORITY)))
                return SIDE_RT_PRIORITY
            except OSError:
                pass
            each_thread(lambda tid: os.setpriority(os.PRIO_PROCESS, tid, SIDE_NICE))
            return SIDE_NICE
        each_thread(lambda tid: os.sched_setscheduler(tid, os.SCHED_FIFO,
                                                       os.sched_param(prio)))
    except (OSError, AttributeError) as exc:
        what = 'SCHED_FIFO' if control_path else f'nice {SIDE_NICE}'
        print(f'warning: {RT_PRIORITY_ENV}={prio}: {what} refused ({exc}); running '
              f'with normal scheduling (needs CAP_SYS_NICE or an RLIMIT_RTPRIO >= {prio}; '
              f'{RT_PRIORITY_ENV}=0 runs so without this warning)', file=sys.stderr)
        _normal_scheduling(batch=background)
        return 0
    lock_memory()
    return prio


def rt_permitted(prio: int) -> str | None:
    """None if this process may put a thread under SCHED_FIFO at ``prio``, else the
    reason (tried on the calling thread, then put back as it was)."""
    try:
        policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
    except (OSError, AttributeError) as exc:
        return str(exc)
    os.sched_setscheduler(0, policy, param)
    return None


_MCL_CURRENT, _MCL_FUTURE, _MCL_ONFAULT = 1, 2, 4
LOCK_ENV = 'MRE_MLOCK'
"""How the loop's processes lock their memory: ``onfault`` (the default), ``all``
(ros2_control's ``MCL_CURRENT | MCL_FUTURE``) or ``none``."""
LOCK_MODES = {'onfault': _MCL_CURRENT | _MCL_FUTURE | _MCL_ONFAULT,
              'all': _MCL_CURRENT | _MCL_FUTURE, 'none': 0}


def lock_memory(mode: str | None = None) -> bool:
    """``mlockall``: the loop's pages stay in RAM (a page fault on a paged-out page is a
    stall no priority prevents), as ros2_control's ``lock_memory``; False, with one
    warning, where not permitted (RLIMIT_MEMLOCK, CAP_IPC_LOCK).

    ``mode`` (default ``$MRE_MLOCK``, else ``onfault``): ``onfault`` adds MCL_ONFAULT
    (Linux 4.4), so a page is locked when first touched instead of every mapping being
    made resident at once: with ``all``, each loop process went from about 75 to 313 MB
    (every thread's 8 MB stack and malloc arena populated; docs/reliability.md), for the
    same loop timing. Where the kernel refuses MCL_ONFAULT, ``all``."""
    import ctypes
    mode = (mode if mode is not None else os.environ.get(LOCK_ENV, '')).strip() or 'onfault'
    if mode not in LOCK_MODES:
        print(f'warning: {LOCK_ENV}={mode!r} is not one of {", ".join(LOCK_MODES)}; '
              'memory not locked', file=sys.stderr)
        return False
    if not LOCK_MODES[mode]:
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.mlockall(LOCK_MODES[mode]) == 0:
            return True
        err = ctypes.get_errno()
        if mode == 'onfault' and err == errno.EINVAL:     # a kernel before 4.4
            if libc.mlockall(LOCK_MODES['all']) == 0:
                return True
            err = ctypes.get_errno()
    except (OSError, AttributeError) as exc:
        err, text = 0, str(exc)
    else:
        text = os.strerror(err)
    print(f'warning: mlockall refused ({text}); the loop\'s memory may be paged out',
          file=sys.stderr)
    return False


def _normal_scheduling(batch: bool) -> None:
    """SCHED_BATCH (``batch``) or SCHED_OTHER for every thread of this process and those
    it starts afterwards, whatever it inherited (``mre run`` itself is a background process, and
    its children inherit its policy); where the platform has neither, nothing changes."""
    try:
        policy = os.SCHED_BATCH if batch else os.SCHED_OTHER
        each_thread(lambda tid: os.sched_setscheduler(tid, policy, os.sched_param(0)))
    except (OSError, AttributeError):
        pass


def apply_cpu_affinity(environ: Mapping[str, str] = os.environ,
                       control_path: bool = True) -> frozenset[int]:
    """Pin every thread of this process (and those it starts afterwards: call it before
    ``rclpy.init``) to the loop's or the side's CPUs of the plan in ``$MRE_CPUS``
    (:mod:`mre_control.ros.cpus`: ``LOOP/SIDE``, such as ``1/0``, or ``none``); return the
    set pinned to, empty if none.

    Raises ValueError for a malformed plan. A CPU this process may not use is a warning
    on stderr, and the process stays where it was: a run must not fail because it could
    not be pinned."""
    plan = parse_plan(environ.get(CPUS_ENV, ''))
    cpus = plan.cpus_for(control_path) if plan is not None else frozenset()
    if not cpus:
        return frozenset()
    try:
        each_thread(lambda tid: os.sched_setaffinity(tid, cpus))
    except (OSError, AttributeError) as exc:
        print(f'warning: {CPUS_ENV}={environ[CPUS_ENV]}: CPU {format_cpu_list(cpus)} '
              f'refused ({exc}); running unpinned', file=sys.stderr)
        return frozenset()
    return cpus


def _exit_anyway(code: int) -> None:
    """The clean-up took longer than EXIT_GRACE: say so (tests look for it), then exit."""
    try:
        os.write(2, f'clean-up exceeded EXIT_GRACE={EXIT_GRACE:g} s: exiting anyway\n'.encode())
    finally:
        os._exit(code)


def freeze_start_up_objects() -> None:
    """Collect, then move every object alive now (modules, nodes, their messages) to
    the garbage collector's permanent generation (``gc.freeze``), so that a collection
    later looks only at what the run made since. Call it once the nodes are built and
    before the loop starts. Measured in the single-process suite: a full collection
    (generation 2) stopped the loop for 14-29 ms, once or twice in a 5 s run."""
    import gc
    gc.collect()
    gc.freeze()


def run_nodes(factories: Sequence[Callable[[], Node]], args: Sequence[str] | None = None,
              stop_hooks: bool = True, control_path: bool = False,
              background: bool = False) -> int:
    """``main()`` of the suite's executables: init, build the nodes, spin them on one
    executor, shut down cleanly; return the exit code.

    rclpy's signal handlers (installed by ``rclpy.init``) turn SIGINT and SIGTERM into a
    context shutdown, which ends the spin loop; KeyboardInterrupt is caught as well.
    A node that cannot start (an invalid parameter) exits with code 2 and the reason.

    ``control_path``: the process is on the loop's critical path and takes the
    real-time priority of ``$MRE_RT_PRIORITY`` and the loop's CPUs of ``$MRE_CPUS``;
    other processes take a lower priority and the side's CPUs (see
    :func:`apply_rt_priority`, :func:`apply_cpu_affinity`); ``background``: off the
    loop, under SCHED_BATCH without real-time priority.

    ``stop_hooks`` (the default): SIGINT/SIGTERM set a flag that ends the spin loop, so a
    node's ``on_shutdown()`` still publishes on a live context (the driver's fail-safe
    current), and the context is shut down afterwards (rclpy's own handlers shut it
    down before any Python code runs). A signal at any moment is a clean stop with exit
    code 0: while the process imports (:mod:`mre_control.ros.early` notes it), while it
    starts (no further node is built) or while it runs. A second signal interrupts the
    clean-up (EXIT_GRACE still bounds it); after the clean-up, signals are ignored.
    ``stop_hooks=False``: rclpy's handlers.
    """
    try:                # `kill -USR1 <pid>` prints every thread's stack (a hung node)
        import faulthandler
        import signal
        faulthandler.register(signal.SIGUSR1, all_threads=True)
    except (AttributeError, ValueError, RuntimeError):
        pass
    import signal

    from mre_control.ros import early
    signalled: threading.Event | None = None
    if stop_hooks:
        signalled = threading.Event()

        def _on_signal(signum: int, frame: Any) -> None:
            if signalled.is_set():
                raise KeyboardInterrupt
            signalled.set()

        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, _on_signal)
        if early.received:           # stopped while it was importing: a clean stop
            return 0
    try:
        gc_mode = loop_gc_mode() if control_path else 'python'
        apply_rt_priority(control_path=control_path, background=background)
        apply_cpu_affinity(control_path=control_path)
    except ValueError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    if stop_hooks:
        from rclpy.signals import SignalHandlerOptions
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    else:
        rclpy.init(args=args)
    nodes: list[Node] = []
    executor = None
    loop_gc: LoopGc | None = None
    code = 0
    try:
        try:
            for factory in factories:
                if signalled is not None and signalled.is_set():
                    return code     # stopped while starting: nothing more to build
                nodes.append(factory())
        except (ParameterError, ParameterException, ValueError) as exc:
            print(f'error: {exc}', file=sys.stderr)
            code = 2
            return code
        except Exception:  # noqa: BLE001
            if not _stopping(signalled=signalled):
                raise
            return code         # SIGINT/SIGTERM while starting: a clean stop
        from mre_control.ros.parameters import warn_shadowed
        for node in nodes:      # an override under /** that a node section beats
            warn_shadowed(node, list(sys.argv if args is None else args))
        executor = make_executor()
        for node in nodes:
            executor.add_node(node)
        freeze_start_up_objects()
        if gc_mode == 'controlled' and nodes:
            # one collector for the process, on a loop node (its control path and
            # its /diagnostics), else the first
            loop_gc = LoopGc(next((n for n in nodes if getattr(n, 'path', None) and
                                   isinstance(getattr(getattr(n, 'stats', None), 'totals',
                                                      None), dict)), nodes[0]))
        try:
            spin_nodes(executor, nodes,
                       should_stop=signalled.is_set if signalled is not None else None)
        except Exception:  # noqa: BLE001
            # A signal shuts the context down while a callback may be publishing
            # ("publisher's context is invalid"), or the executor may trip over the
            # signal's guard condition: that is a clean stop; anything else is a bug.
            if not _stopping(signalled=signalled):
                raise
        code = max([int(getattr(n, 'exit_code', 0)) for n in nodes] or [0])
    except (KeyboardInterrupt, ExternalShutdownException):
        code = 0
    finally:
        # Each step on its own: a second Ctrl-C (KeyboardInterrupt) or a step failing on
        # the shut-down context must not skip the others or turn a clean stop into a
        # traceback. Nodes leave the executor before it shuts down and before they are
        # destroyed (destroy_node waits until no executor uses the node: it hung once in
        # ~60 stops when an EventsExecutor still held it). And if cleaning up takes longer
        # than EXIT_GRACE all the same, the process exits anyway: a node that does not
        # stop on a signal would leave the coil uncontrolled.
        guard = threading.Timer(EXIT_GRACE, _exit_anyway, (code,))
        guard.daemon = True
        guard.start()
        # A node's control-path thread (native transport) stops first: nothing it
        # serves may follow the fail-safe current that on_shutdown publishes. A node
        # that records the others (``stops_last``: the recorder in --single-process)
        # stops after their on_shutdown, so that current is in its bag.
        first = [n for n in nodes if not getattr(n, 'stops_last', False)]
        last = [n for n in nodes if getattr(n, 'stops_last', False)]
        steps = []
        for group in (first, last):
            steps += [getattr(n, 'stop_control_path', None) for n in group]
            steps += [getattr(n, 'on_shutdown', None) for n in group]
        if executor is not None:
            steps += [lambda n=n: executor.remove_node(n) for n in nodes]
            steps.append(executor.shutdown)
        steps += [n.destroy_node for n in nodes] + [rclpy.try_shutdown]
        if loop_gc is not None:
            steps.append(loop_gc.stop)
        for step in steps:
            if step is None:
                continue
            try:
                step()
            except (Exception, KeyboardInterrupt):  # noqa: BLE001 - shutting down anyway
                pass
        guard.cancel()
        if stop_hooks:       # done: a late second signal must not turn exit 0 into -2
            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, signal.SIG_IGN)
    return code
