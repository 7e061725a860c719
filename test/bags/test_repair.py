"""Repair after a real kill -9 of a writing process, and of files cut anywhere."""
from __future__ import annotations

import shutil
import signal
import sys
import time

from mcap.reader import make_reader
import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from mre_control.bag import BagWriter, read_metadata, repair_bag, scan_mcap
from mre_control.bag.metadata import METADATA_FILE
from mre_control.bag.reader import read_bag
from mre_control.bag.schemas import typestore
from mre_control.cli import main as mre_main


def _counter_values(path) -> list[int]:
    with AnyReader([path], default_typestore=typestore()) as reader:
        return [int(reader.deserialize(raw, conn.msgtype).data)
                for conn, _, raw in reader.messages()]


@pytest.mark.parametrize('compression', ['none', 'zstd'])
def test_repair_after_kill_9_of_a_writer(tmp_path, helpers, compression):
    bag = tmp_path / 'killed'
    proc = helpers.start([sys.executable, str(helpers.here / 'kill_writer.py'), str(bag),
                          '0.2', compression])
    flushed = 0
    deadline = time.monotonic() + 30
    while flushed < 20000 and time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        if line.startswith('flushed '):
            flushed = int(line.split()[1])
    proc.send_signal(signal.SIGKILL)          # a real kill -9, mid-write
    proc.wait(10)
    assert proc.returncode == -signal.SIGKILL
    assert flushed >= 20000, 'the writer did not get going'
    mcap = bag / 'killed_0.mcap'
    assert not scan_mcap(mcap).complete        # no summary, no footer
    with pytest.raises(Exception):
        with open(mcap, 'rb') as fh:          # what a plain reader makes of it
            make_reader(fh).get_summary()
    stale = read_metadata(bag)
    assert stale['message_count'] == 0         # written at open, never updated

    assert mre_main(['bag', 'repair', str(bag)]) == 0
    report = repair_bag(bag, write=False)
    assert not report.changed                  # the first repair left nothing to do
    meta = read_metadata(bag)
    values = _counter_values(bag)
    # every message flushed before the kill is back, in order, and nothing else
    assert len(values) >= flushed
    assert values == list(range(len(values)))
    assert meta['message_count'] == len(values)
    assert meta['topics_with_message_count'][0]['message_count'] == len(values)
    assert meta['files'][0]['message_count'] == len(values)
    assert meta['duration']['nanoseconds'] == (len(values) - 1) * 1_000_000
    with open(mcap, 'rb') as fh:
        summary = make_reader(fh).get_summary()
        assert summary.statistics.message_count == len(values)
        if compression != 'none':
            assert {c.compression for c in summary.chunk_indexes} == {compression}


def _complete_bag(tmp_path, n=2000):
    path = tmp_path / 'whole'
    writer = BagWriter(path, chunk_size=4096, custom_data={'keep': 'me'})
    writer.add_topic('/counter', 'std_msgs/msg/UInt32')
    for k in range(n):
        writer.write('/counter', b'\x00\x01\x00\x00' + k.to_bytes(4, 'little'), 10**9 + k)
    return path, writer.close()


def test_files_cut_anywhere_repair_to_a_prefix(tmp_path):
    whole, _ = _complete_bag(tmp_path)
    data = (whole / 'whole_0.mcap').read_bytes()
    rng = np.random.default_rng(4)
    cuts = sorted(set(rng.integers(8, len(data), 25).tolist()) | {8, 9, 100, len(data) - 1})
    previous = 0
    for cut in cuts:
        bag = tmp_path / f'cut{cut}'
        bag.mkdir()
        shutil.copy(whole / METADATA_FILE, bag / METADATA_FILE)
        (bag / 'whole_0.mcap').write_bytes(data[:cut])
        report = repair_bag(bag)
        values = _counter_values(bag) if report.metadata['message_count'] else []
        assert values == list(range(len(values)))
        assert report.metadata['message_count'] == len(values)
        assert len(values) >= previous           # more bytes never recover less
        previous = len(values)
        assert report.metadata['custom_data'] == {'keep': 'me'}
    assert previous > 1900                       # a cut in the summary loses nothing


def test_missing_metadata_is_rebuilt_identically(tmp_path):
    path, original = _complete_bag(tmp_path)
    (path / METADATA_FILE).unlink()
    report = repair_bag(path)
    assert report.metadata_was == 'missing'
    rebuilt = read_metadata(path)
    # custom_data comes back from the file's rosbag2 metadata record
    assert rebuilt == original


def test_dry_run_writes_nothing(tmp_path, capsys):
    path, _ = _complete_bag(tmp_path)
    data = (path / 'whole_0.mcap').read_bytes()
    (path / 'whole_0.mcap').write_bytes(data[:len(data) // 2])
    before = (path / METADATA_FILE).read_bytes()
    assert mre_main(['bag', 'repair', '--dry-run', str(path)]) == 0
    assert 'repair needed' in capsys.readouterr().out
    assert (path / METADATA_FILE).read_bytes() == before
    assert mre_main(['bag', 'repair', '--keep-original', str(path)]) == 0
    assert (path / 'whole_0.mcap.orig').stat().st_size == len(data) // 2
    assert read_bag(path)['/counter'].log_ns.size > 0
