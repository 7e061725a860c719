"""bag_replay: republishes a golden bag byte for byte, with its timing (rate, offset,
loop), a topic filter, pause/resume and /clock."""
from __future__ import annotations

import gc
from pathlib import Path
import signal
import time

import numpy as np
import pytest

from mre_control.bag import suite
from mre_control.bag.reader import read_bag

pytestmark = pytest.mark.ros

BAG = Path(__file__).resolve().parents[2] / 'bags' / 'bump_proposed'


def _replay(ctx, **params):
    from rclpy.parameter import Parameter

    from mre_control.nodes.bag_replay import BagReplay
    overrides = [Parameter('bag_path', value=str(BAG))]
    overrides += [Parameter(k, value=v) for k, v in params.items()]
    return BagReplay(context=ctx, parameter_overrides=overrides)


def _sink(ctx, topics, raw=True):
    """A node with raw, reliable-or-best-effort subscriptions (matching the suite's QoS)
    that stores (arrival ns, bytes) per topic."""
    from rclpy.node import Node
    from rosgraph_msgs.msg import Clock

    from mre_control.bag.schemas import qos_to_rclpy
    from mre_control.nodes.bag_recorder import message_class
    node = Node('sink', context=ctx)
    node.got = {t: [] for t in topics}
    node.clock = []
    for t in topics:
        qos = qos_to_rclpy(suite.TOPICS[t][1], depth=2000)
        node.create_subscription(message_class(suite.TOPICS[t][0]), t,
                                 lambda m, t=t: node.got[t].append((time.monotonic_ns(), m)),
                                 qos, raw=raw)
    node.create_subscription(Clock, '/clock', node.clock.append, 5000)
    return node


def test_republishes_the_bag_bytes_with_clock_and_filter(ros_context, executor, helpers):
    topics = [suite.STATE, suite.FORCE]
    sink = _sink(ros_context, topics)
    executor.add_node(sink)
    rep = _replay(ros_context, topics=topics, rate=4.0, clock=True,
                  wait_for_subscribers=1)
    executor.add_node(rep)
    assert set(rep.publishers_) == set(topics)
    assert helpers.spin_until(executor, lambda: rep.finished, 20)
    assert helpers.spin_until(executor, lambda: all(len(sink.got[t]) == 1500 for t in topics), 5)
    recorded = read_bag(BAG, topics=topics, raw=True)
    for t in topics:
        assert [data for _, data in sink.got[t]] == recorded[t].raw
    assert rep.published == 3000 and rep.loops == 1
    clock_ns = [c.clock.sec * 10**9 + c.clock.nanosec for c in sink.clock]
    assert len(clock_ns) >= 1000 and np.all(np.diff(clock_ns) > 0)
    assert clock_ns[-1] == recorded[suite.STATE].log_ns[-1]
    assert not sink.get_publishers_info_by_topic(suite.HYSTERESIS)   # filtered out
    rep.destroy_node()
    sink.destroy_node()


def test_start_paused_pause_resume_and_offset(ros_context, executor, helpers):
    from rclpy.parameter import Parameter
    from std_srvs.srv import Trigger
    sink = _sink(ros_context, [suite.STATE])
    executor.add_node(sink)
    rep = _replay(ros_context, topics=[suite.STATE], start_paused=True, start_offset=1.0,
                  wait_for_subscribers=1)
    executor.add_node(rep)
    helpers.spin_for(executor, 0.6)
    assert rep.paused and not sink.got[suite.STATE]
    client = sink.create_client(Trigger, '/bag_replay/resume')
    assert client.wait_for_service(timeout_sec=5)
    future = client.call_async(Trigger.Request())
    assert helpers.spin_until(executor, future.done, 5) and future.result().success
    assert helpers.spin_until(executor, lambda: len(sink.got[suite.STATE]) >= 100, 5)
    rep.set_parameters([Parameter('paused', value=True)])
    helpers.spin_for(executor, 0.1)
    held = len(sink.got[suite.STATE])
    helpers.spin_for(executor, 0.4)
    assert len(sink.got[suite.STATE]) == held < 500
    rep.set_parameters([Parameter('paused', value=False)])
    assert helpers.spin_until(executor, lambda: rep.finished, 5)
    helpers.spin_for(executor, 0.1)
    # start_offset 1.0 s: the last 0.5 s of the bag, every sample once
    stamps = [suite.stamp_ns(m) for _, m in
              [(t, _decode(d)) for t, d in sink.got[suite.STATE]]]
    assert stamps == list(range(1_000_000_000, 1_500_000_000, 1_000_000))
    rep.destroy_node()
    sink.destroy_node()


def _decode(data):
    from mre_control.bag.schemas import typestore
    return typestore().deserialize_cdr(data, suite.JOINT_STATE)


def test_loop(ros_context, executor, helpers):
    sink = _sink(ros_context, [suite.STATE])
    executor.add_node(sink)
    rep = _replay(ros_context, topics=[suite.STATE], loop=True, start_offset=1.4,
                  wait_for_subscribers=1)
    executor.add_node(rep)
    assert helpers.spin_until(executor, lambda: rep.loops >= 3, 5)
    assert not rep.finished
    rep.close()
    helpers.spin_for(executor, 0.1)
    stamps = [suite.stamp_ns(_decode(d)) for _, d in sink.got[suite.STATE]]
    assert stamps[:200] == 2 * list(range(1_400_000_000, 1_500_000_000, 1_000_000))
    rep.destroy_node()
    sink.destroy_node()


@pytest.mark.parametrize('rate', [1.0, 2.0])
def test_timing_as_a_process(ros_context, executor, helpers, rate):
    sink = _sink(ros_context, [suite.STATE], raw=False)
    executor.add_node(sink)
    proc = helpers.start([helpers.bin_path('bag_replay'), '--ros-args',
                          '-p', f'bag_path:={BAG}', '-p', f'rate:={rate}',
                          '-p', 'wait_for_subscribers:=1', '-p', 'topics:=[/mre/state]'])
    # Arrival times are taken in this process's callbacks: keep a full garbage
    # collection of the test session's objects (100+ ms) out of the measurement.
    gc.collect()
    gc.disable()
    try:
        helpers.spin_until(executor, lambda: proc.poll() is not None, 30)
        helpers.spin_for(executor, 0.2)
    finally:
        gc.enable()
        code, log = helpers.stop(proc, signal.SIGINT)
    assert code == 0, log                           # exits by itself at the end
    got = sink.got[suite.STATE]
    assert len(got) >= 1495, f'{len(got)} of 1500 state samples arrived (best effort)'
    arrival = np.array([t for t, _ in got], dtype=np.int64)
    stamps = np.array([suite.stamp_ns(m) for _, m in got], dtype=np.int64)
    # arrival minus schedule, about its median (the constant part is transport latency)
    schedule = (stamps - stamps[0]) / rate
    offset = (arrival - arrival[0] - schedule) / 1e6
    error_ms = offset - np.median(offset)
    # speed: the median slope over pairs half the run apart, which a stall of this
    # process (tens of ms on a loaded machine) cannot bend as it does a least-squares fit
    half = len(schedule) // 2
    slope = float(np.median((arrival[half:2 * half] - arrival[:half])
                            / (schedule[half:2 * half] - schedule[:half])))
    p50, p90, p99 = np.percentile(np.abs(error_ms), [50, 90, 99])
    print(f'\nreplay timing at rate {rate}: |arrival - schedule - median| p50 {p50:.3f} ms, '
          f'p90 {p90:.3f} ms, p99 {p99:.3f} ms, max {np.abs(error_ms).max():.3f} ms; '
          f'speed {slope:.5f} of the requested')
    # Timing figures are reported, not asserted: on a shared 2-core machine they follow
    # the host (the p50 bound once held here failed CI at 0.51 ms on a host that stalled
    # processes for 12 ms; `mre bench --replay` measures them). What is asserted holds
    # on any host: the speed, and the pacing. A stall makes the player catch up with a few
    # back-to-back messages, so the median gap between arrivals stays at the recorded
    # period over the rate; a player that sent in bursts would have a median gap near 0,
    # one that ignored the rate would be off by that factor.
    assert abs(slope - 1.0) < 0.01
    gap_ms = float(np.median(np.diff(arrival))) / 1e6
    period_ms = float(np.median(np.diff(stamps))) / 1e6 / rate
    assert 0.75 * period_ms < gap_ms < 1.25 * period_ms, (gap_ms, period_ms)
    assert np.all(np.diff(stamps) > 0)
