"""The shared pieces: stamp matching, loop statistics, message reading, road sampling,
and `mre run`'s translation of settings into parameter overrides."""
from __future__ import annotations

import argparse
import math

import numpy as np
import pytest

from mre_control.core.errors import ParameterError
from mre_sim.nodes.road_sampler import RoadSampler, format_options, parse_options
from mre_sim.simulation import config_from_settings, road_nodes


def test_stamp_matcher_pairs_by_stamp_in_any_order():
    from mre_control.ros.guard import StampMatcher
    m = StampMatcher(size=4)
    assert m.put(0, 10, 'a10') is None
    assert m.put(1, 20, 'b20') is None
    assert m.put(1, 10, 'b10') == ('a10', 'b10')
    assert m.put(0, 10, 'again') == 'repeat' and m.put(1, 5, 'x') == 'late'
    assert m.put(0, 20, 'a20') == ('a20', 'b20')
    for s in range(30, 90, 10):         # only one side: the buffer stays bounded
        m.put(0, s, s)
    assert len(m.buffers[0]) == 4 and m.unmatched == 2
    assert m.put(1, 80, 'b80') == (80, 'b80')
    assert m.unmatched == 5 and not m.buffers[0]     # the older ones are discarded


def test_stamp_matcher_gives_up_waiting_for_a_partner():
    from mre_control.ros.guard import StampMatcher
    m = StampMatcher()
    m.put(0, 5, 'a5')
    assert m.put(1, 10, 'b10') is None
    assert m.give_up(1, 10) == 'b10'             # answered without its partner
    assert m.unmatched == 1 and not m.buffers[0] and not m.buffers[1]
    assert m.put(0, 10, 'a10') == 'repeat' and m.put(1, 7, 'b7') == 'late'
    assert m.give_up(1, 99) is None and m.last == 10    # nothing buffered: no change
    assert m.put(0, 11, 'a11') is None and m.put(1, 11, 'b11') == ('a11', 'b11')


def test_loop_stats_counts_gaps_and_latency():
    from mre_control.ros.loop_stats import LoopStats
    s = LoopStats(1_000_000)
    for k in (0, 1, 2, 5, 6, 10):          # 2 + 3 samples missing
        s.sample(k * 1_000_000, 200_000 + k * 1000)
    w = s.window()
    assert w['samples'] == 6 and w['dropped'] == 5
    assert w['latency_max_ms'] == pytest.approx(0.21)
    assert w['run_latency_p50_ms'] == pytest.approx(0.2025, rel=0.03)
    quiet = LoopStats(1_000_000, latency=False)
    quiet.sample(0, 123)
    assert 'latency_p50_ms' not in quiet.window()


def test_read_state_rejects_malformed_messages():
    pytest.importorskip('rclpy')
    from sensor_msgs.msg import JointState

    from mre_control.ros.guard import read_state
    good = JointState(name=['sprung', 'unsprung', 'road', 'mre_coil'],
                      position=[1.0, 2.0, 3.0, 0.0], velocity=[4.0, 5.0, 6.0, 0.0],
                      effort=[0.0, 0.0, 0.0, 1.5])
    assert read_state(good) == (1.0, 4.0, 2.0, 5.0, 3.0, 1.5)
    reordered = JointState(name=['mre_coil', 'road', 'unsprung', 'sprung'],
                           position=[0.0, 3.0, 2.0, 1.0], velocity=[0.0, 6.0, 5.0, 4.0],
                           effort=[1.5, 0.0, 0.0, 0.0])
    assert read_state(reordered) == (1.0, 4.0, 2.0, 5.0, 3.0, 1.5)
    assert read_state(JointState(name=['sprung'], position=[1.0])) is None
    short = JointState(name=list(good.name), position=[1.0, 2.0], velocity=[0.0] * 4,
                       effort=[0.0] * 4)
    assert read_state(short) is None
    bad = JointState(name=list(good.name), position=[float('inf'), 2.0, 3.0, 0.0],
                     velocity=[0.0] * 4, effort=[0.0] * 4)
    assert read_state(bad) is None


@pytest.mark.parametrize('scenario, substeps, finite', [
    ('random', 1, True), ('chirp', 3, True), ('bump', 2, False), ('iso_D', 1, False)])
def test_road_sampler_equals_offline_road_nodes(scenario, substeps, finite):
    cfg = config_from_settings(scenario, duration=2.5, settings=[f'substeps={substeps}'])
    ref = road_nodes(cfg.road(), cfg.steps, cfg.dt, cfg.substeps)
    rs = RoadSampler(cfg.road(), cfg.dt, substeps, cfg.steps if finite else 0, block=700)
    m2 = 2 * substeps
    got = np.array([rs.nodes(k) for k in range(cfg.steps)])
    want = np.array([ref[m2 * k:m2 * k + m2 + 1] for k in range(cfg.steps)])
    if finite:     # one block, the offline call: bit-identical
        np.testing.assert_array_equal(got, want)
        assert rs.displacement(7) == ref[7 * m2]
    else:          # blocks of 700 steps: the same road to round-off (1e-14 m)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-14)


def test_road_options_round_trip():
    opts = parse_options('height=0.01, start=0,speed=5.5,road_class=C')
    assert opts == {'height': 0.01, 'start': 0, 'speed': 5.5, 'road_class': 'C'}
    assert parse_options(format_options(opts)) == opts
    assert parse_options('') == {}
    with pytest.raises(ParameterError, match='road'):
        parse_options('height')


def _args(**kw):
    base = dict(set=[], scenario=None, strategy=None, rate=None, lockstep=False,
                duration=None)
    return argparse.Namespace(**{**base, **kw})


def test_mre_run_settings_become_node_overrides():
    from mre_control.cli.run import build_overrides
    from mre_control.runtime.suite import default_params_file, read_params_file
    base = read_params_file(default_params_file())
    ov = build_overrides(_args(set=['k_sliding=5', 'nominal.k0a=2e4', 'road.start=0.2',
                                    'lam=3', 'observer.c6=2', 'plant.ms=3', 'substeps=2'],
                               strategy='passive', lockstep=True, scenario='sine'), base)
    ctrl, obs, drv, plant = (ov[n] for n in ('switching_controller', 'hysteresis_observer',
                                               'current_driver', 'plant_simulator'))
    assert ctrl['k_sliding'] == 5.0 and isinstance(ctrl['k_sliding'], float)
    assert ctrl['nominal.k0a'] == obs['nominal.k0a'] == drv['nominal.k0a'] == 2e4
    assert ctrl['lam'] == obs['lam'] == 3.0 and obs['c6'] == ctrl['observer.c6'] == 2.0
    assert plant['road'] == 'start=0.2' and plant['plant.ms'] == 3.0
    assert plant['substeps'] == 2 and plant['scenario'] == 'sine'
    assert plant['duration'] == 5.0                      # the scenario's default
    assert all(ov[n]['lockstep'] is True for n in ov)
    assert plant['initial_current'] == 0.0 and plant['min_subscribers'] == 4
    assert plant['wait_for_nodes'] == ('hysteresis_observer,switching_controller,'
                                       'current_driver,mre_run_monitor')
    recorded = build_overrides(_args(), base, extra_readers=['bag_recorder'],
                               monitor_subscribes=False)['plant_simulator']
    assert recorded['min_subscribers'] == 4 and recorded['wait_for_nodes'] == (
        'hysteresis_observer,switching_controller,current_driver,bag_recorder')
    with pytest.raises(ParameterError, match='no_such_gain'):
        build_overrides(_args(set=['no_such_gain=1']), base)
    with pytest.raises(ParameterError, match='substeps'):
        build_overrides(_args(set=['substeps=two']), base)


def test_rt_priority_is_applied_or_refused_with_a_warning():
    """MRE_RT_PRIORITY puts a control-path process under SCHED_FIFO where the privilege
    allows it, and otherwise warns and runs normally; a bad value is an error."""
    import os
    import subprocess
    import sys

    from mre_control.ros.process import apply_rt_priority
    assert apply_rt_priority({'MRE_RT_PRIORITY': '0'}) == 0
    for bad in ('abc', '100', '-1'):
        with pytest.raises(ValueError, match='MRE_RT_PRIORITY'):
            apply_rt_priority({'MRE_RT_PRIORITY': bad})
    code = ('import os; from mre_control.ros.process import apply_rt_priority; '
            'p = apply_rt_priority(); print(p, os.sched_getscheduler(0) == os.SCHED_FIFO)')
    done = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          env={**os.environ, 'MRE_RT_PRIORITY': '5'}, timeout=60)
    assert done.returncode == 0, done.stderr
    prio, fifo = done.stdout.split()
    if prio == '5':
        assert fifo == 'True'
    else:                              # no privilege: normal scheduling, and a warning
        assert (prio, fifo) == ('0', 'False') and 'SCHED_FIFO refused' in done.stderr


@pytest.mark.parametrize('var, value, reason', [('MRE_RT_PRIORITY', 'high', 'MRE_RT_PRIORITY'),
                                               ('MRE_CPUS', 'loop/side', 'CPU number')])
def test_a_node_refuses_a_bad_scheduling_setting(var, value, reason):
    import os
    import subprocess
    import sys
    done = subprocess.run([sys.executable, '-m', 'mre_control.nodes.current_driver'],
                          capture_output=True, text=True, timeout=60,
                          env={**os.environ, var: value})
    assert done.returncode == 2 and reason in done.stderr, done.stderr


def test_processes_off_the_control_path_take_a_higher_nice_priority():
    import os
    import subprocess
    import sys
    code = ('import os; from mre_control.ros.process import apply_rt_priority; '
            'print(apply_rt_priority(control_path=False))')
    done = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          env={**os.environ, 'MRE_RT_PRIORITY': '50'}, timeout=60)
    # FIFO 1 (below the loop), else nice -10, else 0 (no privilege)
    assert done.stdout.split()[0] in ('1', '-10', '0'), done.stdout + done.stderr


def test_with_rt_priority_0_the_background_runs_batch_and_the_loop_normal():
    """SCHED_BATCH off the loop (observer, recorder, bridge, monitor); the loop's
    processes go back to SCHED_OTHER even when they inherited SCHED_BATCH (``mre run``,
    their parent, is a background process)."""
    import os
    import subprocess
    import sys
    code = ('import os, sys; from mre_control.ros.process import apply_rt_priority; '
            'os.sched_setscheduler(0, int(sys.argv[1]), os.sched_param(0)); '
            'apply_rt_priority(control_path=sys.argv[2] == "loop", '
            'background=sys.argv[2] == "background"); print(os.sched_getscheduler(0))')
    env = {**os.environ, 'MRE_RT_PRIORITY': '0'}
    for start in (os.SCHED_OTHER, os.SCHED_BATCH):
        for role, want in (('background', os.SCHED_BATCH), ('loop', os.SCHED_OTHER)):
            done = subprocess.run([sys.executable, '-c', code, str(start), role], env=env,
                                  capture_output=True, text=True, timeout=60)
            assert done.returncode == 0, done.stderr
            assert int(done.stdout) == want, (start, role, done.stdout)


_THREADS_AFTER = (
    'import os, sys, threading, time; from mre_control.ros import process; '
    'stop = threading.Event(); early = threading.Thread(target=stop.wait); early.start(); '
    '{apply}; '
    'late = threading.Thread(target=stop.wait); late.start(); time.sleep(0.05); '
    'print(sorted({{(frozenset(os.sched_getaffinity(int(t))), os.sched_getscheduler(int(t))) '
    'for t in os.listdir("/proc/self/task")}}, key=str)); stop.set()')
"""A process that has a thread before the call and one after, and prints the (CPU set,
policy) pairs of all its threads: one pair if every thread was changed."""


def _threads_after(apply: str, env: dict[str, str]) -> tuple[str, str]:
    import os
    import subprocess
    import sys
    done = subprocess.run([sys.executable, '-c', _THREADS_AFTER.format(apply=apply)],
                          capture_output=True, text=True, timeout=60,
                          env={k: v for k, v in {**os.environ, **env}.items() if v is not None})
    assert done.returncode == 0, done.stderr
    return done.stdout.strip(), done.stderr


@pytest.mark.skipif(len(__import__('os').sched_getaffinity(0)) < 2, reason='needs 2 CPUs')
def test_cpu_affinity_pins_every_thread_to_the_loop_or_the_side():
    """MRE_CPUS: the loop's processes on the loop's CPUs, the others on the side's, every
    thread (one started before the call included) and those started after."""
    import os
    a, b = sorted(os.sched_getaffinity(0))[:2]
    for control_path, want in ((True, b), (False, a)):
        out, _ = _threads_after(f'process.apply_cpu_affinity(control_path={control_path})',
                                {'MRE_CPUS': f'{b}/{a}'})
        assert out.count('frozenset') == 1 and f'frozenset({{{want}}})' in out, out


def test_cpu_affinity_none_or_an_empty_side_leaves_the_process_where_it_was():
    import os

    from mre_control.ros.process import apply_cpu_affinity
    before = os.sched_getaffinity(0)
    assert apply_cpu_affinity({}) == frozenset()
    assert apply_cpu_affinity({'MRE_CPUS': 'none'}) == frozenset()
    assert apply_cpu_affinity({'MRE_CPUS': '0'}, control_path=False) == frozenset()
    assert os.sched_getaffinity(0) == before
    for bad in ('auto', 'x/0', '/0'):
        with pytest.raises(ValueError):
            apply_cpu_affinity({'MRE_CPUS': bad})


def test_a_cpu_that_cannot_be_used_is_a_warning_and_the_process_stays_unpinned():
    out, err = _threads_after('print(sorted(process.apply_cpu_affinity()))',
                              {'MRE_CPUS': '4095/0'})
    assert out.startswith('[]') and 'refused' in err and 'MRE_CPUS=4095/0' in err, (out, err)


def test_the_scheduling_policy_reaches_threads_started_before_the_call():
    """numpy starts threads at import, before a node's main() runs: they must not keep
    the policy inherited from ``mre run`` (SCHED_BATCH) on the loop."""
    import os
    out, _ = _threads_after('[os.sched_setscheduler(int(t), os.SCHED_BATCH, os.sched_param(0)) '
                            'for t in os.listdir("/proc/self/task")]; '
                            'process.apply_rt_priority(control_path=True)',
                            {'MRE_RT_PRIORITY': '0'})
    assert out.count('frozenset') == 1 and f', {os.SCHED_OTHER})' in out, out
    out, err = _threads_after('process.apply_rt_priority(control_path=True)',
                              {'MRE_RT_PRIORITY': None})         # the default: FIFO 50
    want = os.SCHED_OTHER if 'SCHED_FIFO refused' in err else os.SCHED_FIFO
    assert out.count('frozenset') == 1 and f', {want})' in out, (out, err)


def test_loop_stats_window_quantiles_follow_the_samples():
    """Window and run quantiles from the histograms: within a bin (2.3 %) of the exact
    ones, never above the maximum, and the window starts afresh after each call."""
    from mre_control.ros.loop_stats import LoopStats
    rng = np.random.default_rng(3)
    s = LoopStats(1_000_000)
    lat = rng.lognormal(np.log(400_000), 0.4, 2000).astype(np.int64)
    comp = rng.integers(20_000, 90_000, 2000)
    for k in range(2000):
        s.sample(k * 1_000_000, int(lat[k]), int(comp[k]))
    w = s.window()
    for key, q in (('latency_p50_ms', 50), ('latency_p99_ms', 99)):
        assert w[key] == pytest.approx(np.percentile(lat, q) / 1e6, rel=0.03), key
    assert w['latency_max_ms'] == lat.max() / 1e6
    assert w['compute_p50_us'] == pytest.approx(np.percentile(comp, 50) / 1e3, rel=0.03)
    assert w['compute_max_us'] == comp.max() / 1e3
    assert w['run_latency_p999_ms'] <= w['run_latency_max_ms']
    for k in range(2000, 2100):                 # a second window, all at 1 ms
        s.sample(k * 1_000_000, 1_000_000)
    w2 = s.window()
    assert w2['latency_p50_ms'] == pytest.approx(1.0, rel=0.03)
    assert w2['latency_max_ms'] == 1.0 and 'compute_p50_us' not in w2
    both = np.concatenate([lat, np.full(100, 1_000_000)])
    assert w2['run_latency_p50_ms'] == pytest.approx(np.percentile(both, 50) / 1e6, rel=0.03)
    assert w2['run_latency_max_ms'] == lat.max() / 1e6


def test_hist_quantiles_are_the_first_bins_whose_running_count_reaches_each_quantile():
    """Against numpy's cumsum + searchsorted (the formulation it replaced), on random,
    sparse and one-bin histograms."""
    from mre_control.ros.loop_stats import (
        _HIST_BINS,
        _HIST_LO_NS,
        _HIST_PER_DECADE,
        hist_quantiles,
    )
    rng = np.random.default_rng(7)
    qs = (0.5, 0.99, 0.999, 0.0, 1.0, 0.25)
    hists = [rng.integers(0, 3, _HIST_BINS + 1) * (rng.random(_HIST_BINS + 1) < p)
             for p in (1.0, 0.05, 0.01)]
    one = np.zeros(_HIST_BINS + 1, dtype=np.int64)
    one[123] = 7
    for hist in [*hists, one]:
        seen = np.cumsum(hist)
        bins = np.searchsorted(seen, np.maximum(np.asarray(qs) * seen[-1], 1), side='left')
        want = [_HIST_LO_NS * 10.0 ** (i / _HIST_PER_DECADE) if i else 0.0 for i in bins]
        assert hist_quantiles([int(c) for c in hist], qs) == want
    assert all(math.isnan(q) for q in hist_quantiles([0] * 10))


def test_diagnostics_cdr_is_the_message_rosbags_and_rclpy_serialize():
    """The hand-built CDR of /diagnostics: byte for byte what rosbags writes (exact, as
    rmw_fastrtps), and rclpy reads it back, for strings of every length mod 4 (each
    string's alignment depends on the ones before it), non-ASCII included."""
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.serialization import deserialize_message

    from mre_control.bag.schemas import typestore
    from mre_control.ros.diagnostics import diagnostic_array_cdr
    ts = typestore()
    Time, Header = ts.types['builtin_interfaces/msg/Time'], ts.types['std_msgs/msg/Header']
    Status = ts.types['diagnostic_msgs/msg/DiagnosticStatus']
    KV = ts.types['diagnostic_msgs/msg/KeyValue']
    Array = ts.types['diagnostic_msgs/msg/DiagnosticArray']
    cases = [('/plant_simulator', 'ok', {}),
             ('/n', 'missed_periods=9', {'a': '1', 'bb': '22', 'ccc': '333', 'dddd': ''}),
             ('/µ', 'dropped=1, late=2', {f'k{i}': 'x' * i for i in range(9)})]
    for stamp_ns, (name, message, values) in zip((0, 1_734_567_890_123_456_789, 999), cases):
        got = diagnostic_array_cdr(stamp_ns, name, 'mre_control', b'\x01', message, values)
        sec, nsec = divmod(stamp_ns, 1_000_000_000)
        msg = Array(header=Header(stamp=Time(sec=sec, nanosec=nsec), frame_id=''),
                    status=[Status(level=1, name=name, message=message,
                                   hardware_id='mre_control',
                                   values=[KV(key=k, value=v) for k, v in values.items()])])
        assert got == bytes(ts.serialize_cdr(msg, 'diagnostic_msgs/msg/DiagnosticArray'))
        back = deserialize_message(got, DiagnosticArray)
        (status,) = back.status
        assert (back.header.stamp.sec, back.header.stamp.nanosec) == (sec, nsec)
        assert (status.level, status.name, status.message) == (b'\x01', name, message)
        assert {kv.key: kv.value for kv in status.values} == values


def test_status_message_stamps_now_and_names_its_node():
    pytest.importorskip('rclpy')
    from diagnostic_msgs.msg import DiagnosticArray
    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node
    from rclpy.serialization import deserialize_message

    from mre_control.ros.diagnostics import StatusMessage
    ctx = Context()
    rclpy.init(context=ctx)
    try:
        node = Node('status_message_test', context=ctx)
        m = StatusMessage('/n')
        t0 = node.get_clock().now().nanoseconds
        msg = deserialize_message(m.cdr(node, b'\x01', 'warn', {'a': '3', 'b': '4'}),
                                  DiagnosticArray)
        (status,) = msg.status
        assert [(kv.key, kv.value) for kv in status.values] == [('a', '3'), ('b', '4')]
        assert (status.level, status.message, status.name, status.hardware_id) == (
            b'\x01', 'warn', '/n', 'mre_control')
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        assert t0 <= stamp <= node.get_clock().now().nanoseconds
        node.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)


def test_now_ns_reads_the_node_clock_real_or_simulated():
    """now_ns: the system clock's time for a ROS-time clock without simulated time (as
    the clock's own now()), the simulated time once use_sim_time is on (0 before the
    first /clock message)."""
    pytest.importorskip('rclpy')
    import time

    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    from mre_control.ros.stamps import now_ns
    ctx = Context()
    rclpy.init(context=ctx)
    try:
        node = Node('now_ns_test', context=ctx)
        before = node.get_clock().now().nanoseconds
        got = now_ns(node)
        assert before <= got <= node.get_clock().now().nanoseconds
        assert abs(got - time.time_ns()) < 50_000_000
        node.set_parameters([Parameter('use_sim_time', value=True)])
        assert node.get_clock().ros_time_is_active
        assert now_ns(node) == node.get_clock().now().nanoseconds == 0
        node.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)


def test_unset_rt_priority_is_fifo_50_and_mlockall_where_permitted():
    """As ros2_control's controller_manager: SCHED_FIFO 50 and locked memory by default."""
    import os
    import subprocess
    import sys
    code = ('import os; from mre_control.ros.process import apply_rt_priority; '
            'p = apply_rt_priority(); print(p, os.sched_getscheduler(0) == os.SCHED_FIFO, '
            '[l for l in open("/proc/self/status") if l.startswith("VmLck")][0].split()[1])')
    env = {k: v for k, v in os.environ.items() if k != 'MRE_RT_PRIORITY'}
    done = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          env=env, timeout=60)
    assert done.returncode == 0, done.stderr
    prio, fifo, locked_kb = done.stdout.split()
    if prio == '50':
        assert fifo == 'True'
        assert int(locked_kb) > 10_000 or 'mlockall refused' in done.stderr
    else:
        assert (prio, fifo) == ('0', 'False') and 'SCHED_FIFO refused' in done.stderr


def test_without_the_privilege_one_warning_and_normal_scheduling(monkeypatch, capsys):
    """EPERM from sched_setscheduler (simulated: this sandbox runs as root): the
    documented fallback, SCHED_OTHER for the loop, and one line that says how."""
    import os

    from mre_control.ros import process

    def refuse(tid, policy, param):
        if policy == os.SCHED_FIFO:
            raise PermissionError(1, 'Operation not permitted')
        calls.append(policy)
    calls = []
    monkeypatch.setattr(os, 'sched_setscheduler', refuse)
    assert process.apply_rt_priority({}, control_path=True) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'SCHED_FIFO refused' in err[0] and 'MRE_RT_PRIORITY=0' in err[0]
    assert calls and set(calls) == {os.SCHED_OTHER}
    assert process.rt_permitted(50) is not None


def test_mre_run_warns_once_and_runs_every_process_normally(monkeypatch, capsys):
    import argparse

    from mre_control.cli import run as run_cli
    from mre_control.ros import process
    monkeypatch.setattr(process, 'rt_permitted', lambda prio: 'Operation not permitted')
    monkeypatch.delenv('MRE_RT_PRIORITY', raising=False)
    args = argparse.Namespace(rt_priority=None)
    run_cli._rt_fallback(args)
    err = capsys.readouterr().err.strip().splitlines()
    assert args.rt_priority == 0                       # every child: MRE_RT_PRIORITY=0
    assert len(err) == 1 and 'SCHED_FIFO priority 50 not permitted' in err[0]
    args = argparse.Namespace(rt_priority=0)           # off: nothing to say
    run_cli._rt_fallback(args)
    assert capsys.readouterr().err == ''
