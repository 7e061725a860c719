"""mre_run_monitor: the node ``mre run`` keeps in its own process to collect a run's time
series (the columns of `mre simulate`'s timeseries.csv) and the nodes' diagnostics.

It subscribes to every topic of the loop except the state first; once those are
matched it subscribes to the state too, so the plant (which waits for its state
subscribers) starts only when the monitor can see every message of sample 0.
Samples are keyed by stamp; a repeated stamp (a lockstep re-send) keeps the first.
Its readers keep a deep history (``depth``, 10000 samples), so a burst the monitor
cannot follow at once (a lockstep run in one process steps at several kHz) waits in the
reader queue instead of being dropped.
"""
from __future__ import annotations

import math
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import Imu, JointState

from mre_control.nodes.common import (
    CONTROLLER_STATE_NAMES,
    TOPICS,
    command_qos,
    read_state,
    sensor_qos,
    stamp_to_ns,
)
from mre_control.simulation import COLUMNS


class RunMonitorNode(Node):
    """Collects the run's samples by stamp; see the module doc."""

    def __init__(self, rate_hz: float = 1000.0, depth: int = 10000, lockstep: bool = False,
                 **kwargs: Any):
        super().__init__('mre_run_monitor', **kwargs)
        self.dt = 1.0 / rate_hz
        self.dt_ns = int(round(1e9 / rate_hz))
        self.state: dict[int, tuple] = {}
        self.accel: dict[int, float] = {}
        self.truth: dict[int, tuple] = {}
        self.hysteresis: dict[int, float] = {}
        self.force: dict[int, float] = {}
        self.current: dict[int, float] = {}
        self.cstate: dict[int, tuple] = {}
        self.diagnostics: dict[str, dict[str, str]] = {}
        self.depth = depth
        self.lockstep = lockstep
        sq, cq = sensor_qos(depth, reliable=lockstep), command_qos(depth)
        self.subs = [
            self.create_subscription(Imu, TOPICS['accel'], self._on_accel, sq),
            self.create_subscription(JointState, TOPICS['truth'], self._on_truth, sq),
            self.create_subscription(WrenchStamped, TOPICS['hysteresis'],
                                     self._on_hysteresis, sq),
            self.create_subscription(WrenchStamped, TOPICS['force'], self._on_force, cq),
            self.create_subscription(JointState, TOPICS['current'], self._on_current, cq),
            self.create_subscription(JointState, TOPICS['controller_state'],
                                     self._on_cstate, cq),
            self.create_subscription(DiagnosticArray, TOPICS['diagnostics'],
                                     self._on_diagnostics, 50),
        ]
        self.state_sub = None

    def inputs_matched(self) -> bool:
        """True when every loop topic but the state has a matched publisher."""
        return all(s.get_publisher_count() > 0 for s in self.subs[:6])

    def subscribe_state(self) -> None:
        """Subscribe to the state (the last subscription the plant waits for)."""
        if self.state_sub is None:
            self.state_sub = self.create_subscription(
                JointState, TOPICS['state'], self._on_state,
                sensor_qos(self.depth, reliable=self.lockstep))

    # -- callbacks: keep the first message of each stamp ---------------------------------
    def _on_state(self, msg: JointState) -> None:
        sample = read_state(msg)
        if sample is not None:
            self.state.setdefault(stamp_to_ns(msg.header.stamp), sample)

    def _on_accel(self, msg: Imu) -> None:
        self.accel.setdefault(stamp_to_ns(msg.header.stamp), msg.linear_acceleration.z)

    def _on_truth(self, msg: JointState) -> None:
        if len(msg.position) >= 2:
            self.truth.setdefault(stamp_to_ns(msg.header.stamp),
                                  (msg.position[0], msg.position[1]))

    def _on_hysteresis(self, msg: WrenchStamped) -> None:
        self.hysteresis.setdefault(stamp_to_ns(msg.header.stamp), msg.wrench.force.z)

    def _on_force(self, msg: WrenchStamped) -> None:
        self.force.setdefault(stamp_to_ns(msg.header.stamp), msg.wrench.force.z)

    def _on_current(self, msg: JointState) -> None:
        if msg.effort:
            self.current.setdefault(stamp_to_ns(msg.header.stamp), msg.effort[0])

    def _on_cstate(self, msg: JointState) -> None:
        self.cstate.setdefault(stamp_to_ns(msg.header.stamp), tuple(msg.position))

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            self.diagnostics[status.name.lstrip('/')] = {
                'level': int.from_bytes(status.level, 'little') if isinstance(
                    status.level, bytes) else int(status.level),
                'message': status.message, **{kv.key: kv.value for kv in status.values}}

    # -- results ------------------------------------------------------------------------
    @property
    def samples(self) -> int:
        """State samples received so far."""
        return len(self.state)

    def columns(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """The run's time series in `mre simulate`'s COLUMNS (NaN where a message was
        missed) and a summary of what was missed, from the first state sample on."""
        stamps = sorted(self.state)
        nan = math.nan
        rows = []
        t0 = stamps[0] if stamps else 0
        cs_index = {n: i for i, n in enumerate(CONTROLLER_STATE_NAMES)}
        missing = {k: 0 for k in ('accel', 'truth', 'hysteresis', 'force', 'current',
                                  'controller_state')}
        applied = []
        for stamp in stamps:
            xs, vs, xu, vu, zr, i_applied = self.state[stamp]
            applied.append(i_applied)
            k = int(round((stamp - t0) / self.dt_ns))
            z, phi = self.truth.get(stamp, (nan, nan))
            cs = self.cstate.get(stamp)
            for name, store in (('accel', self.accel), ('truth', self.truth),
                                ('hysteresis', self.hysteresis), ('force', self.force),
                                ('current', self.current), ('controller_state', self.cstate)):
                if stamp not in store:
                    missing[name] += 1
            get = (lambda n: cs[cs_index[n]]) if cs is not None else (lambda n: nan)
            row = {
                't': k * self.dt, 'zr': zr, 'xs': xs, 'vs': vs, 'xu': xu, 'vu': vu,
                'acc_s': self.accel.get(stamp, nan), 'z': z, 'phi': phi,
                'phi_hat': self.hysteresis.get(stamp, nan),
                'force_cmd': self.force.get(stamp, nan), 'current': self.current.get(stamp, nan),
                'eta': get('eta'), 'b1_hat': get('b1_hat'), 'b2_hat': get('b2_hat'),
                'b3_hat': get('b3_hat'), 'S': get('S'), 'u_c': get('u_c'), 'u_a': get('u_a'),
                'u_ann': get('u_ann'), 'u_au': get('u_au'), 'excess': get('excess'),
                'xi': get('xi'), 'eps_hat': get('eps_hat'), 'u_min': get('u_min'),
                'u_max': get('u_max'),
            }
            rows.append(row)
        cols = {c: np.array([r[c] for r in rows], dtype=float) for c in COLUMNS}
        gaps = int(round((stamps[-1] - t0) / self.dt_ns)) + 1 - len(stamps) if stamps else 0
        a = np.asarray(applied, float)
        summary = {'samples': len(stamps), 'state_gaps': gaps, 'missing': missing,
                   'applied_current_max': float(a.max()) if a.size else nan,
                   'applied_current_rms': float(np.sqrt(np.mean(a * a))) if a.size else nan}
        cols['current_applied'] = a
        return cols, summary
