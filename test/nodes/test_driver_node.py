"""current_driver in-process: the inverse model's numbers, stamps, watchdog, parameters."""
from __future__ import annotations

import time

import pytest
from rclpy.parameter import Parameter

pytestmark = pytest.mark.ros

T0 = 3_000_000_000_000
DT_NS = 1_000_000

# (xs, vs, xu, vu, force command u)
SAMPLES = [(0.002, 0.05, 0.0005, 0.01, 15.0), (0.0022, 0.04, 0.0006, 0.012, -3.0),
           (0.0021, -0.03, 0.0007, 0.01, 40.0), (0.0019, -0.05, 0.0008, 0.0, 1e6)]


def _driver(ros, **overrides):
    from geometry_msgs.msg import WrenchStamped
    from sensor_msgs.msg import JointState

    from mre_control.nodes.common import TOPICS, command_qos, sensor_qos
    from mre_control.nodes.current_driver import CurrentDriverNode
    node = ros.add(CurrentDriverNode(
        context=ros.context,
        parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()]))
    out = ros.collect(JointState, TOPICS['current'], command_qos())
    assert ros.spin_until(lambda: node.state_sub is not None), 'never subscribed'
    state_pub = ros.publisher(JointState, TOPICS['state'], sensor_qos())
    force_pub = ros.publisher(WrenchStamped, TOPICS['force'], command_qos())
    return node, state_pub, force_pub, out


@pytest.fixture
def driver(ros):
    return _driver(ros)


def _step(ros, msgs, drv, k, sample, applied=0.0, send_force=True, expect=True):
    _, state_pub, force_pub, out = drv
    xs, vs, xu, vu, u = sample
    n = len(out)
    state_pub.publish(msgs.state(T0 + k * DT_NS, xs, vs, xu, vu, current=applied))
    if send_force:
        force_pub.publish(msgs.wrench(T0 + k * DT_NS, u))
    ok = ros.spin_until(lambda: len(out) > n, timeout=5.0 if expect else 0.3)
    assert ok == expect
    return out[-1] if expect else None


def test_current_equals_the_inverse_model(ros, msgs, driver):
    from mre_control.core.inverse import inverse_current
    from mre_control.core.params import PlantParams
    from mre_control.nodes.common import COIL_NAMES, stamp_to_ns
    nominal = PlantParams()
    prev = 1.25                       # what the plant holds before the first command
    currents = []
    for k, (xs, vs, xu, vu, u) in enumerate(SAMPLES):
        msg = _step(ros, msgs, driver, k, (xs, vs, xu, vu, u), applied=1.25 if k == 0 else prev)
        expected = inverse_current(u, xs - xu, vs - vu, nominal, 4.0, prev)
        assert stamp_to_ns(msg.header.stamp) == T0 + k * DT_NS
        assert list(msg.name) == list(COIL_NAMES)
        assert msg.effort[0] == expected
        assert 0.0 <= msg.effort[0] <= 4.0
        prev = expected
        currents.append(expected)
    assert currents[-1] == 4.0          # an unreachable request saturates at i_max
    assert len(set(currents)) > 2


def test_i_prefer_is_the_last_command_not_the_applied_current(ros, msgs, driver):
    """After the first sample the driver prefers its own last command (I_{k-1})."""
    from mre_control.core.inverse import inverse_current
    from mre_control.core.params import PlantParams
    first = _step(ros, msgs, driver, 0, SAMPLES[0])
    xs, vs, xu, vu, u = SAMPLES[1]
    msg = _step(ros, msgs, driver, 1, SAMPLES[1], applied=3.9)
    assert msg.effort[0] == inverse_current(u, xs - xu, vs - vu, PlantParams(), 4.0,
                                            first.effort[0])


def test_watchdog_commands_the_failsafe_current(ros, msgs):
    drv = _driver(ros, watchdog_timeout=0.05, failsafe_current=0.5)
    node = drv[0]
    _step(ros, msgs, drv, 0, SAMPLES[0])
    # samples keep coming, force commands stop
    msg = _step(ros, msgs, drv, 1, SAMPLES[1], send_force=False, expect=False)
    time.sleep(0.06)
    msg = _step(ros, msgs, drv, 2, SAMPLES[2], send_force=False)
    assert msg.effort[0] == 0.5 and node.tripped
    assert node.stats.totals['watchdog_trips'] == 1
    # Commands return: the sample that arrives before its command still gets the
    # failsafe current, then the command's current follows with the same stamp (the
    # plant takes the newer value for the same sample); normal operation resumes.
    out = drv[3]
    n = len(out)
    _step(ros, msgs, drv, 3, SAMPLES[3])
    assert ros.spin_until(lambda: len(out) >= n + 2, timeout=2.0)
    assert [m.effort[0] for m in out[n:]] == [0.5, 4.0]
    assert not node.tripped
    msg = _step(ros, msgs, drv, 4, SAMPLES[0])
    assert msg.effort[0] != 0.5 and len(out) == n + 3


def test_watchdog_is_off_in_lockstep(ros, msgs):
    drv = _driver(ros, watchdog_timeout=0.01, lockstep=True)
    _step(ros, msgs, drv, 0, SAMPLES[0])
    time.sleep(0.03)
    _step(ros, msgs, drv, 1, SAMPLES[1], send_force=False, expect=False)
    assert not drv[0].tripped


def _all_params(node):
    return {name: node.get_parameter(name).value for name in node.specs}


@pytest.mark.parametrize('name, value, reason', [
    ('failsafe_current', 5.0, 'failsafe_current'),    # core rule: <= i_max
    ('i_max', 0.0, 'i_max'),                          # > 0
    ('watchdog_timeout', -0.1, 'out of range'),
    ('nominal.k0a', -5.0, 'out of range'),
    ('nominal.beta_a', 100.0, 'beta'),                # beta >= |gamma| violated
    ('lockstep', True, 'read-only'),
])
def test_invalid_set_is_refused_and_changes_nothing(ros, driver, name, value, reason):
    node = driver[0]
    before = _all_params(node)
    settings = node.settings
    result = node.set_parameters([Parameter(name, value=value)])[0]
    assert result.successful is False
    assert reason in result.reason, result.reason
    assert _all_params(node) == before and node.settings is settings


def test_valid_set_takes_effect_at_the_next_step(ros, msgs, driver):
    from mre_control.core.inverse import inverse_current
    from mre_control.core.params import PlantParams
    node = driver[0]
    first = _step(ros, msgs, driver, 0, SAMPLES[0])
    assert node.set_parameters([Parameter('i_max', value=2.0),
                                Parameter('nominal.c0b', value=20.0)])[1].successful
    xs, vs, xu, vu, u = SAMPLES[2]
    msg = _step(ros, msgs, driver, 1, SAMPLES[2])
    nominal = PlantParams(c0b=20.0)
    assert msg.effort[0] == inverse_current(u, xs - xu, vs - vu, nominal, 2.0, first.effort[0])
    assert msg.effort[0] == 2.0
