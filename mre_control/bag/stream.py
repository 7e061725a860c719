"""A run's samples lined up on the state samples as they arrive, written out as
timeseries.csv at once, with the run's metrics and summary kept as running figures:
what ``mre run`` holds does not grow with the run's length.

:class:`RowAssembler` takes messages topic by topic (the run monitor's subscriptions, or
a bag streamed after the run) and keeps the rows of the last ``horizon`` sample periods
in a ring of fixed size; a row leaves the ring, complete or not, once the state is
``horizon`` periods further (or at :meth:`RowAssembler.finish`), and goes to a
:class:`TimeseriesWriter`, which writes it to the CSV file, adds it to the
:class:`~mre_control.core.running.RunningMetrics` and counts what it lacked. The rules
are :func:`mre_control.bag.samples.align_samples`'s: one row per state stamp, ``t = k
dt`` counted from the first state sample, the first message of a stamp counts, NaN where
a sample's message is missing; a message later than the horizon counts as missing.

A disk that fills up stops the file (:attr:`TimeseriesWriter.error`, the rows written
so far stay), not the figures: the metrics and the summary still see every row.
"""
from __future__ import annotations

import io
import math
import os
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from mre_control.core.running import RunningMetrics

from .samples import ESTIMATE_COLUMNS, TOPIC_COLUMNS, series_columns

ROW_COLUMNS_EXTRA = ('applied_current',)
"""Columns of a row beyond ``simulation.COLUMNS``: the current the plant held over the
period before the sample (from the state; in the summary, not in the CSV)."""
COMPLETE_KEYS = ('t', 'xs', 'xu', 'acc_s', 'force_cmd', 'current')
"""A row counts for the metrics only with all of these (as ``mre run`` always did)."""
HORIZON_S = 5.0
"""How long a row waits for its messages [s of the run's sample clock]."""
FLUSH_ROWS = 1000
"""Rows formatted and written (and added to the metrics) at a time."""


def row_columns(rig: bool = False) -> tuple[str, ...]:
    """The columns of an assembled row: ``simulation.COLUMNS``, with ``rig`` (a run with
    rig sensors) the estimate's :data:`~mre_control.bag.samples.ESTIMATE_COLUMNS`, then
    :data:`ROW_COLUMNS_EXTRA`."""
    return csv_columns(rig) + ROW_COLUMNS_EXTRA


def csv_columns(rig: bool = False) -> tuple[str, ...]:
    """The columns of timeseries.csv: ``simulation.COLUMNS``, with ``rig`` the estimate
    beside the truth (as ``mre simulate --sensors`` writes them)."""
    return series_columns() + (ESTIMATE_COLUMNS if rig else ())


class TimeseriesWriter:
    """Writes assembled rows to ``path`` (CSV: ``simulation.COLUMNS``, the values as
    ``repr(float)``, as ``mre simulate`` writes them) and keeps the run's figures.

    Parameters
    ----------
    path : path-like or None
        The CSV file (replaced); None: figures only.
    rate_hz : float
        Sample rate of the run [Hz] (the grid of ``t``).
    stamps : bool
        A part to merge later (:func:`read_part`): each row's state stamp [ns since
        the epoch] first (``stamp_ns``), then every column of :func:`row_columns`.
    opener : callable
        ``opener(path)`` -> a binary file object (tests inject a failing one).
    rig : bool
        A run with rig sensors: the rows carry the estimate (/mre/state) beside the
        truth, and a sample without it counts as missing; otherwise there is none.
    """

    def __init__(self, path: os.PathLike | str | None, rate_hz: float,
                 stamps: bool = False,
                 opener: Callable[[Path], Any] | None = None, rig: bool = False):
        COLUMNS = csv_columns(rig)
        self.path = None if path is None else Path(path)
        self.rate_hz = float(rate_hz)
        self.dt_ns = int(round(1e9 / self.rate_hz))
        self.dt = 1.0 / self.rate_hz
        self.rig = rig
        self.columns = row_columns(rig)
        self.csv_columns = COLUMNS
        self._csv_idx = [self.columns.index(c) for c in COLUMNS]
        self._complete_idx = [self.columns.index(c) for c in COMPLETE_KEYS]
        self._key_idx = {k: self.columns.index(names[0]) for k, names in TOPIC_COLUMNS.items()
                         if names[0] in self.columns}
        self._applied = self.columns.index('applied_current')
        self.stamps = stamps
        self.metrics = RunningMetrics()
        self.samples = 0
        self.complete = 0
        self.missing = {k: 0 for k in TOPIC_COLUMNS
                        if k != 'state' and (rig or k != 'estimate')}
        self.t0: int | None = None
        self.last_stamp: int | None = None
        self._applied_max = -math.inf
        self._applied_sq = 0.0
        self.rows_written = 0
        self.error: OSError | None = None
        self._fh: Any = None
        self._buf: list[np.ndarray] = []
        self._buf_stamps: list[int] = []
        if self.path is not None:
            try:
                self._fh = (opener or _open)(self.path)
                head = ['stamp_ns', *self.columns] if stamps else list(COLUMNS)
                self._fh.write((','.join(head) + '\r\n').encode())
            except OSError as exc:
                self._failed(exc)

    def add(self, stamp_ns: int, row: np.ndarray) -> None:
        """One assembled row (values in :func:`row_columns` order, NaN where missing;
        ``t`` is set here) of state stamp ``stamp_ns`` [ns], after every earlier one."""
        if self.t0 is None:
            self.t0 = stamp_ns
        row[0] = round((stamp_ns - self.t0) / self.dt_ns) * self.dt
        self.last_stamp = stamp_ns
        self._buf.append(row)
        self._buf_stamps.append(stamp_ns)
        if len(self._buf) >= FLUSH_ROWS:
            self.flush()

    def flush(self) -> None:
        """Write the buffered rows and add them to the figures."""
        if not self._buf:
            return
        block = np.vstack(self._buf)
        stamps, self._buf, self._buf_stamps = self._buf_stamps, [], []
        n = block.shape[0]
        self.samples += n
        for key, i in self._key_idx.items():
            if key in self.missing:
                self.missing[key] += int(np.count_nonzero(np.isnan(block[:, i])))
        applied = block[:, self._applied]
        self._applied_max = max(self._applied_max, float(np.max(applied)))
        self._applied_sq += float(np.dot(applied, applied))
        ok = np.all(np.isfinite(block[:, self._complete_idx]), axis=1)
        good = block[ok]
        self.complete += int(good.shape[0])
        c = self.columns
        self.metrics.add({name: good[:, c.index(name)]
                          for name in ('t', 'xs', 'xu', 'acc_s', 'force_cmd', 'current')})
        if self._fh is None:
            return
        out = io.StringIO()
        csv_rows = (block if self.stamps else block[:, self._csv_idx]).tolist()
        if self.stamps:
            for s, r in zip(stamps, csv_rows):
                out.write(f'{s},' + ','.join(map(repr, r)) + '\r\n')
        else:
            for r in csv_rows:
                out.write(','.join(map(repr, r)) + '\r\n')
        try:
            self._fh.write(out.getvalue().encode())
            self._fh.flush()
            self.rows_written += n
        except OSError as exc:
            self._failed(exc)

    def _failed(self, exc: OSError) -> None:
        self.error = exc
        fh, self._fh = self._fh, None
        if fh is not None:
            try:
                fh.close()
            except OSError:
                pass

    def close(self) -> None:
        """Write what is buffered and close the file (the figures stay)."""
        self.flush()
        if self._fh is not None:
            try:
                self._fh.close()
            except OSError as exc:
                self._failed(exc)
            self._fh = None

    def summary(self) -> dict[str, Any]:
        """What ``align_samples`` summarised: samples, state gaps, missing per topic,
        the applied current's max and RMS [A]; and the complete rows."""
        n = self.samples
        gaps = (round((self.last_stamp - self.t0) / self.dt_ns) + 1 - n
                if n and self.t0 is not None and self.last_stamp is not None else 0)
        return {'samples': n, 'state_gaps': int(gaps), 'missing': dict(self.missing),
                'applied_current_max': self._applied_max if n else math.nan,
                'applied_current_rms': math.sqrt(self._applied_sq / n) if n else math.nan,
                'complete_samples': self.complete}


def _open(path: Path) -> Any:
    return open(path, 'wb', buffering=1 << 16)


class RowAssembler:
    """Lines messages up on the state samples in a ring of ``horizon`` rows and hands
    each finished row to ``sink.add(stamp_ns, row)`` in stamp order (see the module
    doc). ``add(key, stamp_ns, values)`` takes a message of a key of
    :data:`~mre_control.bag.samples.TOPIC_COLUMNS`, its values in that order. The row
    has the columns of the sink (``sink.columns``, :func:`row_columns`): a key without
    columns there (the estimate of a run without rig sensors) is left out."""

    def __init__(self, rate_hz: float, sink: Any, horizon_s: float = HORIZON_S):
        self.sink = sink
        self.dt_ns = int(round(1e9 / float(rate_hz)))
        self.horizon = max(int(math.ceil(horizon_s * float(rate_hz))), 16)
        self.size = 2 * self.horizon
        cols = tuple(getattr(sink, 'columns', row_columns()))
        self._ncols = len(cols)
        self._idx = {k: [cols.index(n) if n in cols else -1 for n in names]
                     for k, names in TOPIC_COLUMNS.items()}
        self._vals = np.full((self.size, self._ncols), math.nan)
        self._stamp = np.full(self.size, -1, dtype=np.int64)
        self._have = [0] * self.size                 # keys present (bit per key)
        self._bit = {k: 1 << i for i, k in enumerate(TOPIC_COLUMNS)}
        self._early: dict[int, list[tuple[str, Sequence[float]]]] = {}
        self.next_k: int | None = None    # the next row to hand on (sample index)
        self.newest_k = -1           # the newest state sample
        self.late = 0                # messages after their row had gone
        self.messages = 0

    def _k(self, stamp_ns: int) -> int:
        """The sample index of a stamp on the grid of the period (nearest)."""
        return (stamp_ns + self.dt_ns // 2) // self.dt_ns

    def add(self, key: str, stamp_ns: int, values: Sequence[float]) -> None:
        self.messages += 1
        if key == 'state':
            self._state(stamp_ns, values)
            return
        if self.next_k is None:
            self._keep_early(key, stamp_ns, values)
            return
        k = self._k(stamp_ns)
        if k < self.next_k:
            self.late += 1
            return
        slot = k % self.size
        if self._stamp[slot] == stamp_ns:
            self._put(slot, key, values)
        elif k < self.next_k + self.size:
            self._keep_early(key, stamp_ns, values)

    def _keep_early(self, key: str, stamp_ns: int, values: Sequence[float]) -> None:
        """A message before its state sample: kept until that comes (or is given up)."""
        got = self._early.setdefault(stamp_ns, [])
        got.append((key, tuple(values)))
        if len(self._early) > self.size:      # state samples that never come: the
            del self._early[next(iter(self._early))]     # oldest kept goes first

    def _put(self, slot: int, key: str, values: Sequence[float]) -> None:
        bit = self._bit[key]
        if self._have[slot] & bit:
            return                            # the first message of a stamp counts
        self._have[slot] |= bit
        row = self._vals[slot]
        for i, v in zip(self._idx[key], values):
            if i >= 0:
                row[i] = v

    def _state(self, stamp_ns: int, values: Sequence[float]) -> None:
        k = self._k(stamp_ns)
        if self.next_k is None:
            # the first state sample to arrive need not be the first of the run
            # (messages from separate queues): the rows before it wait as well
            self.next_k = k - self.horizon // 2
        if k < self.next_k:
            self.late += 1
            return
        if k >= self.next_k + self.size:
            self._emit_until(k - self.size + 1)
        slot = k % self.size
        if self._stamp[slot] != -1:
            return                            # a repeated stamp: the first counts
        self._stamp[slot] = stamp_ns
        self._put(slot, 'state', values)
        early = self._early.pop(stamp_ns, None)
        if early:
            for key, vals in early:
                self._put(slot, key, vals)
        if k > self.newest_k:
            self.newest_k = k
            if k - self.next_k >= self.horizon:
                self._emit_until(k - self.horizon + 1)

    def _emit_until(self, stop_k: int) -> None:
        """Hand on the rows before sample ``stop_k``."""
        if self.next_k is None:
            return
        sink = self.sink
        for k in range(self.next_k, stop_k):
            slot = k % self.size
            stamp = int(self._stamp[slot])
            if stamp != -1:
                sink.add(stamp, self._vals[slot].copy())
                self._vals[slot] = math.nan
                self._stamp[slot] = -1
                self._have[slot] = 0
        before, self.next_k = self.next_k, max(self.next_k, stop_k)
        if self._early and (self.next_k >> 6) != (before >> 6):    # every 64 samples
            floor = self.next_k * self.dt_ns - self.dt_ns // 2
            for s in [s for s in self._early if s < floor]:
                del self._early[s]

    def finish(self) -> None:
        """Hand on every row still held (the end of the run)."""
        self._emit_until(self.newest_k + 1)


def feed(assembler: RowAssembler, messages: Iterable[tuple[str, int, Sequence[float]]]
         ) -> None:
    """``assembler.add`` for each ``(key, stamp_ns, values)``."""
    add = assembler.add
    for key, stamp, values in messages:
        add(key, stamp, values)


def read_part(path: os.PathLike | str, rig: bool = False
              ) -> Iterable[tuple[int, np.ndarray]]:
    """The rows of a part written with ``stamps=True``: ``(stamp_ns, row)``, the row in
    :func:`row_columns` (``rig``) order. A torn last line (the writer was stopped) is
    left out."""
    n = len(row_columns(rig))
    with open(path, newline='') as fh:
        fh.readline()
        for line in fh:
            fields = line.rstrip('\r\n').split(',')
            if len(fields) != n + 1:
                continue
            try:
                yield int(fields[0]), np.array([float(x) for x in fields[1:]])
            except ValueError:
                continue
