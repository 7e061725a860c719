"""mre_control.native._fastpath: control-path messages taken, waited on and published in
C on an rclpy node. Each test closes a real loop over DDS in this process; a rclpy
subscription or publisher on the other end checks that the C side speaks the same
messages as rclpy does."""
from __future__ import annotations

import math
import threading
import time

import pytest

pytestmark = pytest.mark.ros

WAIT_NS = 20_000_000_000
"""A wait that must end early (data, wake) [ns]: long enough that ending before half of
it tells an early end from a timeout on any machine load."""
EARLY_S = WAIT_NS / 2e9


def runnable_s() -> float:
    """This thread's time on a CPU plus its time waiting for one [s] (the kernel's
    schedstat): a thread that polls is runnable all along, however busy the machine, and
    a sleeping one is not; its CPU time alone depends on what else the machine runs."""
    try:
        with open('/proc/thread-self/schedstat') as fh:
            on_cpu, waiting, _ = fh.read().split()
    except OSError as exc:
        pytest.skip(f'no per-thread schedstat here ({exc})')
    return (int(on_cpu) + int(waiting)) / 1e9


@pytest.fixture
def fp():
    from mre_control.native import NativeUnavailable, load
    try:
        return load('fastpath')
    except NativeUnavailable as exc:   # test_packaging fails if it should have been built
        pytest.skip(str(exc))


def qos(reliable: bool):
    from mre_control.ros.topics import command_qos, sensor_qos
    return command_qos() if reliable else sensor_qos()


def reader(fp, ros, kind: str, topic: str, reliable: bool = True, depth: int = 10):
    node = ros.helper
    return fp.Reader(node, node.handle.pointer, kind, topic, reliable, depth)


def waitset(fp, ros, readers, events: bool = True):
    return fp.WaitSet(ros.context.handle, ros.context.handle.pointer, readers, events=events)


# The two ways a WaitSet waits: the middleware's new-message callbacks (the default), and
# rcl_wait (asked for, or where the rmw has no callbacks). Both must behave the same.
BOTH = pytest.mark.parametrize('events', [True, False], ids=['events', 'rcl_wait'])


def take_within(ws, rd, seconds: float = 5.0):
    """The next message of ``rd``, waiting on ``ws`` (whose only reader it is)."""
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        got = rd.take()
        if got is not None:
            return got
        ws.wait(100_000_000)
    return None


def matched(ros, pub, n: int = 1) -> None:
    assert ros.spin_until(lambda: pub.get_subscription_count() >= n), 'no match'


def test_reader_takes_what_an_rclpy_publisher_sent(fp, ros):
    from sensor_msgs.msg import JointState

    from mre_control.ros.stamps import set_stamp
    rd = reader(fp, ros, 'joint_state', '/fp_test/js')
    ws = waitset(fp, ros, [rd])
    pub = ros.helper.create_publisher(JointState, '/fp_test/js', qos(True))
    matched(ros, pub)
    msg = JointState(name=['sprung', 'unsprung'], position=[0.25, -1.5],
                     velocity=[3.0, 4.0], effort=[])
    set_stamp(msg.header.stamp, 12_345_678_901)
    pub.publish(msg)
    got = take_within(ws, rd)
    assert got == (12_345_678_901, ('sprung', 'unsprung'), (0.25, -1.5), (3.0, 4.0), ())
    assert rd.take() is None                       # taken once
    assert rd.get_publisher_count() == 1


def test_writer_publishes_what_an_rclpy_subscription_reads(fp, ros):
    from geometry_msgs.msg import WrenchStamped
    from sensor_msgs.msg import JointState

    from mre_control.ros.stamps import stamp_to_ns
    js_pub = ros.helper.create_publisher(JointState, '/fp_test/out_js', qos(True))
    w_pub = ros.helper.create_publisher(WrenchStamped, '/fp_test/out_w', qos(True))
    js = fp.Writer(js_pub, js_pub.handle.pointer, 'joint_state', ('mre_coil',))
    wr = fp.Writer(w_pub, w_pub.handle.pointer, 'wrench')
    got_js = ros.collect(JointState, '/fp_test/out_js', qos(True))
    got_w = ros.collect(WrenchStamped, '/fp_test/out_w', qos(True))
    matched(ros, js_pub)
    matched(ros, w_pub)
    js.publish_joint_state(7_000_000_123, [], (), [1.25])
    js.publish_joint_state(8_000_000_000, [1.0, 2.0], [3.0], (4.0, 5.0, 6.0))  # resized
    wr.publish_wrench(9_000_000_001, 1.0, 2.0, -3.5, 4.0, 5.0, 6.0)
    assert ros.spin_until(lambda: len(got_js) == 2 and len(got_w) == 1)
    first, second = got_js
    assert stamp_to_ns(first.header.stamp) == 7_000_000_123
    assert list(first.name) == ['mre_coil'] and list(first.effort) == [1.25]
    assert len(first.position) == 0 and len(first.velocity) == 0
    assert list(second.position) == [1.0, 2.0] and list(second.effort) == [4.0, 5.0, 6.0]
    w = got_w[0].wrench
    assert stamp_to_ns(got_w[0].header.stamp) == 9_000_000_001
    assert (w.force.x, w.force.y, w.force.z, w.torque.x, w.torque.y, w.torque.z) == (
        1.0, 2.0, -3.5, 4.0, 5.0, 6.0)


def test_wrench_round_trip_and_non_finite_values_pass_through_unchanged(fp, ros):
    """The transport moves values; judging them (non-finite, out of range) is the
    node's InputGuard's job, so NaN must arrive as NaN, not be dropped or zeroed."""
    from geometry_msgs.msg import WrenchStamped
    rd = reader(fp, ros, 'wrench', '/fp_test/w')
    ws = waitset(fp, ros, [rd])
    pub = ros.helper.create_publisher(WrenchStamped, '/fp_test/w', qos(True))
    wr = fp.Writer(pub, pub.handle.pointer, 'wrench')
    matched(ros, pub)
    wr.publish_wrench(5, 0.0, 0.0, math.nan, 0.0, 0.0, math.inf)
    got = take_within(ws, rd)
    assert got is not None and got[0] == 5
    assert math.isnan(got[3]) and got[6] == math.inf


@BOTH
def test_wait_reports_which_reader_has_data_and_times_out_with_zero(fp, ros, events):
    from geometry_msgs.msg import WrenchStamped
    a = reader(fp, ros, 'wrench', '/fp_test/a')
    b = reader(fp, ros, 'wrench', '/fp_test/b')
    ws = waitset(fp, ros, [a, b], events)
    t0 = time.monotonic()
    assert ws.wait(50_000_000) == 0
    assert time.monotonic() - t0 >= 0.045
    pub = ros.helper.create_publisher(WrenchStamped, '/fp_test/b', qos(True))
    matched(ros, pub)
    pub.publish(WrenchStamped())
    deadline = time.monotonic() + 5.0
    mask = 0
    while not mask and time.monotonic() < deadline:
        mask = ws.wait(100_000_000)
    assert mask == 0b10
    assert a.take() is None and b.take() is not None


@BOTH
def test_wait_releases_the_gil(fp, ros, events):
    """While one thread waits in C, another runs Python: the node's executor thread
    must keep serving parameters and timers while the control loop waits."""
    rd = reader(fp, ros, 'wrench', '/fp_test/gil')
    ws = waitset(fp, ros, [rd], events)
    counted = [0]

    def count() -> None:
        end = time.monotonic() + 0.3
        while time.monotonic() < end:
            counted[0] += 1

    worker = threading.Thread(target=count)
    worker.start()
    ws.wait(400_000_000)
    worker.join()
    assert counted[0] > 10_000


def test_bad_arguments_raise_clear_errors_and_publish_nothing(fp, ros):
    from sensor_msgs.msg import JointState
    node = ros.helper
    with pytest.raises(ValueError, match='kind odometry'):
        fp.Reader(node, node.handle.pointer, 'odometry', '/fp_test/x', True, 1)
    with pytest.raises(ValueError, match='depth'):
        fp.Reader(node, node.handle.pointer, 'wrench', '/fp_test/x', True, 0)
    with pytest.raises(ValueError, match='null pointer'):
        fp.Reader(node, 0, 'wrench', '/fp_test/x', True, 1)
    with pytest.raises(RuntimeError, match='rcl_subscription_init'):
        fp.Reader(node, node.handle.pointer, 'wrench', '/fp_test/not a topic', True, 1)
    with pytest.raises(TypeError):
        fp.WaitSet(ros.context.handle, ros.context.handle.pointer, [object()])
    with pytest.raises(ValueError, match='1 to 62'):
        fp.WaitSet(ros.context.handle, ros.context.handle.pointer, [])
    pub = node.create_publisher(JointState, '/fp_test/bad', qos(True))
    got = ros.collect(JointState, '/fp_test/bad', qos(True))
    matched(ros, pub)
    js = fp.Writer(pub, pub.handle.pointer, 'joint_state', ('a',))
    with pytest.raises(TypeError, match='another message type'):
        js.publish_wrench(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    with pytest.raises(TypeError):
        js.publish_joint_state(0, ['x'], (), ())
    with pytest.raises(TypeError, match='sequences'):
        js.publish_joint_state(0, 3.0, (), ())
    ros.spin_for(0.3)
    assert got == []                                   # nothing half-published


def test_destroyed_objects_refuse_to_work_and_destroy_is_idempotent(fp, ros):
    rd = reader(fp, ros, 'wrench', '/fp_test/d')
    ws = waitset(fp, ros, [rd])
    rd.destroy()
    rd.destroy()
    with pytest.raises(RuntimeError, match='destroyed'):
        rd.take()
    with pytest.raises(RuntimeError, match='destroyed'):
        ws.wait(0)
    ws.destroy()
    with pytest.raises(RuntimeError, match='WaitSet is destroyed'):
        ws.wait(0)


def test_negative_stamps_survive_the_round_trip(fp, ros):
    """ROS time before the epoch: sec < 0 with nanosec in [0, 1e9)."""
    from geometry_msgs.msg import WrenchStamped
    rd = reader(fp, ros, 'wrench', '/fp_test/neg')
    ws = waitset(fp, ros, [rd])
    pub = ros.helper.create_publisher(WrenchStamped, '/fp_test/neg', qos(True))
    wr = fp.Writer(pub, pub.handle.pointer, 'wrench')
    matched(ros, pub)
    wr.publish_wrench(-1_500_000_000, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)
    got = take_within(ws, rd)
    assert got is not None and got[0] == -1_500_000_000


def test_serialized_reader_gives_the_bytes_rclpy_raw_gives(fp, ros):
    """kind 'serialized' (the recorder's): any type, the exact CDR bytes of rclpy's
    raw=True subscription, so a bag recorded either way is the same."""
    from rclpy.type_support import check_for_type_support
    from sensor_msgs.msg import Imu
    check_for_type_support(Imu)
    node = ros.helper
    rd = fp.Reader(node, node.handle.pointer, 'serialized', '/fp_test/imu', True, 10,
                   type_support=Imu._TYPE_SUPPORT)
    ws = waitset(fp, ros, [rd])
    raw = ros.collect(Imu, '/fp_test/imu', qos(True))
    node.create_subscription(Imu, '/fp_test/imu', raw.append, qos(True), raw=True)
    pub = node.create_publisher(Imu, '/fp_test/imu', qos(True))
    matched(ros, pub, 3)
    msg = Imu()
    msg.header.frame_id = 'chassis'
    msg.linear_acceleration.z = -9.81
    pub.publish(msg)
    got = take_within(ws, rd)
    assert ros.spin_until(lambda: len(raw) == 2)
    as_bytes = [m for m in raw if isinstance(m, bytes)]
    assert isinstance(got, bytes) and as_bytes == [got]
    with pytest.raises(TypeError, match='type_support'):
        fp.Reader(node, node.handle.pointer, 'serialized', '/fp_test/imu', True, 10)
    with pytest.raises(ValueError, match='Writer publishes'):
        fp.Writer(pub, pub.handle.pointer, 'serialized')


def test_writer_frame_id_and_republish(fp, ros):
    from geometry_msgs.msg import WrenchStamped
    pub = ros.helper.create_publisher(WrenchStamped, '/fp_test/frame', qos(True))
    wr = fp.Writer(pub, pub.handle.pointer, 'wrench', (), 'mre_absorber')
    got = ros.collect(WrenchStamped, '/fp_test/frame', qos(True))
    matched(ros, pub)
    wr.publish_wrench(11, 0.0, 0.0, 2.5, 0.0, 0.0, 0.0)
    wr.republish()
    assert ros.spin_until(lambda: len(got) == 2)
    assert [m.header.frame_id for m in got] == ['mre_absorber'] * 2
    assert [m.wrench.force.z for m in got] == [2.5, 2.5]
    assert got[0].header.stamp == got[1].header.stamp


def test_imu_writer_publishes_the_acceleration_and_marks_the_rest_unknown(fp, ros):
    from sensor_msgs.msg import Imu

    from mre_control.ros.stamps import stamp_to_ns
    pub = ros.helper.create_publisher(Imu, '/fp_test/accel', qos(True))
    wr = fp.Writer(pub, pub.handle.pointer, 'imu', (), 'chassis')
    got = ros.collect(Imu, '/fp_test/accel', qos(True))
    matched(ros, pub)
    wr.publish_imu(21, 0.5, -0.25, -9.81)
    assert ros.spin_until(lambda: len(got) == 1)
    m = got[0]
    assert stamp_to_ns(m.header.stamp) == 21 and m.header.frame_id == 'chassis'
    a = m.linear_acceleration
    assert (a.x, a.y, a.z) == (0.5, -0.25, -9.81)
    assert m.orientation_covariance[0] == -1.0 and m.angular_velocity_covariance[0] == -1.0


def test_imu_reader_takes_the_stamp_acceleration_and_its_covariance(fp, ros):
    """What the estimator reads of an accelerometer, from an rclpy publisher: in C, not
    through rclpy's executor (the estimator's two Imu subscriptions)."""
    from sensor_msgs.msg import Imu

    from mre_control.ros.control_path.views import VIEWS
    from mre_control.ros.stamps import set_stamp
    rd = reader(fp, ros, 'imu', '/fp_test/imu_in')
    ws = waitset(fp, ros, [rd])
    pub = ros.helper.create_publisher(Imu, '/fp_test/imu_in', qos(True))
    matched(ros, pub)
    msg = Imu()
    set_stamp(msg.header.stamp, 5_000_000_007)
    msg.linear_acceleration.x, msg.linear_acceleration.y = 0.125, -0.5
    msg.linear_acceleration.z = -9.80665
    msg.linear_acceleration_covariance = [float(i) for i in range(9)]
    msg.orientation.w = 0.5                      # not taken
    pub.publish(msg)
    got = take_within(ws, rd)
    assert got == (5_000_000_007, 0.125, -0.5, -9.80665, tuple(float(i) for i in range(9)))
    view = VIEWS['imu'](got)
    assert (view.header.stamp.sec, view.header.stamp.nanosec) == (5, 7)
    assert view.linear_acceleration.z == -9.80665
    assert view.linear_acceleration_covariance[8] == 8.0
    assert rd.take() is None


@BOTH
def test_objects_in_use_by_another_thread_refuse_to_be_destroyed_or_shared(fp, ros, events):
    """While a thread waits with the GIL released, its wait set and readers are in use
    in C: destroying them, or waiting on the same set from a second thread, must be
    refused (it would free memory under rcl_wait), and work again afterwards."""
    rd = reader(fp, ros, 'wrench', '/fp_test/busy')
    ws = waitset(fp, ros, [rd], events)
    waiter = threading.Thread(target=ws.wait, args=(500_000_000,))
    waiter.start()
    time.sleep(0.1)
    try:
        with pytest.raises(RuntimeError, match='Reader is in use'):
            rd.destroy()
        with pytest.raises(RuntimeError, match='WaitSet is in use'):
            ws.wait(0)
        with pytest.raises(RuntimeError, match='WaitSet is in use'):
            ws.destroy()
    finally:
        waiter.join()
    assert ws.wait(0) == 0
    ws.destroy()
    rd.destroy()


@BOTH
def test_wake_ends_a_wait_from_another_thread_and_a_wake_before_it_too(fp, ros, events):
    rd = reader(fp, ros, 'wrench', '/fp_test/wake')
    ws = waitset(fp, ros, [rd], events)
    got: list = []

    def wait() -> None:
        t0 = time.monotonic()
        got.append((ws.wait(WAIT_NS), time.monotonic() - t0))

    waiter = threading.Thread(target=wait)
    waiter.start()
    time.sleep(0.1)
    ws.wake()                          # while the other thread waits in C
    waiter.join(EARLY_S)
    assert not waiter.is_alive()
    mask, waited = got[0]
    assert mask == 0 and waited < EARLY_S  # woken, not timed out, and no data
    ws.wake()                          # before a wait: that wait returns at once
    t0 = time.monotonic()
    assert ws.wait(WAIT_NS) == 0 and time.monotonic() - t0 < EARLY_S
    t0 = time.monotonic()
    assert ws.wait(50_000_000) == 0 and time.monotonic() - t0 >= 0.04   # consumed
    ws.destroy()
    with pytest.raises(RuntimeError, match='destroyed'):
        ws.wake()
    rd.destroy()


def test_take_timed_gives_the_middlewares_send_and_receive_times(fp, ros):
    """A serialized Reader's ``take_timed``: the CDR bytes with the send and receive
    times of the middleware [ns, system clock]; a typed Reader refuses it."""
    from rclpy.type_support import check_for_type_support
    from sensor_msgs.msg import JointState
    node = ros.helper
    check_for_type_support(JointState)
    rd = fp.Reader(node, node.handle.pointer, 'serialized', '/fp_test/timed', True, 10,
                   type_support=JointState._TYPE_SUPPORT)
    pub = node.create_publisher(JointState, '/fp_test/timed', qos(True))
    matched(ros, pub)
    before = time.time_ns()
    pub.publish(JointState(position=[1.0]))
    got = None
    deadline = time.monotonic() + 5
    while got is None and time.monotonic() < deadline:
        got = rd.take_timed()
    after = time.time_ns()
    assert got is not None
    data, sent, received = got
    assert isinstance(data, bytes) and len(data) > 4
    assert before - 1_000_000 <= sent <= received <= after + 1_000_000
    typed = reader(fp, ros, 'joint_state', '/fp_test/timed2')
    with pytest.raises(ValueError, match='take_timed'):
        typed.take_timed()
    rd.destroy()
    typed.destroy()


def test_events_are_the_default_and_rcl_wait_is_there_on_request(fp, ros):
    rd = reader(fp, ros, 'wrench', '/fp_test/mode')
    ws = waitset(fp, ros, [rd])
    assert ws.events is True                 # Fast DDS has the callbacks
    ws.destroy()
    ws = waitset(fp, ros, [rd], events=False)
    assert ws.events is False
    ws.destroy()


def test_a_reader_waits_in_one_events_waitset_at_a_time(fp, ros):
    """Its callback signals one WaitSet: a second one is refused until the first is
    destroyed; an rcl_wait set may share it (rcl_wait keeps no state in the reader)."""
    rd = reader(fp, ros, 'wrench', '/fp_test/one')
    first = waitset(fp, ros, [rd])
    with pytest.raises(ValueError, match='another WaitSet'):
        waitset(fp, ros, [rd])
    with pytest.raises(ValueError, match='twice'):
        waitset(fp, ros, [rd, rd], events=False)
    waitset(fp, ros, [rd], events=False).destroy()
    first.destroy()
    second = waitset(fp, ros, [rd])           # free again
    assert second.wait(0) == 0
    second.destroy()


@BOTH
def test_messages_sent_before_the_waitset_was_made_are_reported(fp, ros, events):
    from geometry_msgs.msg import WrenchStamped
    rd = reader(fp, ros, 'wrench', '/fp_test/early')
    pub = ros.helper.create_publisher(WrenchStamped, '/fp_test/early', qos(True))
    matched(ros, pub)
    pub.publish(WrenchStamped())
    ros.spin_for(0.2)                         # delivered, not taken
    ws = waitset(fp, ros, [rd], events)
    assert ws.wait(WAIT_NS) == 1
    assert rd.take() is not None


@BOTH
def test_what_is_taken_is_no_longer_reported_and_what_comes_next_is(fp, ros, events):
    """A take clears the reader's announcement (events) before it takes, so after a round
    that took everything a wait sleeps, and a message that comes later wakes it."""
    from geometry_msgs.msg import WrenchStamped
    rd = reader(fp, ros, 'wrench', '/fp_test/clear')
    ws = waitset(fp, ros, [rd], events)
    pub = ros.helper.create_publisher(WrenchStamped, '/fp_test/clear', qos(True))
    matched(ros, pub)
    for _ in range(3):
        pub.publish(WrenchStamped())
    assert ws.wait(WAIT_NS) == 1
    ros.spin_for(0.1)
    taken = 0
    while rd.take() is not None:
        taken += 1
    assert taken == 3
    t0 = time.monotonic()
    assert ws.wait(50_000_000) == 0 and time.monotonic() - t0 >= 0.045
    threading.Timer(0.05, pub.publish, args=(WrenchStamped(),)).start()
    t0 = time.monotonic()
    assert ws.wait(WAIT_NS) == 1 and time.monotonic() - t0 < EARLY_S
    assert rd.take() is not None


@BOTH
def test_spin_polls_the_end_of_the_timeout_with_the_gil_released(fp, ros, events):
    """``wait(timeout, spin)``: the last ``spin`` ns are polled in C, not slept, and the
    GIL stays released; a message during the spin ends it at once."""
    from geometry_msgs.msg import WrenchStamped
    rd = reader(fp, ros, 'wrench', '/fp_test/spin')
    ws = waitset(fp, ros, [rd], events)
    counted = [0]

    def count(seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            counted[0] += 1

    worker = threading.Thread(target=count, args=(0.2,))
    worker.start()
    run0, t0 = runnable_s(), time.monotonic()
    assert ws.wait(200_000_000, 200_000_000) == 0      # all of it spun
    waited, spun = time.monotonic() - t0, runnable_s() - run0
    worker.join()
    assert waited >= 0.195
    if events:    # it polled: runnable all along (rcl_wait's zero timeouts sleep in the rmw)
        assert spun > 0.75 * waited, (spun, waited)
    assert counted[0] > 10_000        # and the other thread ran Python meanwhile
    run0, t0 = runnable_s(), time.monotonic()
    ws.wait(100_000_000, 0)           # no spin: asleep
    slept, waited = runnable_s() - run0, time.monotonic() - t0
    assert slept < 0.25 * waited, (slept, waited)
    pub = ros.helper.create_publisher(WrenchStamped, '/fp_test/spin', qos(True))
    matched(ros, pub)
    threading.Timer(0.05, pub.publish, args=(WrenchStamped(),)).start()
    t0 = time.monotonic()
    assert ws.wait(WAIT_NS, WAIT_NS) == 1 and time.monotonic() - t0 < EARLY_S


def test_quiet_readers_do_not_end_a_wait_but_are_reported_when_it_ends(fp, ros):
    """``wait(timeout, spin, quiet)`` (events): a message of a reader in ``quiet`` lets
    the wait sleep on; when it ends (time, or another reader), that reader is reported."""
    from geometry_msgs.msg import WrenchStamped
    held = reader(fp, ros, 'wrench', '/fp_test/held')
    loud = reader(fp, ros, 'wrench', '/fp_test/loud')
    ws = waitset(fp, ros, [held, loud])
    pub = ros.helper.create_publisher(WrenchStamped, '/fp_test/held', qos(True))
    matched(ros, pub)
    pub.publish(WrenchStamped())
    assert ws.wait(WAIT_NS) == 0b01                     # not quiet: at once
    t0 = time.monotonic()
    assert ws.wait(100_000_000, 0, 0b01) == 0b01        # quiet: the whole timeout
    assert time.monotonic() - t0 >= 0.095
    other = ros.helper.create_publisher(WrenchStamped, '/fp_test/loud', qos(True))
    matched(ros, other)
    threading.Timer(0.05, other.publish, args=(WrenchStamped(),)).start()
    t0 = time.monotonic()
    assert ws.wait(WAIT_NS, 0, 0b01) == 0b11 and time.monotonic() - t0 < EARLY_S
