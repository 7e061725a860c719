"""state_estimator: the Kalman filter from raw rig sensors to the controller's state
(:class:`mre_control.core.estimator.StateEstimator`) as a ROS node.

Takes ``/mre/sensors/sprung_imu`` and ``/mre/sensors/unsprung_imu`` (Imu,
``linear_acceleration.z`` [m/s²]), ``/mre/sensors/deflection`` (JointState ``absorber``,
position [m]) and ``/mre/current_cmd`` (the coil current [A]); fuses the three channels of
one sample by stamp and publishes ``/mre/state`` (JointState ``sprung, unsprung, road,
mre_coil`` as the plant does: positions [m], velocities [m/s], effort[3] = the current
applied over the period that ended at the sample) with the sample's stamp. The road is
not estimated by the default model: its joint reads 0.

A sample is processed once every channel that is not *missing* has delivered its
message (usable or not), or at once with what it has when a newer sample arrives on any
channel (a lost message). A
channel with no message for ``sensor_timeout`` (counted from the first sample of any
channel) is missing: /diagnostics WARN names it and
samples stop waiting for it; the core bridges it (the kinematic model holds the last
acceleration, then a wide prior; the deflection update is skipped) and flags the
estimate ``degraded`` after ``missing_limit`` samples. A malformed message (no
``absorber`` joint) counts as the channel's missing reading; a non-finite reading or one
at the channel's rail is rejected by the core and counted; neither reaches the state.

Noise of each reading: an Imu's ``linear_acceleration_covariance[8]`` is the variance
of its z reading for the core (:func:`mre_control.ros.imu.z_variance`); all zeros
(unknown) uses the grade's; ``-1`` in element 0 says the message has no linear
acceleration, so its reading counts as missing (``acceleration_not_provided_<channel>``);
a negative or non-finite covariance is counted (``bad_covariance_<channel>``) and the
grade's variance used. The deflection's JointState carries no variance: the grade's.

The applied current: the newest ``/mre/current_cmd`` stamped before the sample
(``initial_current`` before the first). In lockstep the sample waits for the command of
the sample before it, so the published state equals the offline loop's.
"""
from __future__ import annotations

from dataclasses import fields
import math
import time
from typing import Any, Sequence

from rcl_interfaces.msg import SetParametersResult
from rclpy.parameter import Parameter
from sensor_msgs.msg import Imu, JointState

from mre_control.core.errors import ParameterError
from mre_control.core.estimator import EstimatorParams, StateEstimator
from mre_control.core.params import PlantParams
from mre_control.core.sensors import CHANNELS, sensor_suite
from mre_control.nodes.readiness import missing_nodes, parse_node_names
from mre_control.nodes.specs import ESTIMATOR_NODE, estimator_specs
from mre_control.ros.control_path.path import ControlPathNode
from mre_control.ros.diagnostics import Diagnostics, default_level
from mre_control.ros.guard import all_finite
from mre_control.ros.imu import BAD, GIVEN, NOT_PROVIDED, z_variance
from mre_control.ros.loop_stats import LoopStats
from mre_control.ros.parameters import ACCEPTED, declare_specs, group, overlay, refused
from mre_control.ros.process import run_nodes
from mre_control.ros.stamps import now_ns, stamp_to_ns
from mre_control.ros.topics import (
    COIL_NAMES,
    DEFLECTION_NAMES,
    STATE_NAMES,
    TOPICS,
    command_qos,
    sensor_qos,
)

ESTIMATOR_FIELDS = tuple(f.name for f in fields(EstimatorParams))
SENSOR_TOPICS = {'acc_s': 'sprung_imu', 'acc_u': 'unsprung_imu', 'deflection': 'deflection'}
"""Core channel -> key of its topic in TOPICS."""
PENDING_MAX = 64
"""Incomplete samples held at most; older ones are processed with what they have."""


def estimator_params(values: dict[str, Any]) -> EstimatorParams:
    """EstimatorParams from the node's parameter values (validated by the core)."""
    return EstimatorParams(**{k: values[k] for k in ESTIMATOR_FIELDS})


def imu_reading(msg: Any) -> float:
    """``linear_acceleration.z`` [m/s²] of an Imu (non-finite values pass: the core
    rejects and counts them)."""
    return float(msg.linear_acceleration.z)


def deflection_reading(msg: Any) -> float | None:
    """Position [m] of the ``absorber`` joint of a JointState, None if malformed."""
    try:
        return float(msg.position[list(msg.name).index(DEFLECTION_NAMES[0])])
    except (ValueError, IndexError, TypeError):
        return None


class StateEstimatorNode(ControlPathNode):
    """Thin wrapper: raw sensor messages -> ``StateEstimator.update`` -> /mre/state."""

    def __init__(self, **kwargs: Any):
        super().__init__(ESTIMATOR_NODE, **kwargs)
        self.specs = {s.name: s for s in estimator_specs()}
        self.values = declare_specs(self, list(self.specs.values()))
        v = self.values
        self.dt = 1.0 / v['rate_hz']
        self.dt_ns = int(round(1e9 / v['rate_hz']))
        self.lockstep = bool(v['lockstep'])
        self.core = StateEstimator(estimator_params(v), sensor_suite(v['sensors']), self.dt,
                                   PlantParams(**group(v, 'nominal')))
        self.wait_for = parse_node_names(v['wait_for_nodes'])
        self.pub = self.path.outlet(JointState, TOPICS['state'],
                                    sensor_qos(int(v['qos_depth']), reliable=self.lockstep),
                                    names=STATE_NAMES)
        self.stats = LoopStats(self.dt_ns, latency=not self.lockstep)
        # stamp -> [a reading per channel (None: none usable), its variance (None: the
        # grade's), whether its message arrived]
        self.pending: dict[int, list[list[Any]]] = {}
        self.last_stamp: int | None = None
        self.currents: list[tuple[int, float]] = []  # (stamp, current) not yet applied
        self.current = float(v['initial_current'])
        self.current_stamp = -1                      # stamp of the command applied
        self.heard: dict[str, float] = {}    # monotonic time of each channel's last message
        self.missing: set[str] = set()
        self.counters = {'malformed': 0, 'incomplete': 0, 'resets_seen': 0,
                         **{f'{what}_{c}': 0 for c in CHANNELS[:2]
                            for what in ('bad_covariance', 'acceleration_not_provided')}}
        self._nis: list[float] = []
        self.output = None                           # the last EstimatorOutput
        self.sensor_subs: list[Any] = []
        self.current_sub = self.path.subscription(JointState, TOPICS['current'],
                                                  self._on_current,
                                                  command_qos(int(v['control_depth'])))
        self.diagnostics = Diagnostics(self, self.stats, extra=self._extra, level=self._level)
        self._gate = self.create_timer(0.02, self._check_readers)
        self._watch = self.create_timer(float(v['sensor_timeout']) / 2, self._check_sensors)
        self.add_on_set_parameters_callback(self._on_set)

    # -- start-up -----------------------------------------------------------------------
    def _check_readers(self) -> None:
        """Subscribe to the sensors once /mre/state has its readers: the plant waits for
        this node on the sensor topics, so it then starts with the whole loop matched."""
        infos = self.get_subscriptions_info_by_topic(self.pub.publisher.topic_name)
        if (self.pub.get_subscription_count() < self.values['min_subscribers'] or missing_nodes(
                self.wait_for, ((i.node_namespace, i.node_name) for i in infos))):
            return
        self._gate.cancel()
        qos = sensor_qos(int(self.values['control_depth']) if not self.lockstep
                         else int(self.values['qos_depth']), reliable=self.lockstep)
        for channel, key in SENSOR_TOPICS.items():
            kind = JointState if channel == 'deflection' else Imu
            self.sensor_subs.append(self.path.subscription(
                kind, TOPICS[key], lambda msg, c=channel: self._on_sensor(c, msg), qos))
        self.path.start()

    # -- parameters ---------------------------------------------------------------------
    def _on_set(self, params: Sequence[Parameter]) -> SetParametersResult:
        try:
            cand = overlay(self.values, params, self.specs)
            params_new = estimator_params(cand)
            nominal = PlantParams(**group(cand, 'nominal'))
        except (ParameterError, TypeError, ValueError) as exc:
            return refused(exc)
        self.values = cand
        self.core.configure(params_new, nominal)   # between two samples: under the lock
        return ACCEPTED

    # -- inputs -------------------------------------------------------------------------
    def _on_current(self, msg: Any) -> None:
        if len(msg.effort) < 1 or not all_finite(msg.effort[:1]) or (
                msg.name and msg.name[0] != COIL_NAMES[0]):
            self.stats.count('rejected')
            return
        stamp = stamp_to_ns(msg.header.stamp)
        if self.currents and stamp < self.currents[-1][0]:
            return                                   # older than one already held
        self.currents.append((stamp, float(msg.effort[0])))
        if self.lockstep:
            self._flush()

    def _on_sensor(self, channel: str, msg: Any) -> None:
        now = time.monotonic()
        if not self.heard:             # the first sample: every channel's clock starts
            self.heard = dict.fromkeys(CHANNELS, now)
        self.heard[channel] = now
        self.missing.discard(channel)
        stamp = stamp_to_ns(msg.header.stamp)
        if self.last_stamp is not None and stamp <= self.last_stamp:
            if stamp == self.last_stamp:
                self.stats.count('duplicates')
                self.pub.again()          # a lockstep re-send: answer it again
            else:
                self.stats.count('late')
            return
        variance = None
        if channel == 'deflection':
            value = deflection_reading(msg)
            if value is None:
                self.counters['malformed'] += 1
        else:
            value, variance = self._imu(channel, msg)
        readings, variances, arrived = self.pending.setdefault(
            stamp, [[None] * 3, [None] * 3, [False] * 3])
        i = CHANNELS.index(channel)
        readings[i], variances[i], arrived[i] = value, variance, True
        self._flush(newest=stamp)

    def _imu(self, channel: str, msg: Any) -> tuple[float | None, float | None]:
        """The z reading [m/s²] of an Imu and its variance [(m/s²)²] (None: the grade's),
        by the message's covariance convention; counts what is not usable."""
        variance, how = z_variance(msg.linear_acceleration_covariance)
        if how == NOT_PROVIDED:
            self.counters[f'acceleration_not_provided_{channel}'] += 1
            return None, None
        if how == BAD:
            self.counters[f'bad_covariance_{channel}'] += 1
        return imu_reading(msg), variance if how == GIVEN else None

    def _check_sensors(self) -> None:
        """Flag the channels silent for sensor_timeout (samples stop waiting for them).
        Not in lockstep: a stalled machine would then change the run (the plant waits for
        the loop; a lost message still shows as a newer sample, which flushes the old)."""
        now = time.monotonic()
        if not self.heard or self.lockstep:
            return
        for c in CHANNELS:
            if now - self.heard[c] > self.values['sensor_timeout'] and c not in self.missing:
                self.missing.add(c)
                self.get_logger().warning(f'sensor missing: no {TOPICS[SENSOR_TOPICS[c]]} '
                                          f'for {self.values["sensor_timeout"]} s')
        self._flush()

    # -- fusion -------------------------------------------------------------------------
    def _complete(self, row: list[list[Any]]) -> bool:
        return all(row[2][i] or c in self.missing for i, c in enumerate(CHANNELS))

    def _flush(self, newest: int | None = None) -> None:
        """Process the pending samples in stamp order: complete ones, and any older than
        ``newest`` or beyond PENDING_MAX (with what they have)."""
        while self.pending:
            stamp = min(self.pending)
            row = self.pending[stamp]
            forced = (newest is not None and stamp < newest) or len(self.pending) > PENDING_MAX
            if not (self._complete(row) or forced):
                return
            if not self._take_current(stamp) and not forced:
                return
            del self.pending[stamp]
            if not self._complete(row):
                self.counters['incomplete'] += 1
            self._process(stamp, row)

    def _take_current(self, stamp: int) -> bool:
        """Apply the newest command stamped before ``stamp``; False (wait) in lockstep
        until the command of the previous sample is there."""
        while self.currents and self.currents[0][0] < stamp:
            self.current_stamp, self.current = self.currents.pop(0)
        if self.lockstep and self.last_stamp is not None:
            return self.current_stamp >= stamp - self.dt_ns
        return True

    def _process(self, stamp: int, row: list[list[Any]]) -> None:
        t_start = time.perf_counter_ns()
        recv = now_ns(self)
        resets = self.core.resets
        (acc_s, acc_u, deflection), variances, _ = row
        e = self.core.update(acc_s, acc_u, deflection, self.current, tuple(variances))
        if self.core.resets != resets:
            self.counters['resets_seen'] += 1
        self.last_stamp = stamp
        self.output = e
        if not math.isnan(e.nis):
            self._nis.append(e.nis)
        zr = float(self.core.x[4]) if 'zr' in self.core.names else 0.0
        self.pub.joint_state(stamp, (e.xs, e.xu, zr, 0.0), (e.vs, e.vu, 0.0, 0.0),
                             (0.0, 0.0, 0.0, self.current))
        self.stats.sample(stamp, recv - stamp, time.perf_counter_ns() - t_start)

    # -- diagnostics --------------------------------------------------------------------
    def _extra(self) -> dict[str, Any]:
        nis = sorted(self._nis)
        self._nis = []
        stats = {}
        if nis:
            stats = {'nis_mean': sum(nis) / len(nis), 'nis_p50': nis[len(nis) // 2],
                     'nis_p99': nis[int(0.99 * (len(nis) - 1))],
                     'nis_over_3_84': sum(1 for x in nis if x > 3.841) / len(nis)}
        e = self.output
        return {**stats, 'nis_dof': e.dof if e is not None else 0,
                'degraded': bool(e.degraded) if e is not None else False,
                'missing_sensors': ','.join(sorted(self.missing)),
                'lost_channels': ','.join(c for c, lost in self.core.lost.items() if lost),
                **{f'rejected_{k}': n for k, n in self.core.rejected.items()},
                'filter_resets': self.core.resets, **self.counters,
                'bias_s': e.bs if e is not None else 0.0,
                'bias_u': e.bu if e is not None else 0.0,
                'bias_deflection': self.core.x[6] if 'bd' in self.core.names else 0.0,
                'step_scale': self.core.step_scale,
                'curvature_scale': self.core.curvature_scale}

    def _level(self, values: dict[str, Any]) -> tuple[bytes, str]:
        from diagnostic_msgs.msg import DiagnosticStatus
        if self.missing:
            return DiagnosticStatus.WARN, 'sensor missing: ' + ', '.join(
                TOPICS[SENSOR_TOPICS[c]] for c in sorted(self.missing))
        if values.get('degraded'):
            return DiagnosticStatus.WARN, f'degraded: lost {values["lost_channels"]}'
        return default_level(values)


def main(args: Sequence[str] | None = None) -> int:
    """Entry point of the ``state_estimator`` executable."""
    return run_nodes([StateEstimatorNode], args, control_path=True)


if __name__ == '__main__':
    raise SystemExit(main())
