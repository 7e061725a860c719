"""mre_control.bag.stream: rows assembled as messages arrive, written out at once,
with bounded memory; the batch alignment (align_samples) is the oracle."""
from __future__ import annotations

import errno
import io
import math
import tracemalloc

import numpy as np
import pytest

from mre_control.bag.samples import (
    ESTIMATE_COLUMNS,
    TOPIC_COLUMNS,
    SampleStore,
    align_samples,
)
from mre_control.bag.stream import RowAssembler, TimeseriesWriter, feed, read_part
from mre_sim.simulation import COLUMNS

RATE = 1000.0
DT_NS = 1_000_000
T0 = 1_700_000_000_000_000_000


def _messages(n: int, rng: np.random.Generator, lose: float = 0.05, rig: bool = False):
    """Every topic of samples 0..n-1 (sample 3 never published; the estimate only with
    ``rig``), each message lost with probability ``lose``, each value distinct, a few
    state samples repeated."""
    out = []
    for k in range(n):
        if k == 3:
            continue
        stamp = T0 + k * DT_NS
        for key, names in TOPIC_COLUMNS.items():
            if key == 'estimate' and not rig:
                continue
            if key != 'state' and rng.random() < lose:
                continue
            out.append((key, stamp, [k + 0.001 * i for i in range(len(names))]))
            if key == 'state' and k % 97 == 5:       # a lockstep re-send: first counts
                out.append((key, stamp, [-1.0] * len(names)))
    return out


def _shuffled(msgs, rng, window: int = 40):
    """Messages out of order within ``window`` positions (topics from separate queues)."""
    keys = np.arange(len(msgs)) + rng.uniform(0, window, len(msgs))
    return [msgs[i] for i in np.argsort(keys, kind='stable')]


def _csv(path, columns=COLUMNS) -> dict[str, np.ndarray]:
    with open(path) as fh:
        assert fh.readline().strip().split(',') == list(columns)
    table = np.loadtxt(path, delimiter=',', skiprows=1, ndmin=2)
    return {c: table[:, i] for i, c in enumerate(columns)}


@pytest.mark.parametrize('rig', [False, True])
def test_streamed_rows_equal_the_batch_alignment(tmp_path, rig):
    # rig: the estimate (/mre/state of a run with rig sensors) is a topic of the rows
    # and counts as missing where absent; without, there is none and nothing misses it
    rng = np.random.default_rng(7)
    msgs = _shuffled(_messages(3000, rng, rig=rig), rng)
    store = SampleStore()
    for key, stamp, row in msgs:
        store.add(key, stamp, row)
    want, want_summary = align_samples(store, RATE)
    writer = TimeseriesWriter(tmp_path / 'ts.csv', RATE, rig=rig)
    assembler = RowAssembler(RATE, writer, horizon_s=0.2)
    feed(assembler, msgs)
    assembler.finish()
    writer.close()
    columns = COLUMNS + (ESTIMATE_COLUMNS if rig else ())
    got = _csv(tmp_path / 'ts.csv', columns)
    for c in columns:
        np.testing.assert_array_equal(got[c], want[c], err_msg=c)
    summary = writer.summary()
    assert summary.pop('complete_samples') == writer.metrics.samples
    # a sum of squares in blocks, not at once: a few ulp
    np.testing.assert_allclose(summary.pop('applied_current_rms'),
                               want_summary.pop('applied_current_rms'), rtol=1e-13)
    assert summary == want_summary
    assert ('estimate' in summary['missing']) is rig
    if rig:
        assert summary['missing']['estimate'] > 0
    assert want_summary['state_gaps'] == 1 and want_summary['missing']['force'] > 0


def test_a_message_later_than_the_horizon_counts_as_missing():
    writer = TimeseriesWriter(None, RATE)
    assembler = RowAssembler(RATE, writer, horizon_s=0.05)       # 50 samples
    for k in range(200):
        assembler.add('state', T0 + k * DT_NS, [0.0] * 6)
    assembler.add('force', T0 + 10 * DT_NS, (1.0,))     # its row has gone
    assembler.add('force', T0 + 190 * DT_NS, (2.0,))    # its row is still held
    assembler.finish()
    writer.flush()
    assert assembler.late == 1
    assert writer.summary()['missing']['force'] == 199


def test_messages_before_their_state_sample_are_kept_for_it(tmp_path):
    writer = TimeseriesWriter(tmp_path / 'ts.csv', RATE)
    assembler = RowAssembler(RATE, writer)
    assembler.add('state', T0, [0.0] * 6)
    assembler.add('force', T0 + DT_NS, (5.0,))          # before the state of sample 1
    assembler.add('state', T0 + DT_NS, [1.0] * 6)
    assembler.finish()
    writer.close()
    np.testing.assert_array_equal(_csv(tmp_path / 'ts.csv')['force_cmd'], [math.nan, 5.0])


def _peak_bytes(n: int) -> int:
    writer = TimeseriesWriter(None, RATE)
    assembler = RowAssembler(RATE, writer, horizon_s=0.5)
    row6, row1 = [0.1] * 6, (0.2,)
    tracemalloc.start()
    for k in range(n):
        stamp = T0 + k * DT_NS
        assembler.add('state', stamp, row6)
        assembler.add('force', stamp, row1)
        assembler.add('current', stamp, row1)
        if k % 10 != 0:                    # a topic that lost a tenth: early entries
            assembler.add('accel', stamp + DT_NS, row1)
    assembler.finish()
    writer.flush()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert writer.samples == n
    return peak


def test_memory_does_not_grow_with_the_run():
    """Five times the samples, the same peak (within 200 kB: one flush block)."""
    short, long = _peak_bytes(20_000), _peak_bytes(100_000)
    assert long - short < 200_000, (short, long)


class _FullDisk(io.RawIOBase):
    """A file that takes ``room`` bytes, then fails as a full disk does."""

    def __init__(self, room: int):
        self.room, self.data = room, bytearray()

    def writable(self) -> bool:
        return True

    def write(self, b) -> int:
        if len(self.data) + len(b) > self.room:
            raise OSError(errno.ENOSPC, 'No space left on device')
        self.data += b
        return len(b)


def test_a_full_disk_stops_the_file_not_the_figures(tmp_path):
    disk = _FullDisk(room=300_000)
    writer = TimeseriesWriter(tmp_path / 'ts.csv', RATE, opener=lambda path: disk)
    assembler = RowAssembler(RATE, writer)
    rng = np.random.default_rng(3)
    msgs = _messages(5000, rng, lose=0.0)
    feed(assembler, msgs)
    assembler.finish()
    writer.close()
    assert writer.error is not None and writer.error.errno == errno.ENOSPC
    assert 0 < writer.rows_written < writer.samples == 4999
    assert writer.metrics.samples == 4999           # every row still counted
    lines = bytes(disk.data).decode().splitlines()
    assert len(lines) == 1 + writer.rows_written    # header + whole rows only


def test_a_part_reads_back_with_its_stamps(tmp_path):
    writer = TimeseriesWriter(tmp_path / 'part.csv', RATE, stamps=True)
    assembler = RowAssembler(RATE, writer)
    feed(assembler, _messages(50, np.random.default_rng(0), lose=0.0))
    assembler.finish()
    writer.close()
    with open(tmp_path / 'part.csv', 'a') as fh:
        fh.write(f'{T0 + 60 * DT_NS},1.0,2.')                 # a torn last line
    rows = list(read_part(tmp_path / 'part.csv'))
    assert [s for s, _ in rows] == [T0 + k * DT_NS for k in range(50) if k != 3]
    xs = COLUMNS.index('xs')
    assert [r[xs] for _, r in rows][:4] == [0.0, 1.0, 2.0, 4.0]


@pytest.mark.parametrize('horizon_s', [0.016, 1.0])
def test_rows_leave_in_stamp_order(horizon_s):
    got = []

    class Sink:
        def add(self, stamp, row):
            got.append(stamp)
    assembler = RowAssembler(RATE, Sink(), horizon_s=horizon_s)
    rng = np.random.default_rng(5)
    for key, stamp, row in _shuffled(_messages(500, rng), rng, window=8):
        assembler.add(key, stamp, row)
    assembler.finish()
    assert got == sorted(got) and len(got) == len(set(got))
