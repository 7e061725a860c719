"""BagWriter: write into tmp_path, reopen with two independent readers, check contents,
counts, timestamps and every metadata field (after rosbag2_py's sequential writer tests)."""
from __future__ import annotations

import time

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Reader as Rosbag2Reader
import yaml

from mre_control.bag import BagWriter, read_metadata, repair_bag, schemas, suite
from mre_control.bag.reader import iter_raw, read_bag


def _write_sample_bag(path, n=300, compression='none', **kwargs):
    """Three topics at 1 kHz, 1 kHz and 100 Hz; returns {topic: [(log, pub, bytes)]}."""
    writer = BagWriter(path, compression=compression, custom_data={'run': 'unit'}, **kwargs)
    writer.add_topic(suite.STATE, suite.JOINT_STATE,
                     offered_qos_profiles=[suite.TOPICS[suite.STATE][1]])
    writer.add_topic(suite.FORCE, suite.WRENCH, offered_qos_profiles=[schemas.RELIABLE_QOS])
    writer.add_topic(suite.DIAGNOSTICS, suite.DIAG)
    sent: dict[str, list] = {suite.STATE: [], suite.FORCE: [], suite.DIAGNOSTICS: []}
    t0 = 1_700_000_000_000_000_000
    for k in range(n):
        stamp = t0 + k * 1_000_000
        state = suite.serialize(suite.joint_state(stamp, suite.STATE_NAMES, [k, 0, 0, 0],
                                                  [0, 0, 0, 0], [0, 0, 0, 1.5]),
                                suite.JOINT_STATE)
        force = suite.serialize(suite.wrench_z(stamp, 0.5 * k), suite.WRENCH)
        writer.write(suite.STATE, state, stamp + 100, publish_time=stamp + 50, sequence=k)
        sent[suite.STATE].append((stamp + 100, stamp + 50, state))
        writer.write(suite.FORCE, force, stamp + 200)
        sent[suite.FORCE].append((stamp + 200, stamp + 200, force))
        if k % 10 == 0:
            diag = suite.serialize(suite.diagnostic_array(stamp, [('n', 'ok', {'k': k})]),
                                   suite.DIAG)
            writer.write(suite.DIAGNOSTICS, diag, stamp + 300)
            sent[suite.DIAGNOSTICS].append((stamp + 300, stamp + 300, diag))
    info = writer.close()
    return sent, info


def test_round_trip_contents_and_metadata(tmp_path):
    path = tmp_path / 'bag'
    sent, info = _write_sample_bag(path)
    meta = read_metadata(path)
    assert meta == info
    assert meta['version'] == 9
    assert meta['storage_identifier'] == 'mcap'
    assert meta['ros_distro'] == 'jazzy'
    assert meta['relative_file_paths'] == ['bag_0.mcap']
    assert meta['compression_format'] == '' and meta['compression_mode'] == ''
    assert meta['custom_data'] == {'run': 'unit'}
    total = sum(len(v) for v in sent.values())
    assert meta['message_count'] == total == 630
    first = min(m[0] for v in sent.values() for m in v)
    last = max(m[0] for v in sent.values() for m in v)
    assert meta['starting_time'] == {'nanoseconds_since_epoch': first}
    assert meta['duration'] == {'nanoseconds': last - first}
    assert meta['files'] == [{'path': 'bag_0.mcap',
                              'starting_time': {'nanoseconds_since_epoch': first},
                              'duration': {'nanoseconds': last - first},
                              'message_count': total}]
    topics = {t['topic_metadata']['name']: t for t in meta['topics_with_message_count']}
    assert list(topics) == [suite.STATE, suite.FORCE, suite.DIAGNOSTICS]
    for name, msgs in sent.items():
        assert topics[name]['message_count'] == len(msgs)
        tm = topics[name]['topic_metadata']
        assert tm['serialization_format'] == 'cdr'
        assert tm['type_description_hash'] == schemas.type_hash(tm['type'])
        assert tm['type_description_hash'].startswith('RIHS01_')
    state_qos = topics[suite.STATE]['topic_metadata']['offered_qos_profiles']
    assert state_qos == [suite.TOPICS[suite.STATE][1]]
    assert state_qos[0]['reliability'] == 'best_effort'
    assert state_qos[0]['deadline'] == {'sec': 9223372036, 'nsec': 854775807}
    assert topics[suite.DIAGNOSTICS]['topic_metadata']['offered_qos_profiles'] == []

    # Independent reader 1: mcap + mcap_ros2 (decodes from the embedded schemas only).
    with open(path / 'bag_0.mcap', 'rb') as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == 'ros2'
        summary = reader.get_summary()
        assert summary.statistics.message_count == total
        names = {s.name: s for s in summary.schemas.values()}
        assert set(names) == {suite.JOINT_STATE, suite.WRENCH, suite.DIAG}
        assert all(s.encoding == 'ros2msg' for s in names.values())
        assert names[suite.JOINT_STATE].data.decode().count('\nMSG: ') == 2
        for ch in summary.channels.values():
            assert ch.message_encoding == 'cdr'
            assert yaml.safe_load(ch.metadata['offered_qos_profiles'] or '[]') == \
                topics[ch.topic]['topic_metadata']['offered_qos_profiles']
            assert ch.metadata['topic_type_hash'] == schemas.type_hash(
                summary.schemas[ch.schema_id].name)
        got: dict[str, list] = {k: [] for k in sent}
        for _, channel, message, decoded in reader.iter_decoded_messages():
            got[channel.topic].append((message.log_time, message.publish_time, message.data))
            if channel.topic == suite.STATE:
                assert decoded.name == list(suite.STATE_NAMES)
                assert decoded.position[0] == message.sequence
        assert got == sent
        records = {m.name: m.metadata for m in reader.iter_metadata()}
        stored = yaml.safe_load(records['rosbag2']['serialized_metadata'])
        assert stored['message_count'] == total and stored['ros_distro'] == 'jazzy'

    # Independent reader 2: rosbags (reads metadata.yaml and the MCAP).
    with Rosbag2Reader(path) as rb:
        assert rb.message_count == total
        assert rb.duration == last - first + 1
    with AnyReader([path], default_typestore=schemas.typestore()) as reader:
        assert {c.topic: c.msgcount for c in reader.connections} == \
            {k: len(v) for k, v in sent.items()}
        for conn, log_ns, raw in reader.messages():
            reader.deserialize(raw, conn.msgtype)
    data = read_bag(path, raw=True)
    for topic, msgs in sent.items():
        assert data[topic].raw == [m[2] for m in msgs]
        np.testing.assert_array_equal(data[topic].log_ns, [m[0] for m in msgs])
    streamed = list(iter_raw(path))
    assert [m[2] for m in streamed if m[1] == suite.FORCE] == [m[2] for m in sent[suite.FORCE]]
    assert len(streamed) == total


@pytest.mark.parametrize('compression', ['zstd', 'lz4'])
def test_chunk_compression_reads_back(tmp_path, compression):
    path = tmp_path / 'bag'
    sent, _ = _write_sample_bag(path, compression=compression)
    plain = tmp_path / 'plain'
    _write_sample_bag(plain)
    with open(path / 'bag_0.mcap', 'rb') as fh:
        summary = make_reader(fh).get_summary()
        assert {c.compression for c in summary.chunk_indexes} == {compression}
    assert (path / 'bag_0.mcap').stat().st_size < 0.5 * (plain / 'plain_0.mcap').stat().st_size
    data = read_bag(path, raw=True)
    assert all(data[t].raw == [m[2] for m in sent[t]] for t in sent)


def test_split_by_size(tmp_path):
    path = tmp_path / 'bag'
    sent, info = _write_sample_bag(path, n=1000, chunk_size=16 * 1024,
                                   max_bag_size=64 * 1024)
    files = info['relative_file_paths']
    assert len(files) >= 4
    assert files == [f'bag_{i}.mcap' for i in range(len(files))]
    for name in files[:-1]:
        # a file may exceed the limit by at most the open chunk when it was split
        assert (path / name).stat().st_size < 64 * 1024 + 16 * 1024 + 4096
    assert sum(f['message_count'] for f in info['files']) == info['message_count'] == 2100
    starts = [f['starting_time']['nanoseconds_since_epoch'] for f in info['files']]
    assert starts == sorted(starts)
    data = read_bag(path, raw=True)
    assert all(data[t].raw == [m[2] for m in sent[t]] for t in sent)
    assert not repair_bag(path, write=False).changed


def test_split_by_duration(tmp_path):
    path = tmp_path / 'bag'
    sent, info = _write_sample_bag(path, n=1000, max_bag_duration=0.25)
    assert len(info['files']) == 4          # 1 s of data in 0.25 s files
    for f in info['files']:
        assert f['duration']['nanoseconds'] <= 250_000_000
    with AnyReader([path], default_typestore=schemas.typestore()) as reader:
        assert sum(1 for _ in reader.messages()) == info['message_count']
    assert [m[2] for m in iter_raw(path) if m[1] == suite.STATE] == \
        [m[2] for m in sent[suite.STATE]]


def test_flush_interval_bounds_what_a_crash_loses(tmp_path):
    writer = BagWriter(tmp_path / 'bag', flush_interval=0.05)
    writer.add_topic('/counter', 'std_msgs/msg/UInt32')
    empty = writer.current_file.stat().st_size
    writer.write('/counter', b'\x00\x01\x00\x00\x07\x00\x00\x00', 1)
    assert writer.current_file.stat().st_size == empty      # still in the open chunk
    time.sleep(0.06)
    writer.tick()
    assert writer.current_file.stat().st_size > empty       # the chunk reached the OS
    writer.close()


def test_refuses_existing_bag_unless_appending(tmp_path):
    path = tmp_path / 'bag'
    sent, first = _write_sample_bag(path, n=100)
    with pytest.raises(FileExistsError):
        BagWriter(path)
    writer = BagWriter(path, append=True, custom_data={'second': 'yes'})
    assert writer.repaired is not None and not writer.repaired.changed
    writer.write(suite.STATE, sent[suite.STATE][0][2], first['starting_time'][
        'nanoseconds_since_epoch'] + 10**9)
    info = writer.close()
    assert info['relative_file_paths'] == ['bag_0.mcap', 'bag_1.mcap']
    assert info['message_count'] == first['message_count'] + 1
    assert info['custom_data'] == {'run': 'unit', 'second': 'yes'}
    counts = {t['topic_metadata']['name']: t['message_count']
              for t in info['topics_with_message_count']}
    assert counts[suite.STATE] == 101
    with AnyReader([path], default_typestore=schemas.typestore()) as reader:
        assert sum(1 for _ in reader.messages()) == info['message_count']


def test_rejects_bad_options(tmp_path):
    with pytest.raises(ValueError, match='compression'):
        BagWriter(tmp_path / 'a', compression='gzip')
    with pytest.raises(ValueError, match='chunk_size'):
        BagWriter(tmp_path / 'b', chunk_size=10)
    writer = BagWriter(tmp_path / 'c')
    writer.add_topic('/x', 'std_msgs/msg/UInt32')
    with pytest.raises(ValueError, match='already recorded'):
        writer.add_topic('/x', 'std_msgs/msg/Float64')
    writer.close()
    with pytest.raises(ValueError, match='closed'):
        writer.write('/x', b'\x00\x01\x00\x00\x00\x00\x00\x00', 0)


@pytest.mark.parametrize('compression', ['none', 'zstd'])
def test_fast_chunk_builder_writes_the_bytes_mcap_writes(compression):
    """The writer's chunk builder (one pack per message record and per message index)
    gives the very bytes of mcap's own: several channels, out-of-order log times,
    chunks closed by size and by an explicit flush."""
    import io

    from mcap.writer import Writer

    from mre_control.bag.files import COMPRESSION
    from mre_control.bag.writer import _ChunkBuilder, _fast_chunks

    def write(fast: bool) -> bytes:
        out = io.BytesIO()
        w = Writer(out, chunk_size=4096, compression=COMPRESSION[compression])
        if fast:
            assert isinstance(_fast_chunks(w)._Writer__chunk_builder, _ChunkBuilder)
        w.start(profile='ros2', library='test')
        schema = w.register_schema('pkg/msg/T', 'ros2msg', b'int32 x')
        channels = [w.register_channel(f'/t{i}', 'cdr', schema) for i in range(3)]
        rng = np.random.default_rng(7)
        for k in range(2000):
            data = rng.integers(0, 256, int(rng.integers(0, 300)), dtype=np.uint8).tobytes()
            log = 10_000_000 + 1_000_000 * k + int(rng.integers(-5_000_000, 5_000_000))
            w.add_message(channels[k % 3], log, data, log - 7, sequence=k)
            if k == 1234:
                w.flush()
        w.finish()
        return out.getvalue()

    stock, fast = write(False), write(True)
    assert len(stock) > 100_000
    assert fast == stock


def test_the_closing_reserve_bounds_the_metadata_without_dumping_it(tmp_path):
    """add_topic adds a bound of the topic's metadata to the room kept for closing the
    file (not a dump of the whole metadata each time, which stalled an in-process
    recorder's loop for milliseconds a topic); the bound holds for every count."""
    qos = dict(history='keep_last', depth=100, reliability='reliable', durability='volatile',
               deadline={'sec': 9, 'nsec': 0}, lifespan={'sec': 9, 'nsec': 0},
               liveliness='automatic', liveliness_lease_duration={'sec': 9, 'nsec': 0},
               avoid_ros_namespace_conventions=False)
    w = BagWriter(tmp_path / 'bag', custom_data={'note': 'x' * 300})
    for i in range(12):
        profiles = [dict(qos, depth=i + 1)] * (i % 3)       # none, one or two offers
        w.add_topic(f'/topic/with/a/long/name/{i}' * (1 + i % 2), 'sensor_msgs/msg/JointState',
                    offered_qos_profiles=profiles, type_description_hash='RIHS01_' + 'a' * 64)
        assert w._file.extra_reserve >= w._closing_bytes()
    for i in range(12):
        w.write(next(iter(w.topics)), b'\0' * 16, 10**18 + i)
    w._file.info.message_count = 10**19 - 1                   # the widest count
    assert w._file.extra_reserve >= w._closing_bytes()
    w.close()


def test_qos_yaml_is_cached_by_value():
    a = [{'history': 'keep_last', 'depth': 10}]
    assert schemas.qos_yaml(a) == '- history: keep_last\n  depth: 10'
    assert schemas.qos_yaml([dict(a[0])]) is schemas.qos_yaml(a)
    assert schemas.qos_yaml([{'history': 'keep_last', 'depth': 11}]).endswith('depth: 11')
    assert schemas.qos_yaml([]) == ''
