"""``mre top``: the dashboard model (pure) and its text rendering.

:class:`TopModel` ingests messages (rclpy messages live, rosbags messages from a bag:
both have the same attribute names) and keeps, per node, the last DiagnosticStatus it
published on /diagnostics, and a sliding window (by sample stamp) of the ride signals:
sprung acceleration (/mre/sprung_accel), suspension deflection xs - xu (/mre/state) and
the commanded coil current (/mre/current_cmd). :meth:`TopModel.snapshot` computes the
table (plain data); :func:`render` turns it into text. Neither needs a terminal or rclpy.

The ride metrics are defined as in :func:`mre_control.core.metrics.run_metrics`
(``rms_acc_s``, ``peak_deflection`` = max |xs - xu|, ``rms_current``), over the last
``window`` seconds of samples instead of the whole run.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass
import math
from typing import Any, Iterable, Mapping, Sequence

from mre_control.bag import suite

STALE_S = 3.0
"""A node whose last status is older than this [s] is shown as STALE."""
LEVELS = {0: 'OK', 1: 'WARN', 2: 'ERROR', 3: 'STALE'}
EXTRA_KEYS = ('timeouts', 'missed_periods', 'late_currents', 'watchdog_trips', 'tripped',
              'unmatched', 'lost', 'missing', 'duplicates', 'parameter_sets', 'forwarded',
              'decimated', 'clients')
"""Counters shown (when not zero/false) in the ``other`` column."""
TOPICS = (suite.STATE, suite.ACCEL, suite.CURRENT, suite.DIAGNOSTICS)
"""What ``mre top`` subscribes to."""


def _level(value: Any) -> int:
    if isinstance(value, (bytes, bytearray)):
        return int.from_bytes(value, 'little') if value else 0
    return int(value)


def _num(values: Mapping[str, str], key: str) -> float | None:
    text = values.get(key)
    if text is None:
        return None
    try:
        return float(text)
    except ValueError:
        return None


def _stamp_ns(msg: Any) -> int:
    st = msg.header.stamp
    return int(st.sec) * 1_000_000_000 + int(st.nanosec)


@dataclass
class NodeStatus:
    """The last status one node published."""

    name: str
    level: int
    message: str
    values: dict[str, str]
    received_s: float


@dataclass
class NodeRow:
    """One line of the node table."""

    name: str
    status: str
    rate_hz: float | None
    latency_p50_ms: float | None
    latency_p99_ms: float | None
    dropped: float | None
    late: float | None
    rejected: float | None
    other: str
    age_s: float
    message: str


@dataclass
class Ride:
    """Sliding-window ride metrics (NaN without samples)."""

    window_s: float
    samples: int
    span_s: float
    rms_acc_s: float
    peak_deflection: float
    rms_current: float
    last_stamp_s: float | None
    """Stamp of the newest sample, since the first sample seen [s]."""


@dataclass
class Snapshot:
    """What one screen shows."""

    nodes: list[NodeRow]
    ride: Ride
    source: str
    messages: int


class _Window:
    """(stamp [ns], value) pairs of the last ``window`` seconds by stamp (arrival order;
    a sample older than the window is ignored)."""

    def __init__(self, window_s: float):
        self.window_ns = int(window_s * 1e9)
        self.items: deque[tuple[int, float]] = deque()
        self.newest: int | None = None

    def add(self, stamp_ns: int, value: float) -> None:
        if not math.isfinite(value):
            return
        if self.newest is not None and stamp_ns < self.newest - self.window_ns:
            return
        self.items.append((stamp_ns, value))
        if self.newest is None or stamp_ns > self.newest:
            self.newest = stamp_ns
        limit = self.newest - self.window_ns
        while self.items and self.items[0][0] < limit:
            self.items.popleft()

    def values(self) -> list[float]:
        return [v for _, v in self.items]

    @property
    def oldest(self) -> int | None:
        return min(s for s, _ in self.items) if self.items else None


def _rms(values: Sequence[float]) -> float:
    return math.sqrt(sum(v * v for v in values) / len(values)) if values else math.nan


class TopModel:
    """Ingest the suite's messages; :meth:`snapshot` gives the dashboard's numbers.

    Parameters
    ----------
    window : float
        Length of the ride metrics' sliding window [s] (by sample stamp).
    """

    def __init__(self, window: float = 10.0, source: str = 'live'):
        if not window > 0:
            raise ValueError(f'window={window}: must be > 0 s')
        self.window = float(window)
        self.source = source
        self.status: dict[str, NodeStatus] = {}
        self.accel = _Window(window)
        self.deflection = _Window(window)
        self.current = _Window(window)
        self.messages = 0
        self.first_stamp_ns: int | None = None

    # -- ingest -------------------------------------------------------------------------
    def add(self, topic: str, msg: Any, now_s: float) -> None:
        """One message of ``topic`` received at ``now_s`` [s] (any clock, the same one
        later passed to :meth:`snapshot`)."""
        self.messages += 1
        if topic == suite.DIAGNOSTICS:
            self.add_diagnostics(msg, now_s)
        elif topic == suite.STATE:
            names = list(msg.name)
            try:
                i_s, i_u = names.index('sprung'), names.index('unsprung')
                xs, xu = float(msg.position[i_s]), float(msg.position[i_u])
            except (ValueError, IndexError):
                return
            self.deflection.add(self._stamp(msg), xs - xu)
        elif topic == suite.ACCEL:
            self.accel.add(self._stamp(msg), float(msg.linear_acceleration.z))
        elif topic == suite.CURRENT:
            names = list(msg.name)
            effort = list(msg.effort)
            i = names.index('mre_coil') if 'mre_coil' in names else 0
            if i < len(effort):
                self.current.add(self._stamp(msg), float(effort[i]))

    def _stamp(self, msg: Any) -> int:
        stamp = _stamp_ns(msg)
        if self.first_stamp_ns is None or stamp < self.first_stamp_ns:
            self.first_stamp_ns = stamp
        return stamp

    def add_diagnostics(self, msg: Any, now_s: float) -> None:
        for st in msg.status:
            name = str(st.name).lstrip('/')
            self.status[name] = NodeStatus(
                name, _level(st.level), str(st.message),
                {str(kv.key): str(kv.value) for kv in st.values}, float(now_s))

    # -- the table ----------------------------------------------------------------------
    def rows(self, now_s: float) -> list[NodeRow]:
        out = []
        for name in sorted(self.status):
            st = self.status[name]
            v = st.values
            age = max(0.0, now_s - st.received_s)
            status = 'STALE' if age > STALE_S else LEVELS.get(st.level, str(st.level))
            other = []
            for key in EXTRA_KEYS:
                text = v.get(key)
                if text not in (None, '', '0', 'False', 'false', '0.0'):
                    other.append(f'{key}={text}')
            out.append(NodeRow(name, status, _num(v, 'rate_hz'), _num(v, 'latency_p50_ms'),
                               _num(v, 'latency_p99_ms'), _num(v, 'dropped'),
                               _num(v, 'late'), _num(v, 'rejected'), ' '.join(other), age,
                               st.message))
        return out

    def ride(self) -> Ride:
        acc, defl, cur = self.accel.values(), self.deflection.values(), self.current.values()
        newest = [w.newest for w in (self.accel, self.deflection, self.current)
                  if w.newest is not None]
        oldest = [w.oldest for w in (self.accel, self.deflection, self.current)
                  if w.oldest is not None]
        span = (max(newest) - min(oldest)) / 1e9 if newest else 0.0
        return Ride(self.window, len(defl), span, _rms(acc),
                    max((abs(x) for x in defl), default=math.nan), _rms(cur),
                    (max(newest) - self.first_stamp_ns) / 1e9
                    if newest and self.first_stamp_ns is not None else None)

    def snapshot(self, now_s: float) -> Snapshot:
        return Snapshot(self.rows(now_s), self.ride(), self.source, self.messages)


# -- rendering ----------------------------------------------------------------------------
_COLUMNS = (('node', 21, '<'), ('status', 6, '<'), ('rate Hz', 8, '>'),
            ('p50 ms', 7, '>'), ('p99 ms', 7, '>'), ('dropped', 7, '>'), ('late', 5, '>'),
            ('rejected', 8, '>'), ('age s', 5, '>'), ('other', 0, '<'))


def _fmt(value: float | None, digits: int = 3) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return '-'
    if float(value).is_integer() and abs(value) < 1e9:
        return str(int(value))
    return f'{value:.{digits}g}'


def _fmt_fixed(value: float | None, fmt: str) -> str:
    if value is None or math.isnan(value):
        return '-'
    return format(value, fmt)


def render(snap: Snapshot, width: int = 120, color: bool = False) -> str:
    """The dashboard as text (lines of at most ``width`` characters)."""
    r = snap.ride
    lines = []
    where = f'{snap.source}'
    at = f', t = {r.last_stamp_s:.3f} s' if r.last_stamp_s is not None else ''
    lines.append(f'mre top - {where} - {len(snap.nodes)} node(s){at}')
    lines.append('')
    head = []
    for title, w, align in _COLUMNS:
        head.append(f'{title:{align}{w}}' if w else title)
    lines.append(' '.join(head))
    for row in snap.nodes:
        cells = [row.name, row.status, _fmt_fixed(row.rate_hz, '.1f'),
                 _fmt_fixed(row.latency_p50_ms, '.3f'), _fmt_fixed(row.latency_p99_ms, '.3f'),
                 _fmt(row.dropped), _fmt(row.late), _fmt(row.rejected),
                 _fmt_fixed(row.age_s, '.1f'), row.other or ('' if row.status == 'OK'
                                                              else row.message)]
        text = []
        for (title, w, align), cell in zip(_COLUMNS, cells):
            cell = cell if not w or len(cell) <= w else cell[:w - 1] + '~'
            text.append(f'{cell:{align}{w}}' if w else cell)
        line = ' '.join(text)
        if color and row.status != 'OK':
            code = '33' if row.status == 'WARN' else '31'
            line = f'\x1b[{code}m{line}\x1b[0m'
        lines.append(line)
    if not snap.nodes:
        lines.append('(no /diagnostics yet)')
    lines.append('')
    lines.append(f'ride, last {r.window_s:g} s of samples ({r.samples} samples over '
                 f'{r.span_s:.3f} s):')
    lines.append(f'  RMS sprung acceleration  {_fmt_fixed(r.rms_acc_s, ".4g"):>10} m/s^2')
    lines.append(f'  peak deflection |xs-xu|  {_fmt_fixed(r.peak_deflection, ".4g"):>10} m')
    lines.append(f'  RMS current              {_fmt_fixed(r.rms_current, ".4g"):>10} A')
    lines = [line.rstrip() for line in lines]
    return '\n'.join(line if len(line) <= width or '\x1b' in line else line[:width]
                     for line in lines) + '\n'


def model_from_bag(path: Any, window: float = 10.0,
                   topics: Iterable[str] = TOPICS) -> tuple[TopModel, float]:
    """Feed a recorded bag into a model in log-time order; return it and the bag's end
    time [s] (the ``now`` of its last snapshot)."""
    from mre_control.bag.reader import read_bag
    data = read_bag(path, topics=list(topics))
    model = TopModel(window, source=f'bag {path}')
    events = []
    for topic, td in data.items():
        for log_ns, msg in zip(td.log_ns.tolist(), td.messages):
            events.append((log_ns, topic, msg))
    events.sort(key=lambda e: e[0])
    for log_ns, topic, msg in events:
        model.add(topic, msg, log_ns / 1e9)
    end = events[-1][0] / 1e9 if events else 0.0
    return model, end
