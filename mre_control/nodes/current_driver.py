"""current_driver: the inverse model of section 2.3
(:func:`mre_control.core.inverse.inverse_current`) as a ROS node, with a watchdog.

Holds ``/mre/state`` sample k (deflection and rate) and ``/mre/force_cmd`` u_k, matched
by stamp, and publishes ``/mre/current_cmd`` (JointState ``mre_coil``, ``effort`` =
I_k [A] in [0, i_max]) with the sample's stamp:
``I_k = inverse_current(u_k, x_k, v_k, nominal, i_max, i_prefer=I_{k-1})``.

Watchdog (real time only): when samples keep arriving but no force command has come for
``watchdog_timeout`` seconds, every new sample is answered with ``failsafe_current``
(default 0 A: a de-energised coil is the absorber's softest passive state, reached
without power or a working controller) until commands return. In lockstep the plant's
``lockstep_timeout`` plays that role.
"""
from __future__ import annotations

import time
from typing import Any, Sequence

from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

from mre_control.core.errors import ParameterError
from mre_control.core.inverse import inverse_current
from mre_control.core.params import PlantParams
from mre_control.nodes.common import (
    ACCEPTED,
    COIL_NAMES,
    TOPICS,
    Diagnostics,
    LoopStats,
    StampMatcher,
    WhenMatched,
    command_qos,
    declare_specs,
    default_level,
    group,
    now_ns,
    overlay,
    read_state,
    refused,
    run_nodes,
    sensor_qos,
    set_stamp,
    stamp_to_ns,
)
from mre_control.nodes.specs import driver_specs


class DriverSettings:
    """The driver's validated settings (nominal model, limit, watchdog)."""

    def __init__(self, values: dict[str, Any]):
        self.nominal = PlantParams(**group(values, 'nominal'))
        self.i_max = float(values['i_max'])
        if not self.i_max > 0.0:
            raise ParameterError('i_max', self.i_max, '> 0 A')
        self.failsafe_current = float(values['failsafe_current'])
        if not 0.0 <= self.failsafe_current <= self.i_max:
            raise ParameterError('failsafe_current', self.failsafe_current,
                                 f'in [0, i_max={self.i_max}] A')
        self.watchdog_ns = int(float(values['watchdog_timeout']) * 1e9)


class CurrentDriverNode(Node):
    """Thin wrapper: (state, u) of one stamp -> ``inverse_current`` -> coil current."""

    def __init__(self, **kwargs: Any):
        super().__init__('current_driver', **kwargs)
        self.specs = {s.name: s for s in driver_specs()}
        self.values = declare_specs(self, list(self.specs.values()))
        v = self.values
        self.settings = DriverSettings(v)
        self.lockstep = bool(v['lockstep'])
        self.dt_ns = int(round(1e9 / v['rate_hz']))
        depth = int(v['qos_depth'])
        self.pub = self.create_publisher(JointState, TOPICS['current'], command_qos(depth))
        self._out = JointState(name=list(COIL_NAMES))
        self.matcher = StampMatcher()
        self.last_current: float | None = None
        self._last_force_mono: int | None = None
        self.tripped = False
        self.stats = LoopStats(self.dt_ns, latency=not v['lockstep'])
        self.diagnostics = Diagnostics(self, self.stats, level=self._level, extra=self._extra)
        self.state_sub = self.force_sub = None
        self._gate = WhenMatched(self, [self.pub], self._subscribe)
        self.add_on_set_parameters_callback(self._on_set)

    def _subscribe(self) -> None:
        depth = int(self.values['qos_depth'])
        self.force_sub = self.create_subscription(
            WrenchStamped, TOPICS['force'], self._on_force, command_qos(depth))
        self.state_sub = self.create_subscription(
            JointState, TOPICS['state'], self._on_state, sensor_qos(depth))

    def _on_set(self, params: Sequence[Parameter]) -> SetParametersResult:
        try:
            cand = overlay(self.values, params, self.specs)
            settings = DriverSettings(cand)
        except (ParameterError, TypeError, ValueError) as exc:
            return refused(exc)
        self.values = cand
        self.settings = settings
        return ACCEPTED

    def _extra(self) -> dict[str, Any]:
        return {'tripped': self.tripped, 'unmatched': self.matcher.unmatched,
                'current_a': self.last_current if self.last_current is not None else 0.0}

    def _level(self, values: dict[str, Any]) -> tuple[bytes, str]:
        from diagnostic_msgs.msg import DiagnosticStatus
        if self.tripped:
            return DiagnosticStatus.ERROR, 'watchdog: no force command, failsafe current'
        return default_level(values)

    def _publish(self, stamp: int, current: float) -> None:
        set_stamp(self._out.header.stamp, stamp)
        self._out.effort = [current]
        self.pub.publish(self._out)
        self.last_current = current

    def _on_state(self, msg: JointState) -> None:
        sample = read_state(msg)
        if sample is None:
            self.stats.count('rejected')
            return
        stamp = stamp_to_ns(msg.header.stamp)
        if self.last_current is None:
            self.last_current = sample[5]    # I_{-1}: what the plant holds at the start
        self._put(0, stamp, (sample[0] - sample[2], sample[1] - sample[3]))
        s = self.settings
        if (not self.lockstep and s.watchdog_ns > 0 and self._last_force_mono is not None
                and stamp > (self.matcher.last or 0)
                and time.monotonic_ns() - self._last_force_mono > s.watchdog_ns):
            if not self.tripped:
                self.tripped = True
                self.stats.count('watchdog_trips')
                self.get_logger().error(
                    f'watchdog: no force command for {s.watchdog_ns / 1e9:g} s; commanding '
                    f'failsafe_current={s.failsafe_current} A')
            self._publish(stamp, s.failsafe_current)

    def _on_force(self, msg: WrenchStamped) -> None:
        u = msg.wrench.force.z
        if not (u == u and abs(u) != float('inf')):
            self.stats.count('rejected')
            return
        self._last_force_mono = time.monotonic_ns()
        self._put(1, stamp_to_ns(msg.header.stamp), u)

    def _put(self, i: int, stamp: int, value: Any) -> None:
        got = self.matcher.put(i, stamp, value)
        if got is None:
            return
        if got == 'repeat':
            self.stats.count('repeats')
            self.pub.publish(self._out)       # a re-sent sample: answer it again
            return
        if got == 'late':
            self.stats.count('late')
            return
        recv = now_ns(self)
        t_start = time.perf_counter_ns()
        (x, v), u = got
        s = self.settings
        if self.tripped:
            self.tripped = False
            self.get_logger().info('watchdog: force commands are back')
        current = float(inverse_current(u, x, v, s.nominal, s.i_max, self.last_current))
        current = min(max(current, 0.0), s.i_max)
        self._publish(stamp, current)
        self.stats.sample(stamp, recv - stamp, time.perf_counter_ns() - t_start)


def main(args: Sequence[str] | None = None) -> int:
    """Entry point of the ``current_driver`` executable."""
    return run_nodes([CurrentDriverNode], args)


if __name__ == '__main__':
    raise SystemExit(main())
