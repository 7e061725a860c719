"""current_driver: the inverse model of section 2.3
(:func:`mre_control.core.inverse.inverse_current`) as a ROS node, with a watchdog.

Holds ``/mre/state`` sample k (deflection and rate) and ``/mre/force_cmd`` u_k, matched
by stamp, and publishes ``/mre/current_cmd`` (JointState ``mre_coil``, ``effort`` =
I_k [A] in [0, i_max]) with the sample's stamp:
``I_k = inverse_current(u_k, x_k, v_k, nominal, i_max, i_prefer=I_{k-1})``.

Real time: the control path keeps only the newest message (``control_depth``), so a
driver that fell behind may never see state k: it has already seen a newer sample j > k
when u_k arrives. It then answers u_k with the deflection and rate of sample j (counted
as ``state_substituted``) instead of dropping the command: the current is applied from
sample j on, where x_j, v_j are closer to the absorber's state than x_k, v_k. Lockstep
always waits for the exact sample (the run must equal the offline loop).

Safety (:class:`mre_control.core.safety.CurrentGuard`): every published current is
clamped to [0, i_max] and, if ``slew_rate`` > 0, slew-limited (0, the default, leaves
the inverse model's value untouched, so lockstep equals the offline loop exactly). The
guard's clock is the sample stamp in lockstep (simulated time) and the node clock in
real time.

Watchdog (real time only): a wall-clock timer (every ``watchdog_timeout``/2) checks
that a valid force command has arrived within ``watchdog_timeout``; if not, it
publishes ``failsafe_current`` at every check until commands return, stamped with the
newest state sample the driver has seen (the plant applies a current only for a sample
it has published: one stamped with the driver's clock would be ahead of the plant's
newest sample and refused as stale), and /diagnostics goes WARN (``watchdog_trips``:
trips so far; ``tripped_without_state``: the open trip began with no state arriving
either, i.e. the plant stopped publishing, as at the end of a finite run). ``mre run``
puts the trips in run.json, ``suite.watchdog_trips``, without the one a finished run
ends on. A trip is logged once, at WARN, with the count so far, at most every
WATCHDOG_LOG_PERIOD.
It is armed by the first valid force command, so a loop that has not started yet (the
plant waiting for its subscribers, the passive strategy's initial current) is left
alone. In lockstep it is off: the plant waits for each current by design, and its
``lockstep_timeout`` plays that role. Default 0 A: a de-energised coil is the
absorber's softest passive state, stable, reached without power or a working
controller, and what the absorber does if the supply fails.

Shutdown (SIGINT, SIGTERM): ``main()`` runs the node with ``run_nodes(stop_hooks=True)``
so :meth:`CurrentDriverNode.on_shutdown` publishes the fail-safe current once (and waits
briefly for it to be acknowledged) before the context goes down (real time only: a
lockstep run is a simulation whose recording must equal the offline loop's).
"""
from __future__ import annotations

import math
import time
from typing import Any, Sequence

from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

from mre_control.core.errors import ParameterError
from mre_control.core.inverse import inverse_current
from mre_control.core.params import PlantParams
from mre_control.core.safety import CurrentGuard, CurrentGuardParams
from mre_control.nodes.specs import driver_specs
from mre_control.ros.control_path.path import ControlPathNode
from mre_control.ros.diagnostics import Diagnostics
from mre_control.ros.gating import WhenMatched
from mre_control.ros.guard import InputGuard, StampMatcher
from mre_control.ros.loop_stats import LoopStats
from mre_control.ros.parameters import ACCEPTED, declare_specs, group, overlay, refused
from mre_control.ros.process import run_nodes
from mre_control.ros.stamps import now_ns
from mre_control.ros.topics import COIL_NAMES, TOPICS, command_qos, sensor_qos

WATCHDOG_LOG_PERIOD = 5.0
"""Seconds between log lines about watchdog trips [s] (every trip is counted)."""


class DriverSettings:
    """The driver's validated settings (nominal model, the guard's limits)."""

    def __init__(self, values: dict[str, Any]):
        self.nominal = PlantParams(**group(values, 'nominal'))
        self.guard = CurrentGuardParams(
            i_max=float(values['i_max']), slew_rate=float(values['slew_rate']),
            watchdog_timeout=float(values['watchdog_timeout']),
            failsafe_current=float(values['failsafe_current']))
        self.i_max = self.guard.i_max
        self.failsafe_current = self.guard.failsafe_current


class CurrentDriverNode(ControlPathNode):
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
        self.pub = self.path.outlet(JointState, TOPICS['current'], command_qos(depth),
                                    names=COIL_NAMES)
        self.matcher = StampMatcher()
        self.last_current: float | None = None
        self.newest_state: int | None = None     # stamp of the newest state sample [ns]
        self._newest_state_at: int | None = None  # when it came [ns, node clock]
        self._trip_without_state = False          # the open trip began with no state either
        self._newest_xv: tuple[float, float] | None = None   # its deflection, rate
        self.guard: CurrentGuard | None = None    # made at the first sample (I_{-1})
        self._stopped = False
        self._origin_ns: int | None = None
        self.stats = LoopStats(self.dt_ns, latency=not v['lockstep'])
        self.inputs = InputGuard(self, self.stats, v)
        self.diagnostics = Diagnostics(self, self.stats, level=self._level, extra=self._extra)
        self.state_sub = self.force_sub = None
        self._gate = WhenMatched(self, [self.pub], self._subscribe)
        self.watchdog_timer = None
        self._arm_watchdog()
        self.add_on_set_parameters_callback(self._on_set)

    @property
    def tripped(self) -> bool:
        return self.guard is not None and self.guard.tripped

    def _arm_watchdog(self) -> None:
        """(Re)arm the watchdog for the current watchdog_timeout (real time). Native: a
        deadline of the control path (:meth:`_watchdog_due`), so the check runs when it
        is due and nowhere else; rclpy: a timer every watchdog_timeout/2."""
        if self.lockstep:
            return
        if self.path.native:
            self.path.timer(self._watchdog_due, self._on_watchdog)
            return
        if self.watchdog_timer is not None:
            self.destroy_timer(self.watchdog_timer)
        self.watchdog_timer = self.create_timer(
            self.settings.guard.watchdog_timeout / 2.0, self._on_watchdog)

    def _watchdog_due(self) -> int | None:
        """When the watchdog must look next [ns, node clock]: watchdog_timeout after the
        last valid force command; once tripped, every watchdog_timeout/2 (as the timer
        of the rclpy transport). None before the first command and after shutdown."""
        guard = self.guard
        if guard is None or self._stopped or guard.last_valid_time is None:
            return None
        timeout = guard.params.watchdog_timeout
        since = (guard.last_time if guard.tripped and guard.last_time is not None
                 else guard.last_valid_time)
        wait = timeout / 2.0 if guard.tripped else timeout
        # (1 µs over, so the guard's own comparison in seconds sees the time as come)
        return (self._origin_ns or 0) + math.ceil((since + wait) * 1e9) + 1_000

    def _now(self, stamp: int) -> float:
        """The guard's clock [s]: sample stamps in lockstep, the node clock otherwise."""
        return self._seconds(stamp if self.lockstep else now_ns(self))

    def _seconds(self, ns: int) -> float:
        """Seconds since the guard's origin (full float precision for the slew steps)."""
        if self._origin_ns is None:
            self._origin_ns = ns
        return (ns - self._origin_ns) / 1e9

    def _on_watchdog(self) -> None:
        guard = self.guard
        if guard is None or self._stopped:
            return
        was = guard.tripped
        t = now_ns(self)
        current = guard.poll(self._seconds(t))
        if current is None:
            return
        if not was:
            # no state either: the plant has stopped publishing (a finished run) or stalls
            came = self._newest_state_at
            self._trip_without_state = (
                came is None or t - came > guard.params.watchdog_timeout * 1e9)
            self.stats.count('watchdog_trips')
            trips = self.stats.totals['watchdog_trips']
            # once per trip, at most once per WATCHDOG_LOG_PERIOD, with the count: a
            # loaded machine trips it many times a second (each counted on /diagnostics)
            self.get_logger().warning(
                f'watchdog: no force command for {guard.params.watchdog_timeout:g} s; '
                f'commanding failsafe_current={guard.params.failsafe_current} A '
                f'({trips} trip{"s" if trips != 1 else ""} so far)',
                throttle_duration_sec=WATCHDOG_LOG_PERIOD)
        self._publish(self._failsafe_stamp(t), current)

    def _failsafe_stamp(self, now: int) -> int:
        """The stamp of a current that answers no force command: the newest state
        sample seen (the plant applies currents for its own samples only), else now."""
        return self.newest_state if self.newest_state is not None else now

    def on_shutdown(self) -> None:
        """Publish the fail-safe current once (called by run_nodes before the context
        shuts down, or by anyone while the control path still runs: it takes the path's
        lock), then wait briefly until the subscribers have it. Not in lockstep:
        there the stamps are simulated time and the plant is simulated; a wall-clock
        stamped message would be a foreign sample in the run's recording (which must
        equal the offline golden bag)."""
        with self.path.lock:         # the control path may still be publishing
            if self._stopped:
                return
            self._stopped = True
            if self.lockstep:
                return
            t = now_ns(self)
            current = (self.guard.failsafe(self._seconds(t)) if self.guard is not None
                       else self.settings.failsafe_current)
            self._publish(self._failsafe_stamp(t), current)
        self.get_logger().info(f'stopping: commanded failsafe_current={current} A')
        try:
            from rclpy.duration import Duration
            self.pub.wait_for_all_acked(Duration(seconds=0.5))
        except Exception:  # noqa: BLE001 - best effort (best-effort QoS, old rclpy)
            pass

    def _subscribe(self) -> None:
        depth = int(self.values['control_depth'])
        self.force_sub = self.path.subscription(
            WrenchStamped, TOPICS['force'], self._on_force, command_qos(depth))
        self.state_sub = self.path.subscription(
            JointState, TOPICS['state'], self._on_state, sensor_qos(depth))
        self.path.start()

    def _on_set(self, params: Sequence[Parameter]) -> SetParametersResult:
        try:
            cand = overlay(self.values, params, self.specs)
            settings = DriverSettings(cand)
        except (ParameterError, TypeError, ValueError) as exc:
            return refused(exc)
        rearm = settings.guard.watchdog_timeout != self.settings.guard.watchdog_timeout
        self.values = cand
        self.settings = settings
        self.inputs.configure(cand)
        if self.guard is not None:
            self.guard.params = settings.guard
        if rearm:
            self._arm_watchdog()
        return ACCEPTED

    def _extra(self) -> dict[str, Any]:
        return {**self.inputs.extra(), 'tripped': self.tripped,
                'tripped_without_state': self.tripped and self._trip_without_state,
                'watchdog': self.guard.trips if self.guard else 0,
                'unmatched': self.matcher.unmatched,
                'current_a': self.last_current if self.last_current is not None else 0.0}

    def _level(self, values: dict[str, Any]) -> tuple[bytes, str]:
        from diagnostic_msgs.msg import DiagnosticStatus
        level, message = self.inputs.level(values)
        if self.tripped:      # stale input first: the plant stopping trips it too
            watchdog = ('watchdog: no force command, failsafe_current '
                        f'{self.settings.failsafe_current:g} A')
            stale = message.startswith('stale input')
            return DiagnosticStatus.WARN, f'{message}; {watchdog}' if stale else watchdog
        return level, message

    def _publish(self, stamp: int, current: float) -> None:
        self.pub.joint_state(stamp, effort=(current,))
        self.last_current = current

    def _on_state(self, msg: JointState) -> None:
        got = self.inputs.state(msg)
        if got is None:
            return
        stamp, sample = got
        xv = (sample[0] - sample[2], sample[1] - sample[3])
        if self.newest_state is None or stamp > self.newest_state:
            self.newest_state, self._newest_xv = stamp, xv
        if not self.lockstep:
            self._newest_state_at = now_ns(self)
            self._trip_without_state = False       # the state is back, the commands not
        if self.guard is None:      # I_{-1}: what the plant holds at the start
            self.guard = CurrentGuard(self.settings.guard, sample[5], self._now(stamp))
            self.last_current = self.guard.current
        self._put(0, stamp, xv)

    def _state_skipped(self, stamp: int) -> bool:
        """Real time: the state of ``stamp`` cannot come any more (a newer one came:
        the state arrives in order), so the command is answered with the newest."""
        return (not self.lockstep and self.newest_state is not None
                and self.newest_state > stamp)

    def _on_force(self, msg: WrenchStamped) -> None:
        u = msg.wrench.force.z
        stamp = self.inputs.scalar(TOPICS['force'], msg, u)
        if stamp is not None:
            self._put(1, stamp, u)

    def _put(self, i: int, stamp: int, value: Any) -> None:
        got = self.matcher.put(i, stamp, value)
        if got is None and i == 1 and self._state_skipped(stamp):
            self.matcher.give_up(1, stamp)
            self.stats.count('state_substituted')
            got = (self._newest_xv, value)
        if got is None:
            return
        if got == 'repeat':
            self.stats.count('duplicates')
            self.pub.again()       # a re-sent sample: answer it again
            return
        if got == 'late':
            self.stats.count('late')
            return
        recv = now_ns(self)
        t_start = time.perf_counter_ns()
        (x, v), u = got
        s = self.settings
        guard = self.guard
        assert guard is not None        # made by the first state sample, before any match
        if guard.tripped:
            self.get_logger().info('watchdog: force commands are back',
                                   throttle_duration_sec=WATCHDOG_LOG_PERIOD)
        wanted = float(inverse_current(u, x, v, s.nominal, s.i_max, self.last_current))
        current = guard.command(wanted, self._now(stamp))
        self._publish(stamp, current)
        self.stats.sample(stamp, recv - stamp, time.perf_counter_ns() - t_start)


def main(args: Sequence[str] | None = None) -> int:
    """Entry point of the ``current_driver`` executable."""
    return run_nodes([CurrentDriverNode], args, stop_hooks=True, control_path=True)


if __name__ == '__main__':
    raise SystemExit(main())
