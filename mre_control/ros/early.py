"""SIGINT and SIGTERM in a node process before its runtime is up.

A node executable spends its first second importing rclpy, numpy and the messages.
A signal then (``ros2 launch`` stopping everything while a node is still starting)
met Python's own handlers: SIGINT raised KeyboardInterrupt in some import and the
process died of it (exit code -2), SIGTERM killed it (-15). This module (standard
library only) is imported by the ``mre_control`` and ``mre_sim`` packages before
anything else of theirs; in a node process (:func:`is_node_process`) it puts a handler
on both signals that only notes them in :data:`received`. Before that line, only the
interpreter's own start-up is left: a process started with the signals blocked
(:func:`block_stop_signals`, as ``mre run`` starts its nodes) has that covered too;
``ros2 launch`` does not block them, so there its first tens of milliseconds are not.
:func:`mre_control.ros.process.run_nodes` then takes over the signals and, if one came
already, stops at once with exit code 0. Other processes (``mre``, tests, user code
that imports the package) are left alone.
"""
from __future__ import annotations

import os
import signal
import sys

NODE_EXECUTABLES = frozenset({
    'plant_simulator', 'hysteresis_observer', 'switching_controller', 'current_driver',
    'state_estimator', 'bag_recorder', 'bag_replay', 'live_bridge'})
"""The package's node executables (setup.py's console scripts but ``mre``)."""
NODE_MODULE_PREFIXES = ('mre_control.nodes.', 'mre_sim.nodes.',
                        'mre_control.runtime.suite_process')
"""Modules that ``python -m`` runs as a node process (``mre run``'s children)."""

received: list[int] = []
"""The signals received before :func:`mre_control.ros.process.run_nodes` took over."""


def is_node_process(argv: list[str] | None = None) -> bool:
    """True if this interpreter was started as a node: ``python -m`` one of
    :data:`NODE_MODULE_PREFIXES`, or one of :data:`NODE_EXECUTABLES` (``ros2 run``,
    ``ros2 launch``). ``argv``: the interpreter's command line (``sys.orig_argv``)."""
    argv = list(getattr(sys, 'orig_argv', []) if argv is None else argv)
    if '-m' in argv[:-1]:
        module = argv[argv.index('-m') + 1]
        return module.startswith(NODE_MODULE_PREFIXES)
    script = next((a for a in argv[1:] if not a.startswith('-')), '')
    return os.path.basename(script) in NODE_EXECUTABLES


def _note(signum: int, frame: object) -> None:
    received.append(signum)


STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def block_stop_signals() -> None:  # pragma: no cover - runs in the child before exec
    """``preexec_fn`` of a node process: SIGINT and SIGTERM blocked across ``exec``, so
    one sent while the interpreter itself starts (before any package code runs) waits
    for :func:`install`, which unblocks them (``mre run`` starts its nodes so)."""
    signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)


def install() -> None:
    """Note SIGINT and SIGTERM from now on, in a node process only (idempotent); then
    unblock them (a signal that waited, see :func:`block_stop_signals`, is noted now)."""
    if not is_node_process():
        return
    try:
        for sig in STOP_SIGNALS:
            if signal.getsignal(sig) is not _note:
                signal.signal(sig, _note)
        signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)
    except ValueError:       # not the main thread (an embedding): leave them
        pass
