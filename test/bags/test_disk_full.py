"""A full disk: the bag writer refuses the message it has no room for before writing
any of it and closes the file with everything before it (it opens without repair); the
recorder says so once, stops recording and reports it; and a real 3 MB tmpfs."""
from __future__ import annotations

import errno
import os
from pathlib import Path
import subprocess

import pytest

from mre_control.bag import read_metadata
from mre_control.bag.files import DiskFull, _Sink
from mre_control.bag.repair import needs_repair, scan_mcap
from mre_control.bag.writer import BagWriter

TOPIC, TYPE = '/mre/state', 'sensor_msgs/msg/JointState'


def _read_all(bag: Path) -> list[int]:
    from rosbags.highlevel import AnyReader

    from mre_control.bag.schemas import typestore
    with AnyReader([bag], default_typestore=typestore()) as reader:
        return [t for _, t, _ in reader.messages()]


def _fill(bag: Path, chunk_size: int = 64 * 1024, compression: str = 'none') -> int:
    """Write 300-byte messages, log time = 1 s + k ms, until the disk is full; close."""
    writer = BagWriter(bag, chunk_size=chunk_size, compression=compression)
    writer.add_topic(TOPIC, TYPE)
    n = 0
    with pytest.raises(DiskFull):
        while n < 10_000_000:
            writer.write(TOPIC, bytes(300), 1_000_000_000 + n * 1_000_000)
            n += 1
    assert writer.disk_full
    with pytest.raises(DiskFull):            # and it stays refused
        writer.write(TOPIC, bytes(300), 2_000_000_000)
    writer.close()
    return n


@pytest.fixture
def small_disk(monkeypatch):
    """A disk with room for ``room`` bytes of reservations per file (injected)."""
    room = {'bytes': 2_000_000}
    real = _Sink.reserve

    def reserve(self, end):
        return end <= room['bytes'] and real(self, end)
    monkeypatch.setattr(_Sink, 'reserve', reserve)
    return room


@pytest.mark.parametrize('compression', ['none', 'zstd'])
def test_the_message_without_room_is_refused_and_the_file_closes(tmp_path, small_disk,
                                                                compression):
    bag = tmp_path / 'bag'
    n = _fill(bag, compression=compression)
    files = sorted(bag.glob('*.mcap'))
    assert len(files) == 1 and scan_mcap(files[0]).complete
    assert not needs_repair(bag)
    assert os.path.getsize(files[0]) <= small_disk['bytes']       # within its room
    times = _read_all(bag)
    # everything written before the refusal, in order, nothing after it
    assert times == [1_000_000_000 + k * 1_000_000 for k in range(n)]
    assert read_metadata(bag)['message_count'] == n
    if compression == 'none':
        assert n * 300 > 0.9 * small_disk['bytes'] - 2 * 64 * 1024     # the room was used


def test_the_unused_reserve_is_given_back(tmp_path):
    writer = BagWriter(tmp_path / 'bag', chunk_size=64 * 1024)
    writer.add_topic(TOPIC, TYPE)
    for k in range(10):
        writer.write(TOPIC, bytes(300), 1_000_000_000 + k)
    path = writer.current_file
    writer.close()
    st = os.stat(path)
    assert st.st_blocks * 512 < st.st_size + 64 * 1024     # no megabyte reserve left


def test_a_file_system_that_cannot_reserve_fails_in_the_write(tmp_path, monkeypatch):
    """No fallocate: the write itself fails (an OSError, ENOSPC), as without the reserve."""
    import mre_control.bag.files as files

    monkeypatch.setattr(files, '_fallocate', lambda: None)
    writer = BagWriter(tmp_path / 'bag')
    assert not writer._file.sink.reserving
    writer.add_topic(TOPIC, TYPE)
    writer.write(TOPIC, bytes(300), 1)            # nothing reserved, nothing refused
    writer.close()


def _mount_tmpfs(where: Path, size: str) -> bool:
    where.mkdir(parents=True, exist_ok=True)
    done = subprocess.run(['mount', '-t', 'tmpfs', '-o', f'size={size}', 'tmpfs', str(where)],
                          capture_output=True)
    return done.returncode == 0


@pytest.fixture
def tmpfs_3m(tmp_path):
    where = tmp_path / 'small'
    if os.geteuid() != 0 or not _mount_tmpfs(where, '3m'):
        pytest.skip('mounting a tmpfs needs root (CAP_SYS_ADMIN)')
    yield where
    subprocess.run(['umount', str(where)], check=True)


def test_a_real_3_mb_tmpfs_fills_and_the_bag_opens_without_repair(tmpfs_3m):
    bag = tmpfs_3m / 'bag'
    n = _fill(bag)
    assert not needs_repair(bag)
    assert len(_read_all(bag)) == n == read_metadata(bag)['message_count']
    assert n * 300 > 2_000_000                    # most of the 3 MB holds messages


def test_disk_full_is_the_os_error_of_a_full_disk():
    from mre_control.bag.stream import disk_full
    assert disk_full(DiskFull(Path('x')))
    assert disk_full(OSError(errno.EDQUOT, 'quota'))
    assert not disk_full(OSError(errno.EACCES, 'denied'))


@pytest.mark.ros
def test_the_recorder_says_it_once_stops_and_reports_it(ros_context, executor, helpers,
                                                        tmp_path, small_disk):
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import JointState

    from mre_control.nodes.bag_recorder import BagRecorder
    small_disk['bytes'] = 400_000
    talker = Node('talker', context=ros_context)
    pub = talker.create_publisher(JointState, TOPIC, QoSProfile(depth=1000))
    diags = []
    talker.create_subscription(DiagnosticArray, '/diagnostics', diags.append, 10)
    executor.add_node(talker)
    rec = BagRecorder(context=ros_context, parameter_overrides=[
        Parameter('bag_path', value=str(tmp_path / 'bag')), Parameter('topics', value=[TOPIC]),
        Parameter('chunk_size', value=16 * 1024), Parameter('diagnostics_period', value=0.2)])
    errors = []
    log = rec.get_logger()
    real_error = log.error
    log.error = lambda text, **kw: (errors.append(text), real_error(text, **kw))
    executor.add_node(rec)
    assert helpers.spin_until(executor, lambda: pub.get_subscription_count() > 0, 10)
    helpers.spin_for(executor, 0.5)
    sent = 0
    while rec.disk_full is None and sent < 20_000:
        msg = JointState(name=['s'], position=[float(sent)], velocity=[0.0] * 50)
        msg.header.stamp.sec, msg.header.stamp.nanosec = 1, sent * 1000
        pub.publish(msg)
        sent += 1
        executor.spin_once(timeout_sec=0)
    assert rec.disk_full is not None, 'the disk never filled'
    for _ in range(200):                              # more after it: not recorded
        pub.publish(msg)
        executor.spin_once(timeout_sec=0)
    assert helpers.spin_until(executor, lambda: any(
        s.name.endswith('bag_recorder') and s.level == DiagnosticStatus.ERROR
        for d in diags for s in d.status), 5)
    status = next(s for d in reversed(diags) for s in d.status
                  if s.level == DiagnosticStatus.ERROR)
    values = {kv.key: kv.value for kv in status.values}
    assert values['disk_full'] == 'true' and int(values['not_recorded']) > 0
    assert status.message == rec.disk_full
    assert errors == [rec.disk_full]                          # said once
    assert rec.disk_full.startswith(f'disk full at {tmp_path / "bag"}')
    assert 'messages; the bag holds everything up to t=' in rec.disk_full
    assert rec.exit_code == 1
    stored = rec.writer.message_count
    rec.close()
    assert not needs_repair(tmp_path / 'bag')
    assert len(_read_all(tmp_path / 'bag')) == stored == read_metadata(tmp_path / 'bag')[
        'message_count']
