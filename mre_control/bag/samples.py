"""A run's samples, topic by topic, lined up on the state samples: what ``mre run``
writes as timeseries.csv and the ``suite`` block of run.json.

:class:`SampleStore` and :func:`align_samples` hold and line up a whole run at once (tools
and tests; :mod:`mre_control.bag.stream` does the same as the messages come, in bounded
memory, which is what ``mre run`` uses). :func:`bag_messages` streams a bag's messages
(read with :class:`FixedLayout` where the nodes' layout allows).
"""
from __future__ import annotations

from array import array
import math
import os
import struct
from typing import Any, Callable, Iterable, Iterator, Sequence

import numpy as np

from . import suite

ESTIMATE_COLUMNS = ('xs_hat', 'vs_hat', 'xu_hat', 'vu_hat')
"""The state estimate's columns (the state_estimator's /mre/state), as mre simulate
--sensors names them."""

TOPIC_COLUMNS: dict[str, tuple[str, ...]] = {
    'state': ('xs', 'vs', 'xu', 'vu', 'zr', 'applied_current'),
    'accel': ('acc_s',),
    'truth': suite.TRUTH_NAMES,
    'hysteresis': ('phi_hat',),
    'force': ('force_cmd',),
    'current': ('current',),
    'controller_state': suite.CONTROLLER_STATE_NAMES,
    'estimate': ESTIMATE_COLUMNS,
}
"""Store key -> the columns its messages carry (the order of :meth:`SampleStore.add`).
``state`` is always the plant's truth; ``estimate`` is /mre/state of a run with rig
sensors, where the truth is /mre/state_truth."""

BAG_TOPICS = {suite.STATE: 'state', suite.ACCEL: 'accel', suite.TRUTH: 'truth',
              suite.HYSTERESIS: 'hysteresis', suite.FORCE: 'force',
              suite.CURRENT: 'current', suite.CONTROLLER_STATE: 'controller_state'}
"""Bag topic -> store key."""
RIG_BAG_TOPICS = {**BAG_TOPICS, suite.STATE_TRUTH: 'state', suite.STATE: 'estimate'}
"""... of a bag with the plant's truth on /mre/state_truth (rig sensors)."""

_TYPES = {**{key: suite.TOPICS[topic][0] for topic, key in BAG_TOPICS.items()},
          'estimate': suite.JOINT_STATE}
"""Store key -> the message type the suite publishes on it."""


def series_columns() -> tuple[str, ...]:
    """The columns of timeseries.csv (:data:`mre_control.core.scenarios.COLUMNS`, as the
    offline loop writes them)."""
    from mre_control.core.scenarios import COLUMNS
    return tuple(COLUMNS)


class TopicSamples:
    """One topic's messages in arrival order: header stamps [ns] and value columns."""

    __slots__ = ('names', 'stamps', 'values')

    def __init__(self, names: tuple[str, ...]):
        self.names = names
        self.stamps = array('q')
        self.values = tuple(array('d') for _ in names)

    def add(self, stamp_ns: int, row: Iterable[float]) -> None:
        """Append one message (``row`` in the order of ``names``)."""
        self.stamps.append(stamp_ns)
        for column, value in zip(self.values, row):
            column.append(value)

    def __len__(self) -> int:
        return len(self.stamps)


class SampleStore:
    """Every topic of :data:`TOPIC_COLUMNS`, appended to as messages arrive."""

    def __init__(self) -> None:
        self.topics = {key: TopicSamples(names) for key, names in TOPIC_COLUMNS.items()}

    def add(self, key: str, stamp_ns: int, row: Iterable[float]) -> None:
        self.topics[key].add(stamp_ns, row)

    def extend(self, other: SampleStore) -> None:
        """Append every message of ``other`` (after this store's: the first of a stamp
        counts, so ``self`` wins where both have one)."""
        for key, topic in other.topics.items():
            mine = self.topics[key]
            mine.stamps.extend(topic.stamps)
            for column, more in zip(mine.values, topic.values):
                column.extend(more)

    def count(self, key: str) -> int:
        """Messages of ``key`` so far (repeated stamps included)."""
        return len(self.topics[key])

    def total(self, exclude: tuple[str, ...] = ()) -> int:
        """Messages of every topic but ``exclude`` so far."""
        return sum(len(t) for k, t in self.topics.items() if k not in exclude)


def align_samples(store: SampleStore, rate_hz: float) -> tuple[dict[str, np.ndarray],
                                                               dict[str, Any]]:
    """``simulation.COLUMNS`` (plus ``applied_current``, the current the plant held over
    the period before each sample) with one row per distinct state stamp, ``t = k dt``
    with k counted from the first state sample; the first message of each stamp counts
    (a lockstep re-send repeats it). Returns ``(columns, summary)``: samples, gaps in the
    state stamps, per topic the state samples without a message of their stamp, and the
    applied current's max and RMS [A]."""
    from mre_control.core.scenarios import COLUMNS
    dt_ns, dt = int(round(1e9 / rate_hz)), 1.0 / rate_hz
    state = store.topics['state']
    stamps, first = np.unique(np.frombuffer(state.stamps, dtype=np.int64),
                              return_index=True)
    n = int(stamps.size)
    optional = {k for k in ('estimate',) if not len(store.topics[k])}
    cols = {c: np.full(n, math.nan) for c in COLUMNS}
    if 'estimate' not in optional:
        cols.update({c: np.full(n, math.nan) for c in ESTIMATE_COLUMNS})
    cols['applied_current'] = np.full(n, math.nan)
    t0 = int(stamps[0]) if n else 0
    cols['t'] = np.rint((stamps - t0) / dt_ns) * dt
    missing = {}
    for key, topic in store.topics.items():
        if key in optional:
            continue
        if key == 'state':
            rows, src = np.arange(n), first
        else:
            uniq, idx = np.unique(np.frombuffer(topic.stamps, dtype=np.int64),
                                  return_index=True)
            pos = np.minimum(np.searchsorted(uniq, stamps), max(uniq.size - 1, 0))
            hit = (uniq[pos] == stamps) if uniq.size else np.zeros(n, dtype=bool)
            rows, src = np.nonzero(hit)[0], idx[pos[hit]]
            missing[key] = n - int(rows.size)
        for name, values in zip(topic.names, topic.values):
            if name in cols and rows.size:
                cols[name][rows] = np.frombuffer(values, dtype=np.float64)[src]
    gaps = int(round((int(stamps[-1]) - t0) / dt_ns)) + 1 - n if n else 0
    a = cols['applied_current']
    summary = {'samples': n, 'state_gaps': gaps, 'missing': missing,
               'applied_current_max': float(a.max()) if n else math.nan,
               'applied_current_rms': float(np.sqrt(np.mean(a * a))) if n else math.nan}
    return cols, summary


_STAMP = struct.Struct('<iI')      # header.stamp (sec, nanosec), after the encapsulation
_F64 = struct.Struct('<d')
_STAMP_AT = 4


class FixedLayout:
    """Messages of one fixed layout, read without a deserializer.

    The suite's nodes publish each topic with the same names, frame id and array lengths
    every sample, so its CDR bytes differ only in the stamp and the float64 values (the
    bags hold exactly rosbags' serialization of them, checked). ``build(values)`` gives
    the serialized message with its ``n`` float64 slots set to ``values`` and a zero
    stamp; :meth:`read` compares every other byte with that template and returns
    ``(stamp_ns, slot values)``, or None for a message of another layout (decode that one
    the slow way). Reading a bag this way took 9.7 µs a message, rosbags' reader
    included, against 32 µs through its deserializer.
    """

    def __init__(self, build: Callable[[Sequence[float]], bytes], n: int):
        marks = [_F64.unpack(bytes([0xA5, i, 0x5A, 0xC3, 0x3C, 0x96, 0x69, 0x41]))[0]
                 for i in range(n)]
        data = build(marks)
        offsets = []
        for m in marks:
            pattern = _F64.pack(m)
            if data.count(pattern) != 1:
                raise ValueError('a slot is not a float64 field of its own')
            offsets.append(data.index(pattern))
        order = sorted(range(n), key=offsets.__getitem__)
        fmt, pos, fixed = '<', 0, [(0, _STAMP_AT)]
        start = _STAMP_AT + _STAMP.size
        for i in order:
            fmt += f'{offsets[i] - pos}xd'
            pos = offsets[i] + 8
            if offsets[i] > start:
                fixed.append((start, offsets[i]))
            start = pos
        if len(data) > start:
            fixed.append((start, len(data)))
        self.template = data
        self.size = len(data)
        self.fixed = [(a, b, data[a:b]) for a, b in fixed]
        self._unpack = struct.Struct(fmt).unpack_from
        self._rank = [order.index(i) for i in range(n)]

    def read(self, data: bytes) -> tuple[int, list[float]] | None:
        if len(data) != self.size:
            return None
        for a, b, want in self.fixed:
            if data[a:b] != want:
                return None
        sec, nsec = _STAMP.unpack_from(data, _STAMP_AT)
        got = self._unpack(data)
        return sec * 1_000_000_000 + nsec, [got[r] for r in self._rank]


def suite_layouts() -> dict[str, tuple[FixedLayout, tuple[int, ...]]]:
    """Store key -> the layout its node publishes, and which slots make the store's row."""
    ser = suite.serialize

    def joint(names, p=0, v=0, e=0):
        return FixedLayout(lambda x: ser(suite.joint_state(0, names, x[:p], x[p:p + v],
                                                           x[p + v:]), suite.JOINT_STATE),
                           p + v + e)
    wrench = FixedLayout(lambda x: ser(suite.wrench_z(0, x[0]), suite.WRENCH), 1)
    n_cs = len(suite.CONTROLLER_STATE_NAMES)
    return {
        # (xs, vs, xu, vu, zr, applied_current) of position[0:3], velocity, effort[3]
        'state': (joint(suite.STATE_NAMES, 4, 4, 4), (0, 4, 1, 5, 2, 11)),
        'accel': (FixedLayout(lambda x: ser(suite.imu_z(0, x[0]), suite.IMU), 1), (0,)),
        'truth': (joint(suite.TRUTH_NAMES, 2), (0, 1)),
        'hysteresis': (wrench, (0,)),
        'force': (wrench, (0,)),
        'current': (joint(suite.COIL_NAMES, e=1), (0,)),
        'controller_state': (joint(suite.CONTROLLER_STATE_NAMES, n_cs), tuple(range(n_cs))),
        'estimate': (joint(suite.STATE_NAMES, 4, 4, 4), (0, 4, 1, 5)),
    }


def bag_samples(path: os.PathLike | str, since_ns: int = 0) -> SampleStore:
    """The suite's topics of a bag in a :class:`SampleStore` (:func:`bag_messages`)."""
    store = SampleStore()
    for key, stamp, row in bag_messages(path, since_ns):
        store.add(key, stamp, row)
    return store


def bag_messages(path: os.PathLike | str, since_ns: int = 0
                 ) -> Iterator[tuple[str, int, list[float]]]:
    """The suite's topics of a bag, streamed (one message at a time) as ``(store key,
    header stamp [ns], row)``, keeping the messages logged at or after ``since_ns`` [ns
    since epoch] (a bag continued over several runs holds the earlier ones too).
    Messages of the nodes' own layout are read with :class:`FixedLayout`; any other is
    deserialized and read by joint name. A rig bag (one with the plant's truth on
    :data:`suite.STATE_TRUTH`) gives that as ``state`` and /mre/state as ``estimate``."""
    from .reader import open_bag
    layouts = suite_layouts()
    with open_bag(path) as reader:
        rig = any(c.topic == suite.STATE_TRUTH for c in reader.connections)
        keys = RIG_BAG_TOPICS if rig else BAG_TOPICS
        conns = [c for c in reader.connections if c.topic in keys]
        for conn, log_ns, data in reader.messages(connections=conns):
            if log_ns < since_ns:
                continue
            key = keys[conn.topic]
            layout, picks = layouts[key]
            fast = layout.read(data) if conn.msgtype == _TYPES[key] else None
            if fast is not None:
                stamp, slots = fast
                yield key, stamp, [slots[i] for i in picks]
                continue
            msg = reader.deserialize(data, conn.msgtype)
            values = suite.decode_columns(suite.STATE if key in ('state', 'estimate')
                                          else conn.topic, msg)
            if key == 'estimate':
                values = {f'{k}_hat': v for k, v in values.items()}
            names = TOPIC_COLUMNS[key]
            row = [values.get(n) for n in names]
            if any(v is None for v in row):
                continue          # malformed for the suite: as the monitor, skip it
            yield key, suite.stamp_ns(msg), row
