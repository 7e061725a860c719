"""Golden bags: offline runs of ``mre simulate`` written as bags of the suite's topics.

No ROS graph is involved: :func:`write_run_bag` serializes each sample's messages with
rosbags' Jazzy typestore (exact CDR) and stamps them ``k * dt`` (log time = publish time
= header stamp), so the bags are small, deterministic and byte-for-byte reproducible.
``custom_data`` records how the run was made (scenario, strategy, duration, rate and
``--set`` overrides), so :func:`config_from_bag` rebuilds the exact configuration.

:func:`core_replay` feeds a bag's recorded state samples through the core in the order
the nodes use (observer, controller, inverse-model driver) and returns what the core
computes now; the replay tests compare that with what the bag recorded.
"""
from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from mre_control.bag import suite
from mre_control.bag.metadata import read_metadata
from mre_control.bag.writer import BagWriter

GOLDEN_RUNS: tuple[tuple[str, str, float, str], ...] = (
    ('bump', 'proposed', 1.5, 'zstd'),
    ('bump', 'passive', 1.5, 'zstd'),
    ('random', 'proposed', 1.5, 'zstd'),
    ('bump', 'skyhook', 1.5, 'lz4'),
)
"""(scenario, strategy, duration [s], chunk compression) of each golden bag."""
DIAGNOSTICS_PERIOD = 0.5
"""Period of the generator's /diagnostics messages in a golden bag [s]."""


def golden_name(scenario: str, strategy: str) -> str:
    """Directory name of a golden bag."""
    return f'{scenario}_{strategy}'


def write_run_bag(path: os.PathLike | str, scenario: str = 'bump', strategy: str = 'proposed',
                  duration: float | None = None, rate_hz: float = 1000.0,
                  settings: Sequence[str] = (), compression: str = 'zstd',
                  extra_custom: Mapping[str, str] | None = None) -> dict[str, Any]:
    """Simulate one run offline and write it as a bag of the suite's topics.

    Returns the bag's metadata. ``path`` must not exist.
    """
    from mre_sim.simulation import config_from_settings, simulate
    cfg = config_from_settings(scenario, strategy, duration, rate_hz, list(settings))
    result = simulate(cfg)
    road = cfg.road()
    cols = result.columns
    n = cfg.steps
    period_ns = 1e9 / cfg.rate_hz
    zr_dot = road.velocity(np.arange(n) * cfg.dt)
    custom = {
        'mre.generator': 'mre_sim.golden.write_run_bag (offline simulate, no ROS graph)',
        'mre.scenario': scenario, 'mre.strategy': strategy,
        'mre.duration': repr(float(cfg.duration)), 'mre.rate_hz': repr(float(cfg.rate_hz)),
        'mre.settings': json.dumps(list(settings)),
        'mre.config': json.dumps(cfg.as_dict(), sort_keys=True),
        **dict(extra_custom or {}),
    }
    writer = BagWriter(path, compression=compression, custom_data=custom, flush_interval=0.0)
    for topic, (msgtype, qos) in suite.TOPICS.items():
        writer.add_topic(topic, msgtype, offered_qos_profiles=[qos])
    current0 = cfg.controller.passive_current if strategy == 'passive' else 0.0
    names = list(cols)
    table = np.column_stack([cols[c] for c in names])
    diag_every = max(1, int(round(DIAGNOSTICS_PERIOD * cfg.rate_hz)))
    for k in range(n):
        stamp = int(round(k * period_ns))
        row = dict(zip(names, table[k].tolist()))
        applied = current0 if k == 0 else float(cols['current'][k - 1])
        for topic, msg in suite.sample_messages(k, stamp, row, applied, float(zr_dot[k])):
            writer.write(topic, suite.serialize(msg, suite.TOPICS[topic][0]), stamp)
        if k % diag_every == 0:
            diag = suite.diagnostic_array(stamp, [(
                'make_golden_bags', 'offline', {'sample': k, 'scenario': scenario,
                                                'strategy': strategy})])
            writer.write(suite.DIAGNOSTICS, suite.serialize(diag, suite.DIAG), stamp)
    return writer.close()


def config_from_bag(path: os.PathLike | str):
    """The SimulationConfig a golden bag (or a run recorded by ``mre run``) was made with,
    from its ``custom_data``; ``None`` if the bag does not say."""
    from mre_sim.simulation import config_from_settings
    custom = read_metadata(Path(path)).get('custom_data') or {}
    if 'mre.scenario' not in custom:
        return None
    return config_from_settings(custom['mre.scenario'], custom['mre.strategy'],
                                float(custom['mre.duration']), float(custom['mre.rate_hz']),
                                json.loads(custom.get('mre.settings', '[]')))


def core_replay(columns: Mapping[str, np.ndarray], cfg) -> dict[str, np.ndarray]:
    """Recompute the control path from recorded samples, as the nodes do per sample k:

    the observer takes the deflection, rate and S of sample k and the current the plant
    reports it held over the previous period (``applied_current``); the controller takes
    the state and Phi^_k; the driver inverts the nominal model nearest its previous
    command. Returns ``phi_hat``, ``force_cmd``, ``current`` and the controller-state
    columns.
    """
    from mre_control.core.absorber import hysteretic_stiffness
    from mre_control.core.controller import control_step, controller_init
    from mre_control.core.inverse import inverse_current
    from mre_control.core.observer import observer_init, observer_step
    cp, op, nominal, dt = cfg.controller, cfg.observer, cfg.nominal, cfg.dt
    n = int(np.asarray(columns['xs']).size)
    names = ('phi_hat', 'force_cmd', 'current') + suite.CONTROLLER_STATE_NAMES
    out = {name: np.full(n, math.nan) for name in names}
    ctrl = controller_init(cp)
    last_cmd = cp.passive_current if cp.strategy == 'passive' else 0.0
    obs = observer_init(op)
    phi_hat = (hysteretic_stiffness(columns['applied_current'][0], nominal) * op.state0
               if op.form == 'z' else op.state0)
    for k in range(n):
        xs, vs = float(columns['xs'][k]), float(columns['vs'][k])
        xu, vu = float(columns['xu'][k]), float(columns['vu'][k])
        applied = float(columns['applied_current'][k])
        x, v, s = xs - xu, vs - vu, vs + cp.lam * xs
        if k:
            obs, phi_hat = observer_step(obs, x, v, s, applied, dt, op, nominal)
        else:
            obs = observer_init(op, x, v, s)
        ctrl, res = control_step((xs, vs, xu, vu), phi_hat, ctrl, cp, nominal, dt)
        last_cmd = inverse_current(res.force, x, v, nominal, cp.i_max, last_cmd)
        values = {'phi_hat': phi_hat, 'force_cmd': res.force, 'current': last_cmd,
                  'S': res.s, 'eta': res.eta, 'b1_hat': ctrl.b1, 'b2_hat': ctrl.b2,
                  'b3_hat': ctrl.b3, 'u_a': res.u_a, 'u_ann': res.u_ann, 'u_au': res.u_au,
                  'xi': ctrl.xi, 'excess': res.excess, 'u_c': res.u_c, 'u_min': res.u_min,
                  'u_max': res.u_max, 'eps_hat': ctrl.eps}
        for name in names:
            out[name][k] = float(values[name])
    return out


RIG_GOLDEN_RUNS: tuple[tuple[str, str, float, str, int, tuple[str, ...]], ...] = (
    ('bump', 'proposed', 0.6, 'typical', 1, ('road.start=0.1',)),
)
"""(scenario, strategy, duration [s], sensor grade, sensor seed, settings) of each rig
golden bag (``bags/rig/<scenario>_<grade>``)."""
RIG_BAG_TOPICS = ('/mre/sensors/sprung_imu', '/mre/sensors/unsprung_imu',
                  '/mre/sensors/deflection', '/mre/state', '/mre/state_truth',
                  '/mre/current_cmd')
"""What a rig golden bag holds: the raw sensors, the estimate, the truth, the currents."""


def rig_golden_name(scenario: str, grade: str) -> str:
    """Directory name of a rig golden bag (under ``bags/rig``)."""
    return f'{scenario}_{grade}'


def write_rig_bag(path: os.PathLike | str, scenario: str = 'bump', strategy: str = 'proposed',
                  duration: float = 0.6, grade: str = 'typical', seed: int = 1,
                  settings: Sequence[str] = (), compression: str = 'zstd') -> dict[str, Any]:
    """Simulate one closed loop with rig sensors offline (:func:`mre_sim.rig_loop.simulate_rig`,
    default estimator) and write the topics the plant and the state_estimator publish
    for it (:data:`RIG_BAG_TOPICS`, as the nodes lay them out), stamps ``k * dt``.

    Returns the bag's metadata. ``path`` must not exist.
    """
    from mre_control.core.sensors import sensor_suite
    from mre_control.ros.topics import DEFLECTION_NAMES, SENSOR_FRAMES
    from mre_sim.rig_loop import simulate_rig
    from mre_sim.simulation import config_from_settings
    cfg = config_from_settings(scenario, strategy, duration, 1000.0, list(settings))
    suite_ = sensor_suite(grade)
    cols = simulate_rig(cfg, suite_, seed=seed).columns
    zr_dot = cfg.road().velocity(np.arange(cfg.steps) * cfg.dt)
    variance = {c: suite_.channel(c).white_variance(cfg.dt) for c in ('acc_s', 'acc_u')}
    custom = {
        'mre.generator': 'mre_sim.golden.write_rig_bag (offline simulate_rig, no ROS graph)',
        'mre.scenario': scenario, 'mre.strategy': strategy,
        'mre.duration': repr(float(cfg.duration)), 'mre.rate_hz': repr(float(cfg.rate_hz)),
        'mre.settings': json.dumps(list(settings)), 'mre.sensors': grade,
        'mre.sensor_seed': str(seed),
    }
    writer = BagWriter(path, compression=compression, custom_data=custom, flush_interval=0.0)
    for topic in RIG_BAG_TOPICS:
        msgtype, qos = suite.ALL_TOPICS[topic]
        writer.add_topic(topic, msgtype, offered_qos_profiles=[qos])
    current0 = cfg.controller.passive_current if strategy == 'passive' else 0.0
    names = list(cols)
    table = np.column_stack([cols[c] for c in names])
    for k in range(cfg.steps):
        stamp = int(round(k * 1e9 / cfg.rate_hz))
        row = dict(zip(names, table[k].tolist()))
        applied = current0 if k == 0 else float(cols['current'][k - 1])
        messages = [
            (suite.SPRUNG_IMU, suite.imu_z(stamp, row['raw_acc_s'], variance['acc_s'],
                                           SENSOR_FRAMES['sprung_imu'])),
            (suite.UNSPRUNG_IMU, suite.imu_z(stamp, row['raw_acc_u'], variance['acc_u'],
                                             SENSOR_FRAMES['unsprung_imu'])),
            (suite.DEFLECTION, suite.joint_state(stamp, DEFLECTION_NAMES,
                                                 [row['raw_deflection']],
                                                 frame_id=SENSOR_FRAMES['deflection'])),
            (suite.STATE_TRUTH, suite.joint_state(
                stamp, suite.STATE_NAMES, [row['xs'], row['xu'], row['zr'], 0.0],
                [row['vs'], row['vu'], float(zr_dot[k]), 0.0], [0.0, 0.0, 0.0, applied])),
            (suite.STATE, suite.joint_state(
                stamp, suite.STATE_NAMES, [row['xs_hat'], row['xu_hat'], 0.0, 0.0],
                [row['vs_hat'], row['vu_hat'], 0.0, 0.0], [0.0, 0.0, 0.0, applied])),
            (suite.CURRENT, suite.joint_state(stamp, suite.COIL_NAMES,
                                              effort=[row['current']])),
        ]
        for topic, msg in messages:
            writer.write(topic, suite.serialize(msg, suite.ALL_TOPICS[topic][0]), stamp)
    return writer.close()


def rig_replay(path: os.PathLike | str) -> dict[str, np.ndarray]:
    """Feed a rig bag's raw sensor samples (with the variance each Imu carries, and the
    applied current its /mre/state carries) through the estimator core, as the
    state_estimator node does, and return
    the recorded and the recomputed estimates: ``{name: array}`` for ``xs, vs, xu, vu``
    (recorded) and ``xs_replayed`` .. (recomputed), one row per sample."""
    from mre_control.bag.reader import read_bag
    from mre_control.core.estimator import EstimatorParams, StateEstimator
    from mre_control.core.sensors import sensor_suite
    from mre_control.ros.guard import read_state
    from mre_control.ros.imu import GIVEN, NOT_PROVIDED, z_variance

    def imu(msg) -> tuple[float | None, float | None]:
        variance, how = z_variance(msg.linear_acceleration_covariance)
        return (None if how == NOT_PROVIDED else msg.linear_acceleration.z,
                variance if how == GIVEN else None)

    custom = read_metadata(Path(path)).get('custom_data') or {}
    rate = float(custom['mre.rate_hz'])
    data = read_bag(path, RIG_BAG_TOPICS)
    est = StateEstimator(EstimatorParams(), sensor_suite(custom['mre.sensors']), 1.0 / rate)
    state = [read_state(m) for m in data[suite.STATE].messages]
    acc_s = data[suite.SPRUNG_IMU].messages
    acc_u = data[suite.UNSPRUNG_IMU].messages
    defl = data[suite.DEFLECTION].messages
    out: dict[str, list[float]] = {k: [] for k in ('xs', 'vs', 'xu', 'vu', 'xs_replayed',
                                                   'vs_replayed', 'xu_replayed',
                                                   'vu_replayed')}
    for k, recorded in enumerate(state):
        (a_s, v_s), (a_u, v_u) = imu(acc_s[k]), imu(acc_u[k])
        e = est.update(a_s, a_u, defl[k].position[0], recorded[5], (v_s, v_u, None))
        for name, value in zip(('xs', 'vs', 'xu', 'vu'), recorded[:4]):
            out[name].append(value)
        for name, value in zip(('xs', 'vs', 'xu', 'vu'), (e.xs, e.vs, e.xu, e.vu)):
            out[f'{name}_replayed'].append(value)
    return {k: np.asarray(v) for k, v in out.items()}
