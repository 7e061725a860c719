"""state_estimator in-process: fusion by stamp, the core's numbers, bad and missing input,
parameters."""
from __future__ import annotations

import math

import numpy as np
import pytest
from rclpy.parameter import Parameter

pytestmark = pytest.mark.ros

T0 = 1_000_000_000_000          # an arbitrary run start [ns]
DT_NS = 1_000_000               # 1 kHz


def _imu(stamp: int, az: float, covariance=None):
    from sensor_msgs.msg import Imu

    from mre_control.ros.stamps import set_stamp
    m = Imu()
    m.linear_acceleration.z = az
    if covariance is not None:
        m.linear_acceleration_covariance = [float(c) for c in covariance]
    set_stamp(m.header.stamp, stamp)
    return m


def _joint(stamp: int, names, position=(), effort=()):
    from sensor_msgs.msg import JointState

    from mre_control.ros.stamps import set_stamp
    m = JointState(name=list(names), position=list(position), effort=list(effort))
    set_stamp(m.header.stamp, stamp)
    return m


class Rig:
    """The estimator node, publishers of its inputs, and its outputs collected."""

    def __init__(self, ros, **params):
        from sensor_msgs.msg import JointState

        from mre_control.nodes.state_estimator import StateEstimatorNode
        from mre_control.ros.topics import TOPICS, command_qos, sensor_qos
        overrides = {'min_subscribers': 1, 'wait_for_nodes': '', 'sensors': 'typical',
                     **params}
        self.ros = ros
        self.node = ros.add(StateEstimatorNode(
            context=ros.context,
            parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()]))
        self.out = ros.collect(JointState, TOPICS['state'], sensor_qos())
        assert ros.spin_until(lambda: self.node.sensor_subs), 'never subscribed'
        from sensor_msgs.msg import Imu
        qos = sensor_qos(reliable=bool(params.get('lockstep')))  # as the node takes them
        self.pubs = {'acc_s': ros.publisher(Imu, TOPICS['sprung_imu'], qos),
                     'acc_u': ros.publisher(Imu, TOPICS['unsprung_imu'], qos),
                     'deflection': ros.publisher(JointState, TOPICS['deflection'], qos)}
        self.current = ros.publisher(JointState, TOPICS['current'], command_qos())
        # matched before the first sample: a best-effort message sent before discovery
        # is lost, which a loaded machine made likely
        assert ros.spin_until(lambda: all(p.get_subscription_count() for p in
                                          (*self.pubs.values(), self.current))), 'no match'

    def sample(self, k: int, acc_s=None, acc_u=None, deflection=None, names=('absorber',),
               expect: bool = True, covariance=(None, None)):
        """Publish the channels given of sample k (the Imus with ``covariance``, None:
        all zeros); return /mre/state's answer."""
        n = len(self.out)
        stamp = T0 + k * DT_NS
        for key, value, cov in (('acc_s', acc_s, covariance[0]), ('acc_u', acc_u, covariance[1])):
            if value is not None:
                self.pubs[key].publish(_imu(stamp, value, cov))
        if deflection is not None:
            self.pubs['deflection'].publish(_joint(stamp, names, [deflection]))
        got = self.ros.spin_until(lambda: len(self.out) > n, timeout=5.0 if expect else 0.3)
        assert got == expect, f'sample {k}'
        return self.out[-1] if expect else None

    def command(self, k: int, current: float) -> None:
        """The driver's current for sample k (the period after it)."""
        self.current.publish(_joint(T0 + k * DT_NS, ('mre_coil',), effort=[current]))
        self.ros.spin_until(lambda: self.node.currents and
                            self.node.currents[-1][0] == T0 + k * DT_NS, timeout=2.0)


def _core(grade='typical'):
    from mre_control.core.estimator import EstimatorParams, StateEstimator
    from mre_control.core.sensors import sensor_suite
    return StateEstimator(EstimatorParams(), sensor_suite(grade), 1e-3)


def _readings(n: int, seed: int = 3):
    """Raw samples of a 3 Hz motion through the typical sensors (their own model)."""
    from mre_control.core.sensors import SensorSampler, sensor_suite
    sampler = SensorSampler(sensor_suite('typical'), 1e-3, seed)
    t = np.arange(n) * 1e-3
    w = 2 * math.pi * 3.0
    return [sampler.sample(-w * w * 2e-3 * math.sin(w * tk), -w * w * 1e-3 * math.sin(w * tk),
                           1e-3 * math.sin(w * tk)) for tk in t]


def _state(msg):
    from mre_control.ros.guard import read_state
    return read_state(msg)


def test_state_equals_the_core_with_the_applied_current(ros):
    rig = Rig(ros)
    core = _core()
    currents = [0.0, 1.0, 2.5, 0.5, 3.0, 1.5] * 4
    applied = 0.0
    for k, raw in enumerate(_readings(len(currents))):
        msg = rig.sample(k, *raw)
        e = core.update(*raw, applied)
        xs, vs, xu, vu, zr, current = _state(msg)
        assert (xs, vs, xu, vu) == (e.xs, e.vs, e.xu, e.vu), k
        assert current == applied and zr == 0.0
        from mre_control.ros.stamps import stamp_to_ns
        assert stamp_to_ns(msg.header.stamp) == T0 + k * DT_NS
        rig.command(k, currents[k])
        applied = currents[k]
    assert abs(core.x[1]) > 1e-4       # it moved: the comparison is not of zeros


def test_bad_readings_are_counted_and_never_reach_the_state(ros):
    from mre_control.core.sensors import sensor_suite
    rig = Rig(ros)
    core = _core()
    rail = sensor_suite('typical').acc_u.rails[1]
    raws = _readings(8)
    bad = {2: (math.nan, raws[2][1], raws[2][2]),          # non-finite
           3: (raws[3][0], rail, raws[3][2]),              # saturated
           4: (raws[4][0], raws[4][1], math.inf)}
    for k, raw in enumerate(raws):
        raw = bad.get(k, raw)
        msg = rig.sample(k, *raw)
        e = core.update(*raw)
        assert all(math.isfinite(v) for v in _state(msg))
        assert _state(msg)[:4] == (e.xs, e.vs, e.xu, e.vu)
    # a malformed deflection message (no absorber joint) is the channel's missing reading
    msg = rig.sample(8, *raws[0][:2], deflection=0.0, names=('other',))
    e = core.update(*raws[0][:2], None)
    assert _state(msg)[:4] == (e.xs, e.vs, e.xu, e.vu)
    rejected = rig.node.core.rejected
    assert rejected['acc_s_non_finite'] == 1 and rejected['acc_u_range'] == 1
    assert rejected['deflection_non_finite'] == 1 and rejected['deflection_missing'] == 1
    assert rig.node.counters['malformed'] == 1
    values = rig.node._extra()
    assert values['rejected_acc_s_non_finite'] == 1 and values['malformed'] == 1


def _cov(zz: float, xx: float = 0.0):
    return [xx, 0, 0, 0, 0, 0, 0, 0, zz]


def test_an_imu_s_own_covariance_is_the_noise_of_its_reading(ros):
    # Each Imu's linear_acceleration_covariance[8] is its reading's variance; all zeros
    # is "unknown" (the grade's); -1 in element 0 is "no linear acceleration in this
    # message" (the reading is missing); a negative or non-finite one is counted and the
    # grade's used (sensor_msgs/Imu.msg).
    rig = Rig(ros)
    core = _core()
    v_big = 50 * sensor_suite_variance()
    cases = [((_cov(v_big), _cov(v_big / 4)), (v_big, v_big / 4), (True, True)),
             ((None, None), (None, None), (True, True)),
             ((_cov(0.0, xx=-1.0), None), (None, None), (False, True)),
             ((_cov(-3.0), _cov(math.nan)), (None, None), (True, True)),
             ((_cov(v_big), _cov(1e-12)), (v_big, 1e-12), (True, True))] * 6
    for k, (raw, (cov, want_var, used)) in enumerate(zip(_readings(len(cases)), cases)):
        msg = rig.sample(k, *raw, covariance=cov)
        readings = [raw[i] if used[i] else None for i in (0, 1)]
        e = core.update(*readings, raw[2], 0.0, (*want_var, None))
        assert _state(msg)[:4] == (e.xs, e.vs, e.xu, e.vu), k
    # the variance matters (the comparison above is not of a term the core ignores)
    grade, told = _core(), _core()
    for raw in _readings(10):
        a = grade.update(*raw)
        b = told.update(*raw, 0.0, (v_big, v_big / 4, None))
    assert (a.xs, a.vs) != (b.xs, b.vs)
    counters = rig.node.counters
    assert counters['acceleration_not_provided_acc_s'] == 6
    assert counters['bad_covariance_acc_s'] == 6 and counters['bad_covariance_acc_u'] == 6
    assert rig.node.core.rejected['acc_s_missing'] == 6
    values = rig.node._extra()
    assert values['bad_covariance_acc_u'] == 6


def sensor_suite_variance() -> float:
    from mre_control.core.sensors import sensor_suite
    return sensor_suite('typical').acc_s.white_variance(1e-3)


def test_missing_sensor_warns_and_the_state_goes_on(ros):
    from diagnostic_msgs.msg import DiagnosticStatus
    rig = Rig(ros, sensor_timeout=1.0, missing_limit=5)   # well above a loaded stall
    raws = _readings(400)
    for k in range(3):
        rig.sample(k, *raws[k])
    # the deflection sensor stops: each sample waits for it until a newer one arrives,
    # then, once it is declared missing (sensor_timeout), is processed at once
    rig.sample(3, *raws[3][:2], expect=False)
    rig.sample(4, *raws[4][:2])                         # sample 3 answered (incomplete)
    k, outs = 5, []
    while not rig.node.missing and k < 300:
        rig.sample(k, *raws[k][:2])
        ros.spin_for(0.005)
        k += 1
    assert rig.node.missing == {'deflection'}
    level, message = rig.node._level(rig.node._extra())
    assert level == DiagnosticStatus.WARN and 'deflection' in message
    for k in range(k, k + 10):                          # now answered without waiting
        outs.append(rig.sample(k, *raws[k][:2]))
    assert all(all(math.isfinite(v) for v in _state(m)) for m in outs)
    assert rig.node.output.degraded            # after missing_limit samples without it
    assert rig.node.core.rejected['deflection_missing'] >= 10
    assert rig.node.counters['incomplete'] >= 1
    # it comes back: its next message clears "missing", and the samples after it are
    # answered from all three channels again, not degraded
    # (the sample it comes back in may be answered before its message is taken: the
    # channels race, and it was missing then)
    rig.sample(k + 1, *raws[k + 1])
    assert ros.spin_until(lambda: not rig.node.missing, timeout=2.0)
    incomplete = rig.node.counters['incomplete']
    outs = [rig.sample(j, *raws[j]) for j in range(k + 2, k + 5)]
    assert rig.node.counters['incomplete'] == incomplete     # all three channels each
    assert not rig.node.output.degraded        # past the deflection's delay (1 sample)
    assert all(math.isfinite(_state(m)[0]) for m in outs)


def test_in_lockstep_a_stall_does_not_make_a_sensor_missing(ros):
    """Lockstep: a channel late by far more than sensor_timeout (a stalled machine)
    is waited for, so the sample is answered from all three channels."""
    rig = Rig(ros, sensor_timeout=0.05, lockstep=True)
    raws = _readings(4)
    for k in range(2):
        rig.sample(k, *raws[k])
        rig.command(k, 0.0)              # in lockstep the next sample waits for it
    rig.sample(2, *raws[2][:2], expect=False)          # the deflection is late ...
    ros.spin_for(0.5)                                  # ... 10x sensor_timeout
    assert rig.node.missing == set()
    rig.pubs['deflection'].publish(_joint(T0 + 2 * DT_NS, ('absorber',), [raws[2][2]]))
    assert ros.spin_until(lambda: len(rig.out) == 3, timeout=5.0)
    assert rig.node.counters['incomplete'] == 0
    assert rig.node.core.rejected['deflection_missing'] == 0


def test_refused_parameter_leaves_the_node_unchanged(ros):
    rig = Rig(ros)
    before = rig.node.core.params
    res = rig.node.set_parameters([Parameter('washout_hz', value=50.0)])[0]
    assert res.successful is False and res.reason
    res = rig.node.set_parameters([Parameter('model', value='quarter_car')])[0]
    assert res.successful is False and 'read-only' in res.reason.lower()
    assert rig.node.core.params is before
    res = rig.node.set_parameters([Parameter('acc_sd_floor', value=0.03)])[0]
    assert res.successful is True
    assert rig.node.core.params.acc_sd_floor == 0.03
    assert rig.node.core._var_s == pytest.approx(0.03 ** 2)     # the noise model rebuilt
