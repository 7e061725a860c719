"""bag_recorder: in-process (a private Context) and as real processes at 1 kHz, clean
close on SIGINT/SIGTERM, repair and continuation after kill -9."""
from __future__ import annotations

import json
import signal
import sys
import time

import numpy as np
import pytest

from mre_control.bag import read_metadata, repair_bag
from mre_control.bag.reader import read_bag
from mre_control.bag.schemas import qos_from_rclpy

pytestmark = pytest.mark.ros


def _recorder(ctx, path, **params):
    from rclpy.parameter import Parameter

    from mre_control.nodes.bag_recorder import BagRecorder
    overrides = [Parameter('bag_path', value=str(path))]
    overrides += [Parameter(k, value=v) for k, v in params.items()]
    return BagRecorder(context=ctx, parameter_overrides=overrides)


def test_records_what_a_publisher_sent(ros_context, executor, helpers, tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    talker = Node('talker', context=ros_context)
    reliable = talker.create_publisher(JointState, '/t/reliable', QoSProfile(depth=100))
    best = talker.create_publisher(
        JointState, '/t/best_effort',
        QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT))
    diags = []
    talker.create_subscription(DiagnosticArray, '/diagnostics', diags.append, 10)
    executor.add_node(talker)
    rec = _recorder(ros_context, tmp_path / 'bag', regex=['^/t/'], diagnostics_period=0.2)
    executor.add_node(rec)
    # split by default: each closed file frees its MCAP index (flat memory on long runs)
    from mre_control.nodes.bag_recorder import MAX_BAG_DURATION
    assert rec.writer.max_bag_duration_ns == int(MAX_BAG_DURATION * 1e9) > 0
    assert helpers.spin_until(executor, lambda: len(rec.topics) == 2 and all(
        p.get_subscription_count() for p in (reliable, best)), 10)
    helpers.spin_for(executor, 0.5)   # reliable endpoints finish matching
    sent = []
    for k in range(200):
        msg = JointState(name=['a', 'b'], position=[float(k), -1.0])
        msg.header.stamp.sec, msg.header.stamp.nanosec = 5, k * 1000
        reliable.publish(msg)
        best.publish(msg)
        sent.append(msg)
        executor.spin_once(timeout_sec=0)
    assert helpers.spin_until(executor, lambda: rec.stats()['/t/reliable']['stored'] == 200
                              and rec.stats()['/t/best_effort']['stored'] >= 190, 5)
    assert helpers.spin_until(executor, lambda: any(
        s.name.endswith('bag_recorder') for d in diags for s in d.status), 3)
    info = rec.close()
    assert info == read_metadata(tmp_path / 'bag')
    stats = rec.stats()
    assert stats['/t/reliable'] == {'received': 200, 'stored': 200, 'dropped': 0, 'lost': 0,
                                    'missing': 0, 'reordered': 0}
    data = read_bag(tmp_path / 'bag', raw=True)
    got = data['/t/reliable']
    assert [m.position[0] for m in got.messages] == [float(k) for k in range(200)]
    assert got.stamps_ns.tolist() == [5 * 10**9 + k * 1000 for k in range(200)]
    # the raw bytes are exact CDR: rosbags re-serializes them identically
    from mre_control.bag.schemas import typestore
    ts = typestore()
    for raw, msg in zip(got.raw, got.messages):
        assert bytes(ts.serialize_cdr(msg, 'sensor_msgs/msg/JointState')) == raw
    # (rclpy's serialize_message of the same message leaves uninitialised padding and
    # trailing bytes: what a recorder must not store)
    assert len(serialize_message(sent[0])) >= len(got.raw[0])
    assert np.all(np.diff(got.log_ns) >= 0)
    topics = {t['topic_metadata']['name']: t['topic_metadata']
              for t in info['topics_with_message_count']}
    endpoints = {t: talker.get_publishers_info_by_topic(t) for t in topics}
    for name, meta in topics.items():
        assert meta['type'] == 'sensor_msgs/msg/JointState'
        assert meta['type_description_hash'] == str(endpoints[name][0].topic_type_hash)
        assert meta['offered_qos_profiles'] == [qos_from_rclpy(e.qos_profile)
                                                for e in endpoints[name]]
    assert topics['/t/reliable']['offered_qos_profiles'][0]['reliability'] == 'reliable'
    assert topics['/t/best_effort']['offered_qos_profiles'][0]['reliability'] == 'best_effort'
    values = {kv.key: kv.value for d in diags for s in d.status
              if s.name.endswith('bag_recorder') for kv in s.values}
    assert {'/t/reliable received', '/t/reliable stored', 'dropped', 'lost'} <= set(values)
    rec.destroy_node()
    talker.destroy_node()


def _run_load(helpers, tmp_path, name, topics, n, mode, sig=signal.SIGINT, extra=()):
    bag = tmp_path / name
    rec = helpers.start([helpers.bin_path('bag_recorder'), '--ros-args',
                         '-p', f'bag_path:={bag}', '-p', 'regex:=[^/load/]',
                         '-p', 'discovery_period:=0.05', *extra])
    pub = helpers.start([sys.executable, str(helpers.here / 'load_publisher.py'), str(n),
                         '1000', mode, *topics])
    out, _ = pub.communicate(timeout=60)
    assert pub.returncode == 0, out
    result = json.loads(out.strip().splitlines()[-1])
    code, log = helpers.stop(rec, sig)
    assert code == 0, log
    counts = {t['topic_metadata']['name']: t['message_count']
              for t in read_metadata(bag)['topics_with_message_count']}
    return result, counts, log, bag


def test_keeps_up_at_1khz_reliable(helpers, tmp_path):
    one = ['/load/state']
    eight = [f'/load/t{i}' for i in range(8)]
    res1, counts1, _, _ = _run_load(helpers, tmp_path, 'one', one, 2000, 'reliable')
    res8, counts8, log, bag = _run_load(helpers, tmp_path, 'eight', eight, 2000, 'reliable',
                                        sig=signal.SIGTERM)
    print(f'\n1 topic: {res1["rate"]:.0f} Hz, recorded {counts1}')
    print(f'8 topics: {8 * res8["rate"]:.0f} msg/s, recorded {sum(counts8.values())}')
    assert counts1 == {'/load/state': 2000}
    assert counts8 == {t: 2000 for t in eight}
    assert 'closed' in log
    values = read_bag(bag, topics=['/load/t3'])['/load/t3']
    assert [m.position[0] for m in values.messages] == list(map(float, range(2000)))


def test_best_effort_loss_at_1khz(helpers, tmp_path):
    eight = [f'/load/t{i}' for i in range(8)]
    res, counts, _, _ = _run_load(helpers, tmp_path, 'be', eight, 2000, 'best_effort')
    lost = 8 * 2000 - sum(counts.values())
    print(f'\nbest effort, 8 topics at {8 * res["rate"]:.0f} msg/s: lost {lost} of 16000 '
          f'({100 * lost / 16000:.2f} %)')
    assert lost <= 0.05 * 16000     # a broken recorder loses far more; the number is printed


def test_kill_9_then_repair_and_continue(helpers, tmp_path):
    bag = tmp_path / 'run'
    args = [helpers.bin_path('bag_recorder'), '--ros-args', '-p', f'bag_path:={bag}',
            '-p', 'regex:=[^/load/]', '-p', 'discovery_period:=0.05',
            '-p', 'flush_interval:=0.2', '-p', 'compression:=zstd']
    rec = helpers.start(args)
    pub = helpers.start([sys.executable, str(helpers.here / 'load_publisher.py'), '3000',
                         '1000', 'reliable', '/load/a'])
    # kill -9 the recorder in the middle of the run
    deadline = time.monotonic() + 30
    mcap = bag / 'run_0.mcap'
    while time.monotonic() < deadline and (not mcap.exists() or mcap.stat().st_size < 60_000):
        time.sleep(0.05)
    time.sleep(0.3)
    rec.send_signal(signal.SIGKILL)
    rec.communicate(timeout=10)
    out, _ = pub.communicate(timeout=60)
    assert pub.returncode == 0, out
    sent_until = time.time_ns()
    report = repair_bag(bag)
    assert report.files[0].recovered
    first = report.metadata['message_count']
    values = [m.position[0] for m in read_bag(bag)['/load/a'].messages]
    assert first > 500 and values == list(map(float, range(int(values[0]), int(values[0])
                                                        + len(values))))
    # the recorder started on the same bag continues it in a new file
    rec = helpers.start(args)
    pub = helpers.start([sys.executable, str(helpers.here / 'load_publisher.py'), '500',
                         '1000', 'reliable', '/load/a'])
    out, _ = pub.communicate(timeout=60)
    assert pub.returncode == 0, out
    code, log = helpers.stop(rec, signal.SIGINT)
    assert code == 0, log
    meta = read_metadata(bag)
    assert meta['relative_file_paths'] == ['run_0.mcap', 'run_1.mcap']
    assert meta['message_count'] == first + 500
    data = read_bag(bag)['/load/a']
    assert data.log_ns.size == first + 500
    assert np.all(np.diff(data.log_ns) >= 0) and data.log_ns[first] > sent_until - 10**9


def test_early_subscription_to_suite_topics(ros_context, executor, helpers, tmp_path):
    from geometry_msgs.msg import WrenchStamped
    from rclpy.node import Node

    from mre_control.ros.topics import command_qos
    rec = _recorder(ros_context, tmp_path / 'bag',
                    topics=['/mre/force_cmd', '/mre/current_cmd'])
    executor.add_node(rec)
    assert set(rec.topics) == {'/mre/force_cmd', '/mre/current_cmd'}   # before publishers
    talker = Node('controller_stand_in', context=ros_context)
    pub = talker.create_publisher(WrenchStamped, '/mre/force_cmd', command_qos())
    executor.add_node(talker)
    assert helpers.spin_until(executor, lambda: pub.get_subscription_count() == 1, 10)
    # registered once its publisher is seen, before any message (not in the first
    # message's callback, which may share the loop's thread); the unpublished one not
    assert helpers.spin_until(executor, lambda: rec.topics['/mre/force_cmd'].registered, 5)
    assert not rec.topics['/mre/current_cmd'].registered
    assert rec.stats()['/mre/force_cmd']['received'] == 0
    helpers.spin_for(executor, 0.3)
    for k in range(50):
        msg = WrenchStamped()
        msg.header.stamp.nanosec = k
        msg.wrench.force.z = float(k)
        pub.publish(msg)
        executor.spin_once(timeout_sec=0)
    assert helpers.spin_until(executor, lambda: rec.stats()['/mre/force_cmd']['stored'] == 50)
    info = rec.close()
    topics = {t['topic_metadata']['name']: t for t in info['topics_with_message_count']}
    assert topics['/mre/force_cmd']['message_count'] == 50
    offered = topics['/mre/force_cmd']['topic_metadata']['offered_qos_profiles']
    assert [q['reliability'] for q in offered] == ['reliable']
    assert topics['/mre/current_cmd']['message_count'] == 0      # listed, never published
    data = read_bag(tmp_path / 'bag')             # rosbags: channel and metadata agree
    assert [m.wrench.force.z for m in data['/mre/force_cmd'].messages] == \
        [float(k) for k in range(50)]
    rec.destroy_node()
    talker.destroy_node()


def test_stamp_gaps_count_as_missing(ros_context, executor, helpers, tmp_path):
    from rclpy.node import Node
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import JointState
    talker = Node('talker', context=ros_context)
    pub = talker.create_publisher(JointState, '/t/fixed_rate', QoSProfile(depth=100))
    executor.add_node(talker)
    rec = _recorder(ros_context, tmp_path / 'bag', regex=['^/t/'],
                    gap_topics=['/t/fixed_rate'])
    executor.add_node(rec)
    assert helpers.spin_until(executor, lambda: pub.get_subscription_count() == 1, 10)
    helpers.spin_for(executor, 0.3)
    skipped = set(range(50, 60)) | {77}
    for k in range(100):
        if k in skipped:
            continue
        msg = JointState()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(10**9 + k * 10**6, 10**9)
        pub.publish(msg)
        executor.spin_once(timeout_sec=0)
    assert helpers.spin_until(executor, lambda: rec.stats()['/t/fixed_rate']['stored'] == 89)
    assert rec.stats()['/t/fixed_rate']['missing'] == len(skipped)
    rec.close()
    rec.destroy_node()
    talker.destroy_node()


def test_stamp_gap_bookkeeping_stays_small_over_a_long_run():
    """100000 gaps on the suite's stamp grid (a long, overloaded run) are counted
    exactly, in a handful of entries: the recorder's memory does not grow with them."""
    import struct

    from mre_control.nodes.bag_recorder import _Topic

    topic = _Topic('/mre/state', 'sensor_msgs/msg/JointState')
    dt = 1_000_000
    k, skipped = 0, 0
    for i in range(200_000):
        # alternately 1 period and a gap of 2-4 (after two periods: the grid is known)
        step = 1 + (i % 2) * (1 + i % 3) * (i > 2)
        skipped += step - 1
        k += step
        sec, nsec = divmod(k * dt, 1_000_000_000)
        topic.note_stamp(b'\x00\x01\x00\x00' + struct.pack('<iI', sec, nsec))
    assert topic.missing == skipped
    assert len(topic.gaps) <= 3


def test_a_rerun_replaces_the_default_bag_but_never_a_given_one(tmp_path):
    """`mre run --out OUT` twice: OUT/bag is this run's alone (a report of it merged two
    runs before); a bag given with --bag is continued, never deleted."""
    from mre_control.bag import record_hook
    out = tmp_path / 'out'
    old = out / 'bag'
    old.mkdir(parents=True)
    (old / 'metadata.yaml').write_text('rosbag2_bagfile_information: {}\n')
    (old / 'bag_0.mcap').write_bytes(b'old run')
    [(name, argv)] = record_hook(None, out)
    assert name == 'bag_recorder' and f'bag_path:={old}' in argv
    assert not old.exists()
    given = tmp_path / 'mine'
    given.mkdir()
    (given / 'bag_0.mcap').write_bytes(b'keep me')
    record_hook(given, out)
    assert (given / 'bag_0.mcap').read_bytes() == b'keep me'


@pytest.mark.parametrize('reliable', [False, True])
def test_early_subscriptions_follow_the_suites_offers_or_are_all_reliable(
        ros_context, tmp_path, reliable):
    """A lockstep run (record_hook(reliable=True)) offers reliable sensor topics: the
    recorder then subscribes reliably to all of them (the bag is timeseries.csv's source);
    a real-time run's best-effort sensor topics need best-effort readers."""
    from mre_control.bag import record_hook, suite
    rec = _recorder(ros_context, tmp_path / 'bag', topics=[suite.STATE, suite.FORCE],
                    subscribe_reliable=reliable)
    try:
        assert rec.topics[suite.FORCE].reliable                 # a command: always
        assert rec.topics[suite.STATE].reliable is reliable
    finally:
        rec.close()
        rec.destroy_node()
    [(_, argv)] = record_hook(None, tmp_path / 'out', reliable=reliable)
    assert ('subscribe_reliable:=true' in argv) is reliable


def test_the_state_waits_until_the_listed_nodes_are_heard(ros_context, executor, helpers,
                                                          tmp_path):
    """state_after_nodes: every other listed topic at once, the state (which releases
    the plant) only once each listed node has been heard on /diagnostics, even though
    its publisher is in the graph before that."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from mre_control.bag import record_hook, suite
    from mre_control.ros.topics import sensor_qos
    rec = _recorder(ros_context, tmp_path / 'bag', topics=[suite.STATE, suite.FORCE],
                    state_after_nodes=['plant_simulator', 'current_driver'])
    talker = Node('talker', context=ros_context)
    talker.create_publisher(JointState, suite.STATE, sensor_qos())
    diag = talker.create_publisher(DiagnosticArray, suite.DIAGNOSTICS, 10)
    for node in (rec, talker):
        executor.add_node(node)
    try:
        assert suite.FORCE in rec.topics and suite.STATE not in rec.topics
        assert helpers.spin_until(executor, lambda: diag.get_subscription_count() > 0)
        helpers.spin_for(executor, 0.5)       # several discovery periods: still held
        assert suite.STATE not in rec.topics

        def heard(*names):
            diag.publish(DiagnosticArray(status=[DiagnosticStatus(name=f'/{n}')
                                                 for n in names]))
        heard('plant_simulator', 'someone_else')
        helpers.spin_for(executor, 0.3)
        assert suite.STATE not in rec.topics and rec.unheard == {'current_driver'}
        heard('current_driver')
        assert helpers.spin_until(executor, lambda: suite.STATE in rec.topics)
        # done listening: its /diagnostics reader goes (each message taken cost ms)
        assert helpers.spin_until(executor, lambda: diag.get_subscription_count() == 0)
    finally:
        rec.close()
        rec.destroy_node()
    [(_, argv)] = record_hook(None, tmp_path / 'out', state_after=['a', 'b'])
    assert 'state_after_nodes:=[a,b]' in argv


def test_a_node_never_heard_holds_the_state_only_until_the_timeout(ros_context, executor,
                                                                    helpers, tmp_path):
    from mre_control.bag import suite
    rec = _recorder(ros_context, tmp_path / 'bag', topics=[suite.STATE],
                    state_after_nodes=['never'], state_hold_timeout=0.3)
    executor.add_node(rec)
    try:
        assert suite.STATE not in rec.topics
        assert helpers.spin_until(executor, lambda: suite.STATE in rec.topics, 5.0)
        assert not rec.unheard
    finally:
        rec.close()
        rec.destroy_node()


def test_main_stops_on_a_signal_between_callbacks_not_inside_one(monkeypatch):
    """With rclpy's own signal handlers SIGINT raised KeyboardInterrupt inside the
    chunk-flush timer's os.write and left a bag rosbags could not index (seen once in a
    fresh-clone run). stop_hooks makes a signal end the spin loop instead; the bag is
    closed after it."""
    pytest.importorskip('rclpy')
    from mre_control.nodes import bag_recorder
    from mre_control.ros import process
    seen = {}

    def fake_run_nodes(factories, args=None, **kwargs):
        seen.update(kwargs, factories=factories)
        return 0

    monkeypatch.setattr(process, 'run_nodes', fake_run_nodes)
    assert bag_recorder.main([]) == 0
    assert seen['stop_hooks'] is True and seen['factories'] == [bag_recorder.BagRecorder]


def test_early_command_subscriptions_follow_mre_command_reliability(
        ros_context, tmp_path, monkeypatch):
    """With MRE_COMMAND_RELIABILITY=best_effort the nodes offer best-effort commands, which
    a reliable reader would never match (a bench of that setting once recorded none)."""
    from mre_control.bag import suite
    monkeypatch.setenv('MRE_COMMAND_RELIABILITY', 'best_effort')
    rec = _recorder(ros_context, tmp_path / 'bag',
                    topics=[suite.FORCE, suite.CURRENT, suite.DIAGNOSTICS])
    try:
        assert not rec.topics[suite.FORCE].reliable
        assert not rec.topics[suite.CURRENT].reliable
        assert rec.topics[suite.DIAGNOSTICS].reliable        # not a command
    finally:
        rec.close()
        rec.destroy_node()


def test_in_process_args_scope_the_recorders_parameters_to_it(tmp_path):
    """`mre run --single-process`: the recorder's -p arguments, scoped to it, reach the
    recorder in the suite's process and no other node of it."""
    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node

    from mre_control.bag import IN_PROCESS_CHUNK_SIZE, in_process_args, record_hook
    [(_, argv)] = record_hook(None, tmp_path / 'out', reliable=True, state_after=['a'])
    scoped = in_process_args(argv)
    assert scoped[0::2] == ['-p'] * (len(scoped) // 2)
    assert all(rule.startswith('bag_recorder:') for rule in scoped[1::2])
    ctx = Context()
    rclpy.init(args=['--ros-args', *scoped], context=ctx)
    try:
        rec = Node('bag_recorder', context=ctx)
        other = Node('plant_simulator', context=ctx)
        assert rec.declare_parameter('subscribe_reliable', False).value is True
        assert rec.declare_parameter('state_after_nodes', ['x']).value == ['a']
        assert rec.declare_parameter('chunk_size', 1).value == IN_PROCESS_CHUNK_SIZE
        # one file: a split would stop the loop's thread (the node's default splits)
        assert rec.declare_parameter('max_bag_duration', 300.0).value == 0.0
        assert other.declare_parameter('subscribe_reliable', False).value is False
        rec.destroy_node()
        other.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)
    with pytest.raises(ValueError, match='only -p'):
        in_process_args(['python', '--ros-args', '-r', 'a:=b'])
    assert in_process_args(['python', '--ros-args', '-p', 'chunk_size:=2048',
                            '-p', 'max_bag_duration:=60.0']) == [
        '-p', 'bag_recorder:chunk_size:=2048', '-p', 'bag_recorder:max_bag_duration:=60.0']


def test_batched_takes_keep_receive_times_and_log_time_order(ros_context, executor, helpers,
                                                            tmp_path):
    """Native transport, alone on its hub: the recorder takes its messages in batches
    (batch_period), yet a message's log time is the middleware's receive time and its
    publish time the send time (as rosbag2), not the batch's, and the file stays in
    log-time order across topics."""
    from mcap.reader import make_reader
    from rclpy.node import Node
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import JointState

    from mre_control.bag import mcap_files
    talker = Node('talker', context=ros_context)
    pubs = [talker.create_publisher(JointState, f'/t/batch{i}', QoSProfile(depth=100))
            for i in range(2)]
    executor.add_node(talker)
    rec = _recorder(ros_context, tmp_path / 'bag', regex=['^/t/'], batch_period=0.05)
    if not rec.path.native:
        rec.close()
        rec.destroy_node()
        pytest.skip('the native transport is not built here')
    executor.add_node(rec)
    assert helpers.spin_until(executor, lambda: len(rec.topics) == 2 and all(
        p.get_subscription_count() for p in pubs), 10)
    helpers.spin_for(executor, 0.5)
    sent: dict[tuple[str, int], int] = {}
    for k in range(100):
        for i, pub in enumerate(pubs):
            msg = JointState(position=[float(k)])
            sent[(f'/t/batch{i}', k)] = time.time_ns()
            pub.publish(msg)
        time.sleep(0.002)
    assert helpers.spin_until(executor, lambda: all(
        st['stored'] == 100 for st in rec.stats().values()), 5)
    rec.close()
    rec.destroy_node()
    from mre_control.bag.schemas import typestore
    ts = typestore()
    logs, delays = [], []
    with open(mcap_files(tmp_path / 'bag')[0], 'rb') as f:
        for _, channel, message in make_reader(f).iter_messages(log_time_order=False):
            k = int(ts.deserialize_cdr(message.data, 'sensor_msgs/msg/JointState').position[0])
            t_sent = sent[(channel.topic, k)]
            assert t_sent - 1_000_000 <= message.publish_time <= message.log_time
            delays.append(message.log_time - t_sent)
            logs.append(message.log_time)
    assert len(logs) == 200
    assert np.all(np.diff(logs) >= 0)              # file order is log-time order
    # the receive time, not the take: stamped at the take of a 50 ms batch, the messages
    # (sent 2 ms apart) would be logged half a batch after sending on the median. (Only
    # that is checked: how soon a loaded machine delivers is the bench's to measure.)
    assert np.median(delays) < 25_000_000, np.median(delays)
