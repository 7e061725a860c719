"""Bag tooling: rosbag2-compatible MCAP recording, repair, reading and reports.

Built on the ``mcap`` library and rosbags (rosbag2 itself is not installable here); the
bags it writes are rosbag2 Jazzy bags (metadata version 9, MCAP storage, profile ``ros2``,
``cdr`` messages, ``ros2msg`` schemas with their dependencies embedded), readable by
``ros2 bag``, rosbags, Foxglove and PlotJuggler.
"""
from __future__ import annotations

import json
import os
from pathlib import Path
import sys
from typing import Sequence

from .files import mcap_files
from .metadata import TopicInfo, read_metadata
from .repair import repair_bag, scan_mcap
from .writer import BagWriter

__all__ = ['IN_PROCESS_CHUNK_SIZE', 'IN_PROCESS_MAX_BAG_DURATION', 'RECORDER', 'BagWriter',
           'TopicInfo', 'default_bag', 'in_process_args', 'mcap_files', 'read_metadata',
           'record_hook', 'repair_bag', 'run_messages', 'run_samples', 'scan_mcap']


RECORDER = 'bag_recorder'
"""The recorder's process name in ``mre run`` (logs/bag_recorder.log, pids.json)."""


def default_bag(bag: Path | None, out: Path) -> Path:
    """The bag ``mre run --out OUT [--bag BAG]`` records into: BAG, else ``OUT/bag``."""
    return Path(bag) if bag is not None else Path(out) / 'bag'


def record_hook(bag: Path | None, out: Path, params_files: Sequence[Path] = (),
                reliable: bool = False, state_after: Sequence[str] = (), rig: bool = False
                ) -> list[tuple[str, list[str]]]:
    """The recorder process ``mre run`` starts with the suite: ``[(name, argv)]``.

    It records the suite's topics into ``bag``, subscribed before their publishers
    appear so the run's first sample is in the bag; ``custom_data`` names the params
    files of the run. The default, ``<out>/bag``, belongs to the run like the rest of
    ``<out>`` (timeseries.csv, run.json): a bag left there by an earlier run is replaced,
    so a report of ``<out>/bag`` is this run's (a re-run of ``make demo`` reported two
    runs merged). A bag given with ``--bag`` is never deleted: an existing one is
    continued in a new file. ``reliable`` (a lockstep run, whose sensor topics are
    reliable): every subscription reliable, so the bag (and timeseries.csv, read from
    it) loses nothing however loaded the machine. ``state_after``: the nodes to hear on
    /diagnostics before the recorder subscribes to the state (``state_after_nodes``).
    ``rig``: the run has rig sensors; the plant's truth and the raw sensor topics
    (:data:`suite.RIG_TOPICS`) are recorded too.
    """
    import shutil

    from . import suite
    if bag is None:
        bag = default_bag(None, out)
        if bag.is_dir() and ((bag / 'metadata.yaml').exists() or any(bag.glob('*.mcap'))):
            shutil.rmtree(bag)
    bag = Path(bag)
    topics = ','.join({**suite.TOPICS, **(suite.RIG_TOPICS if rig else {})})
    # absolute paths: mre report rebuilds the run's configuration from them, from
    # whatever directory it is started in
    custom = ['mre.generator=mre run',
              f'mre.params_files={os.pathsep.join(str(Path(p).resolve()) for p in params_files)}',
              f'mre.overrides_file={(Path(out) / "params_overrides.yaml").resolve()}']
    argv = [sys.executable, '-m', 'mre_control.nodes.bag_recorder', '--ros-args',
            '-p', f'bag_path:={bag}', '-p', f'topics:=[{topics}]',
            '-p', 'custom_data:=[' + ','.join(json.dumps(c) for c in custom) + ']']
    if reliable:
        argv += ['-p', 'subscribe_reliable:=true']
    if state_after:
        argv += ['-p', f'state_after_nodes:=[{",".join(state_after)}]']
    return [(RECORDER, argv)]


IN_PROCESS_CHUNK_SIZE = 64 * 1024
"""MCAP chunk size of a recorder beside the loop in one process [bytes]: closing a chunk
holds the loop's thread, 0.9 ms for the default 768 KiB (copying it) and about 0.1 ms for
64 KiB; with 64 KiB the single-process suite missed 7 / 16 / 31 periods in 5 s against
21 / 23 / 45 (three pairs of runs on the 2-vCPU VM)."""
IN_PROCESS_MAX_BAG_DURATION = 0.0
"""Split of a recorder beside the loop in one process [s]: none. A split closes one file
and opens the next on the loop's thread (the summary, metadata.yaml twice with an
fsync each: about 20 ms on the 2-vCPU VM, a watchdog trip every split), while one file's
MCAP index grows by about 3.5 MB an hour."""


def in_process_args(argv: Sequence[str], node: str = RECORDER) -> list[str]:
    """The ROS arguments of a recorder's ``argv`` (from :func:`record_hook`) for a
    recorder inside another process (``mre run --single-process``): each ``-p
    name:=value`` scoped to ``node`` (``-p node:name:=value``), so no other node of that
    process takes it, and ``chunk_size`` :data:`IN_PROCESS_CHUNK_SIZE` and
    ``max_bag_duration`` :data:`IN_PROCESS_MAX_BAG_DURATION` unless given.
    ValueError for anything but parameters."""
    argv = list(argv)
    rest = argv[argv.index('--ros-args') + 1:] if '--ros-args' in argv else []
    if len(rest) % 2:
        raise ValueError(f'recorder arguments {rest}: a flag without its value')
    out: list[str] = []
    for flag, rule in zip(rest[::2], rest[1::2]):
        if flag not in ('-p', '--param') or ':=' not in rule:
            raise ValueError(f'recorder argument {flag} {rule}: only -p name:=value '
                             'moves into another process')
        out += ['-p', f'{node}:{rule}']
    if not any(rule.startswith('chunk_size:=') for rule in rest[1::2]):
        out += ['-p', f'{node}:chunk_size:={IN_PROCESS_CHUNK_SIZE}']
    if not any(rule.startswith('max_bag_duration:=') for rule in rest[1::2]):
        out += ['-p', f'{node}:max_bag_duration:={IN_PROCESS_MAX_BAG_DURATION}']
    return out


def run_samples(bag: Path, since_ns: int = 0):
    """The samples of the run recorded into ``bag`` from ``since_ns`` [ns since epoch]
    on, in a :class:`~mre_control.bag.samples.SampleStore` (:func:`run_messages`)."""
    from .samples import SampleStore
    store = SampleStore()
    for key, stamp, row in run_messages(bag, since_ns):
        store.add(key, stamp, row)
    return store


def run_messages(bag: Path, since_ns: int = 0):
    """The messages of the run recorded into ``bag`` from ``since_ns`` [ns since epoch]
    on, streamed (:func:`mre_control.bag.samples.bag_messages`). A torn bag (the
    recorder was killed) is read from a repaired copy, so the bag itself stays as the
    recorder left it (``mre bag repair`` is the user's to run)."""
    import shutil
    import tempfile

    from .repair import needs_repair
    from .samples import bag_messages
    if not needs_repair(bag):
        yield from bag_messages(bag, since_ns)
        return
    with tempfile.TemporaryDirectory(prefix='mre_bag_') as tmp:
        copy = Path(tmp) / bag.name
        shutil.copytree(bag, copy)
        repair_bag(copy)
        yield from bag_messages(copy, since_ns)
