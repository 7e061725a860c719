"""Guards: sample admission, health check, current clamp / slew / watchdog."""
import math

from hypothesis import given, settings
from hypothesis import strategies as st
import pytest

from mre_control.core.errors import ParameterError
from mre_control.core.safety import CurrentGuard, CurrentGuardParams, SampleGate, state_is_healthy


def test_gate_accepts_a_clean_stream_and_counts_each_rejection():
    gate = SampleGate(3, max_future=0.5)
    assert gate.check(1000, [0.0, 1.0, 2.0], now_ns=1000) == ''
    assert gate.check(2000, [0.0, 1.0], now_ns=2000) == 'shape'
    assert gate.check(2000, [0.0, math.nan, 2.0], now_ns=2000) == 'non_finite'
    assert gate.check(3000, [0.0, math.inf, 2.0], now_ns=3000) == 'non_finite'
    assert gate.check(1000, [0.0, 1.0, 2.0], now_ns=3000) == 'duplicate'
    assert gate.check(500, [0.0, 1.0, 2.0], now_ns=3000) == 'stale'
    assert gate.check(int(2e9), [0.0, 1.0, 2.0], now_ns=3000) == 'future'
    assert gate.check(4000, [0.0, 1.0, 2.0], now_ns=4000) == ''
    assert gate.accepted == 2
    assert dict(gate.rejected) == {'shape': 1, 'non_finite': 2, 'duplicate': 1, 'stale': 1,
                                   'future': 1}
    assert gate.last_ns == 4000          # a rejected sample never moves the stamp


def test_health_check():
    assert state_is_healthy([0.0, -5.0, 1e3], limit=1e6)
    assert not state_is_healthy([0.0, math.nan], limit=1e6)
    assert not state_is_healthy([2e6], limit=1e6)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.floats(allow_nan=True, allow_infinity=True),
                          st.floats(0.0, 0.01)), min_size=1, max_size=40),
       st.floats(0.0, 100.0))
def test_current_always_within_limits_and_slew(commands, slew):
    p = CurrentGuardParams(i_max=4.0, slew_rate=slew, watchdog_timeout=0.005)
    guard = CurrentGuard(p, now=0.0)
    now, prev = 0.0, guard.current
    for requested, dt in commands:
        now += dt
        current = guard.command(requested, now)
        assert 0.0 <= current <= 4.0
        if slew > 0.0:
            assert abs(current - prev) <= slew * dt + 1e-12
        prev = current


def test_slew_limited_guard_without_a_start_time_holds_its_first_command():
    guard = CurrentGuard(CurrentGuardParams(slew_rate=100.0), current=1.0)
    assert guard.command(4.0, 10.0) == 1.0
    assert guard.command(4.0, 10.01) == pytest.approx(2.0)


def test_watchdog_trips_after_timeout_and_recovers():
    guard = CurrentGuard(CurrentGuardParams(watchdog_timeout=0.005, failsafe_current=0.5))
    assert guard.poll(0.0) is None                   # never armed before a first command
    guard.command(3.0, 0.000)
    assert guard.poll(0.004) is None
    assert guard.poll(0.006) == 0.5 and guard.tripped and guard.trips == 1
    assert guard.poll(0.010) == 0.5 and guard.trips == 1   # one trip, held
    assert guard.command(2.0, 0.011) == 2.0 and not guard.tripped
    assert guard.failsafe(0.012) == 0.5


@pytest.mark.parametrize('bad', [{'i_max': 0.0}, {'slew_rate': -1.0},
                                 {'watchdog_timeout': 0.0}, {'failsafe_current': 5.0},
                                 {'failsafe_current': math.nan}])
def test_guard_params_refused(bad):
    with pytest.raises(ParameterError, match=next(iter(bad))):
        CurrentGuardParams(**bad)
