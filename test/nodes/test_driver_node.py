"""current_driver in-process: the inverse model's numbers, stamps, the current guard
(clamp, slew limit, time-based watchdog, shutdown current), parameters."""
from __future__ import annotations

import math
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

    from mre_control.nodes.current_driver import CurrentDriverNode
    from mre_control.ros.topics import TOPICS, command_qos, sensor_qos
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
    # A long watchdog: the wall-clock watchdog must not answer between the test's steps.
    return _driver(ros, watchdog_timeout=10.0)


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
    from mre_control.ros.stamps import stamp_to_ns
    from mre_control.ros.topics import COIL_NAMES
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


WATCHDOG_S = 0.3
"""The watchdog timeout of the watchdog test [s]."""


def test_watchdog_commands_the_failsafe_current_by_the_clock(ros, msgs):
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

    from mre_control.ros.stamps import stamp_to_ns
    # 0.3 s: long enough that a step's answer is checked before the watchdog could trip
    drv = _driver(ros, watchdog_timeout=WATCHDOG_S, failsafe_current=0.5)
    node, out = drv[0], drv[3]
    diags = ros.collect(DiagnosticArray, '/diagnostics', 10)
    # Before the last command was sent, so the trip comes at least the watchdog's
    # timeout after it whatever the machine's load (a lower bound only).
    t_sent = time.monotonic()
    first = _step(ros, msgs, drv, 0, SAMPLES[0])
    assert first.effort[0] != 0.5 and not node.tripped
    # Nothing arrives any more (neither samples nor commands): the timer trips.
    n = len(out)
    assert ros.spin_until(lambda: len(out) > n, timeout=5.0)
    assert time.monotonic() - t_sent >= WATCHDOG_S
    assert ros.spin_until(lambda: len(out) >= n + 2, timeout=5.0)
    fails = out[n:]                 # re-published at every check while tripped
    # stamped with the newest sample seen: the plant applies currents for its own
    # samples only (a stamp of the driver's clock is ahead of them and was refused)
    assert all(m.effort[0] == 0.5 and stamp_to_ns(m.header.stamp) == T0 for m in fails)
    assert node.tripped and node.guard.trips == 1
    assert node.stats.totals['watchdog_trips'] == 1
    assert node._extra()['tripped_without_state']    # the plant stopped too (a run's end)
    node.diagnostics.publish()
    assert ros.spin_until(lambda: any(s.name.endswith('current_driver')
                                      for d in diags for s in d.status), timeout=5.0)
    status = [s for d in diags for s in d.status if s.name.endswith('current_driver')][-1]
    values = {kv.key: kv.value for kv in status.values}
    assert status.level == DiagnosticStatus.WARN and 'watchdog' in status.message
    assert values['watchdog'] == '1' and values['tripped'] == 'True'
    # Commands return: normal control resumes, the watchdog stays quiet, then re-trips.
    t_sent = time.monotonic()
    msg = _step(ros, msgs, drv, 1, SAMPLES[1])
    assert msg.effort[0] != 0.5 and stamp_to_ns(msg.header.stamp) == T0 + DT_NS
    assert not node.tripped
    n = len(out)
    assert ros.spin_until(lambda: node.tripped, timeout=5.0) and node.guard.trips == 2
    assert time.monotonic() - t_sent >= WATCHDOG_S    # not before the timeout again
    assert all(m.effort[0] == 0.5 for m in out[n:])   # nothing but the fail-safe since


@pytest.mark.parametrize('lockstep', [False, True])
def test_a_command_whose_sample_was_skipped_uses_the_newest_state(ros, msgs, lockstep):
    """Real time: the driver keeps only the newest state (control_depth 1), so when it
    fell behind, u_k arrives after state k+1 replaced state k. It answers u_k with the
    deflection and rate of k+1 rather than dropping the command; lockstep waits."""
    from mre_control.core.inverse import inverse_current
    from mre_control.core.params import PlantParams
    from mre_control.ros.stamps import stamp_to_ns
    drv = _driver(ros, watchdog_timeout=10.0, lockstep=lockstep)
    node, state_pub, force_pub, out = drv
    first = _step(ros, msgs, drv, 0, SAMPLES[0], applied=1.25)
    xs, vs, xu, vu, _ = SAMPLES[2]
    state_pub.publish(msgs.state(T0 + 2 * DT_NS, xs, vs, xu, vu))   # sample 1's is lost
    ros.spin_for(0.05)
    u1 = SAMPLES[1][4]
    force_pub.publish(msgs.wrench(T0 + DT_NS, u1))
    got = ros.spin_until(lambda: len(out) > 1, timeout=0.3 if lockstep else 5.0)
    if lockstep:
        assert not got and node.stats.totals.get('state_substituted', 0) == 0
        return
    assert got and stamp_to_ns(out[-1].header.stamp) == T0 + DT_NS   # the command's sample
    expected = inverse_current(u1, xs - xu, vs - vu, PlantParams(), 4.0, first.effort[0])
    assert out[-1].effort[0] == expected
    assert node.stats.totals['state_substituted'] == 1
    # sample 2's own command still finds its state
    msg = _step(ros, msgs, drv, 2, SAMPLES[2], send_force=True)
    assert stamp_to_ns(msg.header.stamp) == T0 + 2 * DT_NS
    assert msg.effort[0] == inverse_current(SAMPLES[2][4], xs - xu, vs - vu, PlantParams(),
                                            4.0, expected)
    assert node.stats.totals['state_substituted'] == 1


def test_a_trip_while_the_state_still_comes_is_not_the_loops_end(ros, msgs):
    """The controller went quiet, the plant did not: the trip is a real one, and
    ``tripped_without_state`` (what mre run leaves out of suite.watchdog_trips at the
    end of a finished run) stays False."""
    drv = _driver(ros, watchdog_timeout=WATCHDOG_S)
    node, state_pub = drv[0], drv[1]
    _step(ros, msgs, drv, 0, SAMPLES[0])
    xs, vs, xu, vu, _ = SAMPLES[1]
    k = 1
    deadline = time.monotonic() + 10.0
    while not node.tripped and time.monotonic() < deadline:
        state_pub.publish(msgs.state(T0 + k * DT_NS, xs, vs, xu, vu))
        k += 1
        ros.spin_for(0.02)
    assert node.tripped and node.stats.totals['watchdog_trips'] == 1
    assert node._extra()['tripped'] and not node._extra()['tripped_without_state']


def test_watchdog_waits_for_the_first_command(ros, msgs):
    """Not armed before the loop has started (the plant waits for its subscribers)."""
    drv = _driver(ros, watchdog_timeout=0.01)
    _step(ros, msgs, drv, 0, SAMPLES[0], send_force=False, expect=False)
    ros.spin_for(0.1)
    assert len(drv[3]) == 0 and not drv[0].tripped


def test_watchdog_is_off_in_lockstep(ros, msgs):
    drv = _driver(ros, watchdog_timeout=0.01, lockstep=True)
    _step(ros, msgs, drv, 0, SAMPLES[0])
    time.sleep(0.03)
    _step(ros, msgs, drv, 1, SAMPLES[1], send_force=False, expect=False)
    ros.spin_for(0.05)
    assert not drv[0].tripped and drv[0].watchdog_timer is None and len(drv[3]) == 1


def test_slew_limit_is_respected(ros, msgs):
    """Lockstep (the guard's clock is the stamp: 1 ms a sample): at most 0.5 A a step,
    exactly what the core's guard gives."""
    from mre_control.core.inverse import inverse_current
    from mre_control.core.params import PlantParams
    from mre_control.core.safety import CurrentGuard, CurrentGuardParams
    drv = _driver(ros, slew_rate=500.0, lockstep=True)
    guard = CurrentGuard(CurrentGuardParams(slew_rate=500.0), current=1.25, now=0.0)
    prev = 1.25
    samples = SAMPLES + SAMPLES[::-1] + [(0.0, 0.0, 0.0, 0.0, -1e6)] * 3
    for k, (xs, vs, xu, vu, u) in enumerate(samples):
        msg = _step(ros, msgs, drv, k, (xs, vs, xu, vu, u), applied=1.25)
        wanted = inverse_current(u, xs - xu, vs - vu, PlantParams(), 4.0, guard.current)
        expected = guard.command(wanted, k * DT_NS / 1e9)   # seconds since the first
        assert msg.effort[0] == expected
        assert abs(msg.effort[0] - prev) <= 0.5 + 1e-12
        assert 0.0 <= msg.effort[0] <= 4.0
        prev = msg.effort[0]
    assert drv[0].guard.current == prev


@pytest.mark.parametrize('u', [math.nan, math.inf, -math.inf])
def test_non_finite_force_is_rejected(ros, msgs, driver, u):
    node, out = driver[0], driver[3]
    _step(ros, msgs, driver, 0, SAMPLES[0])
    rejected = node.stats.totals['rejected']
    _step(ros, msgs, driver, 1, SAMPLES[1][:4] + (u,), expect=False)
    assert node.stats.totals['rejected'] == rejected + 1
    assert len(out) == 1 and math.isfinite(node.guard.current)


def test_out_of_range_force_stays_within_limits(ros, msgs, driver):
    node, out = driver[0], driver[3]
    forces = [1e12, -1e12, 1e308, -1e308, 0.0, 5e3, -5e3]
    for k, u in enumerate(forces):
        _step(ros, msgs, driver, k, SAMPLES[k % 4][:4] + (u,))
    assert node.set_parameters([Parameter('i_max', value=1.5)])[0].successful
    for k, u in enumerate(forces, start=len(forces)):
        _step(ros, msgs, driver, k, SAMPLES[k % 4][:4] + (u,))
    currents = [m.effort[0] for m in out]
    assert len(currents) == 2 * len(forces)
    assert all(0.0 <= c <= 4.0 for c in currents[:len(forces)])
    assert all(0.0 <= c <= 1.5 for c in currents[len(forces):])
    assert 4.0 in currents and 1.5 in currents and 0.0 in currents


def test_on_shutdown_publishes_the_failsafe_current_once(ros, msgs):
    from mre_control.ros.stamps import stamp_to_ns
    drv = _driver(ros, watchdog_timeout=10.0, failsafe_current=0.25)
    node, out = drv[0], drv[3]
    assert _step(ros, msgs, drv, 0, SAMPLES[3]).effort[0] == 4.0
    node.on_shutdown()
    node.on_shutdown()
    assert ros.spin_until(lambda: len(out) >= 2, timeout=5.0)
    ros.spin_for(0.05)
    assert [m.effort[0] for m in out] == [4.0, 0.25]
    assert stamp_to_ns(out[-1].header.stamp) == T0       # the newest sample's stamp


def test_on_shutdown_waits_for_the_control_path(ros, msgs):
    # The control path's thread holds its lock while it serves a message and publishes;
    # on_shutdown, called from another thread, must wait for it (CI once saw the two
    # publish through one C message at once: "Writer is in use by another thread").
    import threading
    drv = _driver(ros, watchdog_timeout=10.0, failsafe_current=0.25)
    node, out = drv[0], drv[3]
    _step(ros, msgs, drv, 0, SAMPLES[3])
    with node.path.lock:
        stopping = threading.Thread(target=node.on_shutdown)
        stopping.start()
        stopping.join(0.3)
        assert stopping.is_alive() and not node._stopped
    stopping.join(5.0)
    assert not stopping.is_alive() and node._stopped
    assert ros.spin_until(lambda: len(out) >= 2, timeout=5.0)
    assert out[-1].effort[0] == 0.25


def _all_params(node):
    return {name: node.get_parameter(name).value for name in node.specs}


@pytest.mark.parametrize('name, value, reason', [
    ('failsafe_current', 5.0, 'failsafe_current'),    # core rule: <= i_max
    ('i_max', 0.0, 'i_max'),                          # > 0
    ('watchdog_timeout', -0.1, 'out of range'),
    ('watchdog_timeout', 0.0, 'out of range'),         # > 0 (the core's rule too)
    ('slew_rate', -1.0, 'out of range'),
    ('nominal.k0a', -5.0, 'out of range'),
    ('nominal.beta_a', 100.0, 'beta'),                # beta >= |gamma| violated
    ('lockstep', True, 'read-only'),
])
def test_invalid_set_is_refused_and_changes_nothing(ros, driver, name, value, reason):
    node = driver[0]
    before = _all_params(node)
    settings = node.settings
    memory = (node.last_current, node.guard, node.matcher.last, node.watchdog_timer)
    result = node.set_parameters([Parameter(name, value=value)])[0]
    assert result.successful is False
    assert reason in result.reason, result.reason
    assert _all_params(node) == before and node.settings is settings
    assert (node.last_current, node.guard, node.matcher.last, node.watchdog_timer) == memory


def test_invalid_guard_combination_is_refused_and_changes_nothing(ros, msgs, driver):
    node = driver[0]
    _step(ros, msgs, driver, 0, SAMPLES[0])
    before, settings, guard_params = _all_params(node), node.settings, node.guard.params
    timer = node.watchdog_timer
    for params in ([Parameter('i_max', value=1.0), Parameter('failsafe_current', value=2.0)],
                   [Parameter('failsafe_current', value=3.0), Parameter('i_max', value=2.5)],
                   [Parameter('watchdog_timeout', value=0.5),
                    Parameter('failsafe_current', value=4.5)]):
        result = node.set_parameters_atomically(params)
        assert result.successful is False
        assert 'failsafe_current' in result.reason and 'i_max' in result.reason, result.reason
        assert _all_params(node) == before and node.settings is settings
        assert node.guard.params is guard_params and node.watchdog_timer is timer
    # a valid combination reaches the guard (and re-arms the timer)
    assert node.set_parameters_atomically([Parameter('i_max', value=1.0),
                                           Parameter('failsafe_current', value=0.5),
                                           Parameter('watchdog_timeout', value=0.2),
                                           Parameter('slew_rate', value=100.0)]).successful
    p = node.guard.params
    assert (p.i_max, p.failsafe_current, p.watchdog_timeout, p.slew_rate) == \
        (1.0, 0.5, 0.2, 100.0)
    if node.path.native:        # the watchdog is a deadline of the control path
        expected = node._origin_ns + (node.guard.last_valid_time + 0.2) * 1e9
        assert abs(node._watchdog_due() - expected) < 1e4
    else:
        assert node.watchdog_timer is not timer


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


def test_the_plant_applies_the_watchdogs_failsafe_current(ros):
    """The real plant (real time) and driver in one graph; force commands answer the
    plant's samples for a while, then stop: the plant applies the fail-safe current, and
    refuses none of the watchdog's currents. (Stamped by the driver's clock, ahead of the
    plant's newest sample, they were refused as stale until one happened to arrive after
    the plant's next sample.)"""
    from geometry_msgs.msg import WrenchStamped
    from sensor_msgs.msg import JointState

    from mre_control.nodes.current_driver import CurrentDriverNode
    from mre_control.ros.topics import TOPICS, command_qos, sensor_qos
    from mre_sim.nodes.plant_simulator import PlantSimulatorNode
    driver = ros.add(CurrentDriverNode(context=ros.context, parameter_overrides=[
        Parameter('watchdog_timeout', value=0.05), Parameter('failsafe_current', value=0.3)]))
    plant = ros.add(PlantSimulatorNode(context=ros.context, parameter_overrides=[
        Parameter('min_subscribers', value=2), Parameter('startup_settle', value=0.0),
        Parameter('wait_for_nodes', value='current_driver')]))
    force_pub = ros.helper.create_publisher(WrenchStamped, TOPICS['force'], command_qos())
    answering = {'on': True, 'n': 0}

    def answer(state: JointState) -> None:      # a controller that saturates the coil
        if answering['on']:
            force = WrenchStamped()
            force.header.stamp = state.header.stamp
            force.wrench.force.z = 1e6
            force_pub.publish(force)
            answering['n'] += 1

    ros.helper.create_subscription(JointState, TOPICS['state'], answer, sensor_qos())
    assert ros.spin_until(lambda: answering['n'] >= 200 and plant.current == 4.0, 20.0), \
        (answering, plant.current)
    answering['on'] = False                      # the controller dies
    assert ros.spin_until(lambda: driver.tripped, 5.0)
    assert ros.spin_until(lambda: plant.current == 0.3, 2.0), (plant.current, plant.counters)
    ros.spin_for(0.2)
    assert plant.current == 0.3 and driver.tripped
    # every fail-safe current was taken at once: none refused as stale
    assert plant.counters['stale'] == 0, plant.counters
