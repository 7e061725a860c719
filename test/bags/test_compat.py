"""Every bag in bags/ is a well-formed rosbag2 MCAP bag: it opens with rosbags' AnyReader
and with the mcap library plus mcap-ros2-support's decoder (an independent decoder),
every message decodes, schemas are ros2msg, stamps are monotonic."""
from __future__ import annotations

from collections import defaultdict
from pathlib import Path

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Reader as Rosbag2Reader

from mre_control.bag import mcap_files, read_metadata, repair_bag, suite
from mre_control.bag.schemas import typestore

BAGS_DIR = Path(__file__).resolve().parents[2] / 'bags'


def golden_bags() -> list[Path]:
    return sorted(p for p in BAGS_DIR.iterdir() if (p / 'metadata.yaml').is_file())


BAGS = golden_bags()
IDS = [p.name for p in BAGS]


def test_there_are_golden_bags():
    assert {p.name for p in BAGS} >= {'bump_proposed', 'bump_passive', 'random_proposed',
                                      'bump_skyhook'}


@pytest.mark.parametrize('bag', BAGS, ids=IDS)
def test_small_and_consistent(bag):
    size = sum(p.stat().st_size for p in bag.iterdir())
    assert size < 1024 * 1024
    meta = read_metadata(bag)
    assert meta['version'] == 9 and meta['storage_identifier'] == 'mcap'
    assert meta['ros_distro'] == 'jazzy'
    assert meta['relative_file_paths'] == [p.name for p in mcap_files(bag)]
    report = repair_bag(bag, fix_files=False, write=False)
    assert report.metadata_was == 'ok' and all(f.complete for f in report.files)
    with Rosbag2Reader(bag) as reader:
        assert reader.message_count == meta['message_count']


@pytest.mark.parametrize('bag', BAGS, ids=IDS)
def test_opens_with_rosbags_anyreader(bag):
    meta = read_metadata(bag)
    stamps = defaultdict(list)
    logs = []
    with AnyReader([bag], default_typestore=typestore()) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        assert types == {t: ty for t, (ty, _) in suite.TOPICS.items()}
        for conn, log_ns, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            stamps[conn.topic].append(suite.stamp_ns(msg))
            logs.append(log_ns)
    assert len(logs) == meta['message_count']
    assert np.all(np.diff(logs) >= 0)
    for topic, values in stamps.items():
        assert np.all(np.diff(values) > 0), topic


@pytest.mark.parametrize('bag', BAGS, ids=IDS)
def test_opens_with_mcap_and_its_ros2_decoder(bag):
    counts = defaultdict(int)
    for path in mcap_files(bag):
        with open(path, 'rb') as fh:
            reader = make_reader(fh, decoder_factories=[DecoderFactory()])
            assert reader.get_header().profile == 'ros2'
            summary = reader.get_summary()
            for schema in summary.schemas.values():
                assert schema.encoding == 'ros2msg'
                assert schema.name in {ty for ty, _ in suite.TOPICS.values()}
            for channel in summary.channels.values():
                assert channel.message_encoding == 'cdr'
                assert 'offered_qos_profiles' in channel.metadata
            last = {}
            for schema, channel, message, decoded in reader.iter_decoded_messages():
                stamp = decoded.header.stamp.sec * 10**9 + decoded.header.stamp.nanosec
                assert stamp > last.get(channel.topic, -1)
                last[channel.topic] = stamp
                assert message.log_time == stamp      # golden bags: log time = stamp
                counts[channel.topic] += 1
    meta = read_metadata(bag)
    assert dict(counts) == {t['topic_metadata']['name']: t['message_count']
                            for t in meta['topics_with_message_count']}
