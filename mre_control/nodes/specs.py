"""The parameter tables of the suite's nodes: name, default, description with units,
range, read-only. Defaults come from the core's dataclasses, so a node's parameters and
``mre simulate`` start from the same numbers; ``config/mre_control.yaml`` is generated
from these tables (``python -m mre_control.runtime.suite --write``).

ROS ranges are the coarse, per-parameter limits rclpy enforces before any callback;
the core's dataclasses then validate the cross-field rules (``alpha(I)`` in (0, 1) at
both ends of the current range, ``passive_current <= i_max``, ...) in each node's
on-set-parameters callback.
"""
from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any, Iterable, Mapping

from mre_control.core.controller import (
    ADAPTATIONS,
    AUX_MODES,
    STRATEGIES,
    SWITCHINGS,
    UPDATE_SIGNS,
    ControllerParams,
)
from mre_control.core.estimator import MODELS, EstimatorParams
from mre_control.core.observer import CORRECTIONS, OBSERVER_FORMS, ObserverParams
from mre_control.core.params import PARAMETER_SETS, PlantParams
from mre_control.core.scenarios import SCENARIOS
from mre_control.core.sensors import GRADES

BIG = 1e9
DEFAULT_DEPTH = 100
"""History depth of the publishers [messages] (a reliable writer keeps this many samples
for a reader that fell behind; 10 lost the recorder 10-20 % of the commands at 1 kHz)."""
OBSERVER_INPUT_DEPTH = 1000
"""Depth of the observer node's /mre/state subscription [messages]."""


@dataclass(frozen=True)
class ParamSpec:
    """One declared ROS parameter: name, default (its type is the parameter's type),
    description with units, inclusive range, allowed strings, read-only flag."""

    name: str
    default: Any
    description: str
    lo: float | None = None
    hi: float | None = None
    choices: tuple[str, ...] = ()
    read_only: bool = False


# field -> (description with units, lo, hi)
_PLANT_FIELDS: dict[str, tuple[str, float, float]] = {
    'ms': ('sprung mass [kg]', 1e-3, 1e5),
    'mu': ('unsprung mass [kg]', 1e-3, 1e5),
    'ks': ('suspension spring stiffness [N/m]', 0.0, BIG),
    'cs': ('suspension damping [N s/m]', 0.0, 1e7),
    'kt': ('tyre stiffness (the paper\'s k_u) [N/m]', 0.0, BIG),
    'k0a': ('MRE stiffness k0 at 0 A (3a) [N/m]', 0.0, BIG),
    'k0b': ('slope of the MRE stiffness k0 with current (3a) [N/(m A)]', -BIG, BIG),
    'c0a': ('MRE viscous damping c0 at 0 A (3b) [N s/m]', 0.0, 1e7),
    'c0b': ('slope of the MRE damping c0 with current (3b) [N s/(m A)]', -1e7, 1e7),
    'alpha_a': ('linearity ratio alpha at 0 A (3c) [-], alpha(I) in (0, 1)', 0.0, 1.0),
    'alpha_b': ('slope of alpha with current (3c) [1/A]', -1.0, 1.0),
    'A_a': ('Bouc-Wen gain A at 0 A (3d) [-]', 0.0, 1e4),
    'A_b': ('slope of the Bouc-Wen gain A with current (3d) [1/A]', -1e4, 1e4),
    'beta_a': ('Bouc-Wen shape beta at 0 A (3e) [1/m]', 0.0, BIG),
    'beta_b': ('slope of beta with current (3e) [1/(m A)]', -BIG, BIG),
    'gamma_a': ('Bouc-Wen shape gamma at 0 A (3f) [1/m]', -BIG, BIG),
    'gamma_b': ('slope of gamma with current (3f) [1/(m A)]', -BIG, BIG),
    'i_max': ('largest coil current of the model [A]', 0.0, 100.0),
}

_CONTROLLER_FIELDS: dict[str, tuple[str, float | None, float | None]] = {
    'strategy': ('Control law. Switch live: the adaptive memory carries over.', None, None),
    'lam': ('Slope lambda of the sliding variable S = vs + lambda xs (11) [1/s]; must equal '
            'the observer\'s lam.', 0.0, 1e4),
    'k_sliding': ('Gain k of the adaptive law (24) [1/s].', 0.0, 1e6),
    'k_sliding_ann': ('Gain k of the RBF law (25) [N s/m].', 0.0, 1e7),
    'c1': ('Adaptation gain of b1^ (31a) [s^2/(kg^2 m^2)].', 0.0, 1e6),
    'c2': ('Adaptation gain of b2^ (31b) [1/(m^2 s^2)].', 0.0, 1e6),
    'c3': ('Adaptation gain of b3^ (31c) [1/m^2].', 0.0, 1e6),
    'c4': ('Adaptation gain of the RBF weights W^ (31d) [N/m].', 0.0, 1e6),
    'c5': ('Adaptation gain of the RBF bias eps^ (31e) [N/m].', 0.0, 1e6),
    'switch_width': ('Width delta of the switching weight eta (19) [-] (b of (19) mixes '
                     'the units of b1^, 1/b2^, 1/b3^).', 0.0, 1e6),
    'k_aux': ('Gain k_lambda of the auxiliary anti-saturation state (28) [1/s].', 0.0, 1e6),
    'eps_aux': ('epsilon of the auxiliary state (28) [N].', 0.0, 1e6),
    'mu_aux': ('Dead zone mu of the auxiliary state (28) [N].', 0.0, 1e6),
    'aux_mode': ('Auxiliary state: derived (default), paper (28 as printed) or off.',
                 None, None),
    'update_signs': ('Signs of the update laws (31a)-(31c): derived (from (32)) or printed; '
                     'gradient adaptation only.', None, None),
    'adaptation': ('How b1^..b3^ adapt: composite (least squares on the prediction error '
                   'with the applied force, plus the saturation-aware tracking error, '
                   'projected) or gradient (the paper\'s (31a)-(31c)).', None, None),
    'switching': ('Switching weight eta: normalized ((19) on the estimates\' distance from '
                  'the nominal b, unit-free) or paper ((19) as printed).', None, None),
    'b1_min': ('Lower projection bound of b1^ [1/kg] (composite); at most the nominal '
               '1/ms.', 0.0, BIG),
    'b1_max': ('Upper projection bound of b1^ [1/kg] (composite); at least the nominal '
               '1/ms.', 0.0, BIG),
    'bound_ratio': ('b2^, b3^ are projected onto [0, bound_ratio x nominal] (composite) '
                    '[-].', 0.0, 1e6),
    'forget_time': ('Memory of the least-squares estimator [s]: forgetting factor '
                    'exp(-dt/forget_time) per sample (composite).', 0.0, 1e6),
    'p0': ('Initial covariance of the normalised estimates b^/b_nominal [-] (composite; '
           'initial condition).', 0.0, 1e6),
    'p_max': ('Bound on the trace of that covariance: no forgetting at or above it [-] '
              '(composite).', 0.0, 1e9),
    'c_track': ('Weight of the tracking error S - chi in the composite law [1/s^2] '
                '(0: prediction error only).', 0.0, 1e12),
    'dead_zone': ('Prediction errors up to this size do not adapt [m/s^2] (composite).',
                  0.0, 1e6),
    'rbf_count': ('Number of Gaussian RBF neurons [-] (structural).', 1, 1000),
    'rbf_span': ('Half-range of the RBF centres over S [m/s].', 0.0, 1e3),
    'rbf_width': ('Width of each Gaussian RBF over S [m/s].', 0.0, 1e3),
    'b1_hat0': ('Initial estimate of b1 = 1/ms [1/kg] (initial condition).', -BIG, BIG),
    'b2_hat0': ('Initial estimate of b2 [1/s^2] (initial condition).', -BIG, BIG),
    'b3_hat0': ('Initial estimate of b3 [1/s] (initial condition).', -BIG, BIG),
    'eps_hat0': ('Initial RBF bias eps^ [N] (initial condition).', -BIG, BIG),
    'xi0': ('Initial auxiliary state xi [N] (initial condition).', -BIG, BIG),
    'estimate_limit': ('Numerical guard: estimates are kept within +-estimate_limit '
                       '[units of each estimate].', 0.0, 1e15),
    'passive_current': ('Coil current of the passive strategy [A], in [0, i_max].',
                        0.0, 100.0),
    'c_sky': ('Skyhook damping gain [N s/m].', 0.0, 1e8),
    'c_ground': ('Groundhook damping gain [N s/m].', 0.0, 1e8),
    'i_max': ('Current limit the feasible force set and the inverse model use [A].',
              0.0, 100.0),
}
_CONTROLLER_CHOICES = {'strategy': STRATEGIES, 'aux_mode': AUX_MODES,
                       'update_signs': UPDATE_SIGNS, 'adaptation': ADAPTATIONS,
                       'switching': SWITCHINGS}
# Initial conditions and sizes: they only act at start-up, so they are read-only.
_CONTROLLER_READ_ONLY = {'rbf_count', 'b1_hat0', 'b2_hat0', 'b3_hat0', 'eps_hat0', 'xi0',
                         'p0'}

_OBSERVER_FIELDS: dict[str, tuple[str, float | None, float | None]] = {
    'lam': ('Slope lambda of S = vs + lambda xs (11) [1/s]; must equal the controller\'s '
            'lam.', 0.0, 1e4),
    'c6': ('Correction gain c6 (31f) [N/m]: theta = -c6 S enters dPhi^/dt.', 0.0, BIG),
    'form': ('Observed state: z (Phi^ = (1-alpha(I)) k0(I) z^, default) or phi (21 as '
             'printed) (structural).', None, None),
    'correction': ('Correction term: static (theta = -c6 S) or integral (theta\' = -c6 S).',
                   None, None),
    'state0': ('Initial estimate: z^(0) [m] for form z, Phi^(0) [N] for form phi '
               '(initial condition).', -BIG, BIG),
}
_OBSERVER_CHOICES = {'form': OBSERVER_FORMS, 'correction': CORRECTIONS}
_OBSERVER_READ_ONLY = {'form', 'state0'}


def _spec(name: str, default, text: str, lo=None, hi=None, choices=(), read_only=False):
    return ParamSpec(name, default, text, lo, hi, tuple(choices), read_only)


def plant_field_specs(prefix: str, what: str) -> list[ParamSpec]:
    """One spec per PlantParams field, named ``<prefix>.<field>``."""
    base = PlantParams()
    return [_spec(f'{prefix}.{f.name}', float(getattr(base, f.name)),
                  f'{what}: {_PLANT_FIELDS[f.name][0]}.', _PLANT_FIELDS[f.name][1],
                  _PLANT_FIELDS[f.name][2]) for f in fields(PlantParams)]


def common_specs() -> list[ParamSpec]:
    """Parameters every node of the suite declares."""
    return [
        _spec('rate_hz', 1000.0, 'Control rate [Hz]: the plant\'s sample rate and the '
              'period of every discrete update (structural).', 1.0, 1e5, read_only=True),
        _spec('qos_depth', DEFAULT_DEPTH, 'History depth of the publishers [messages]: a '
              'reliable writer keeps this many samples for a reader that fell behind (the '
              'recorder) (structural).', 1, 100000, read_only=True),
        lockstep_spec(),
    ]


LOOP_READERS = ('switching_controller', 'current_driver')
"""The loop's nodes, which always read the plant's state topic (the plant waits for
them). The hysteresis_observer reads it only once something reads its /mre/hysteresis
(mre run's recorder or monitor, or a controller with hysteresis_source topic)."""
OBSERVER_NODE = 'hysteresis_observer'
MONITOR_NODE = 'mre_run_monitor'
"""The node ``mre run`` keeps in its own process (a state reader when nothing records)."""

STATE_SOURCES = ('plant', 'estimator')
"""Who publishes /mre/state: the plant (its truth, the default) or the state_estimator
(from the raw sensor topics; the plant's truth then goes to /mre/state_truth)."""
ESTIMATOR_NODE = 'state_estimator'

CONTROL_DEPTH = 1
"""Default history depth of the control path's subscriptions (see control_specs)."""


def control_specs() -> list[ParamSpec]:
    """The control path's subscriptions (plant, controller, driver)."""
    return [
        _spec('control_depth', CONTROL_DEPTH, 'History depth of the control path\'s '
              'subscriptions [messages]: the controller\'s /mre/state (and /mre/hysteresis), '
              'the driver\'s /mre/state and /mre/force_cmd, the plant\'s /mre/current_cmd. '
              '1 keeps only the newest message, so a node that fell behind answers the '
              'newest sample instead of working through a queue of stale ones (a deeper '
              'queue only adds latency). Publishers and the '
              'recording side keep qos_depth (structural).', 1, 1000, read_only=True),
    ]


def input_specs() -> list[ParamSpec]:
    """Input checks of the nodes that take /mre/state (observer, controller, driver)."""
    return [
        _spec('stale_timeout', 0.1, 'Report stale input (/diagnostics WARN \'stale input\') '
              'when no valid /mre/state sample has arrived for this long [s], once samples '
              'have arrived.', 1e-3, 3600.0),
        _spec('max_stamp_lead', 1.0, 'Real time: reject a sample stamped more than this '
              'far ahead of the node clock [s] (a clock jump or a foreign publisher); 0 '
              'disables the check (hosts without synchronised clocks). Lockstep stamps are '
              'simulated time and are not checked.', 0.0, 3600.0),
    ]


def controller_specs() -> list[ParamSpec]:
    """switching_controller: every ControllerParams field and the nominal model."""
    base = ControllerParams()
    out = common_specs() + control_specs() + input_specs()
    for f in fields(ControllerParams):
        text, lo, hi = _CONTROLLER_FIELDS[f.name]
        value = getattr(base, f.name)
        value = value if isinstance(value, (str, int)) else float(value)
        out.append(_spec(f.name, value, text, lo, hi, _CONTROLLER_CHOICES.get(f.name, ()),
                         f.name in _CONTROLLER_READ_ONLY))
    return out + observer_copy_specs() + plant_field_specs('nominal',
                                                           'Controller\'s nominal model')


HYSTERESIS_SOURCES = ('internal', 'topic')


def observer_copy_specs() -> list[ParamSpec]:
    """The controller's own observer: where Phi^ comes from, and the observer settings
    of its copy (lam is the controller's own)."""
    base = ObserverParams()
    out = [_spec('hysteresis_source', 'internal', 'Where the controller takes Phi^ from: '
                 'internal (its own copy of the observer, fed by the same /mre/state '
                 'sample: the observer is off the critical path, one DDS hop fewer) or '
                 'topic (/mre/hysteresis from the hysteresis_observer node, matched by '
                 'stamp) (structural).', choices=HYSTERESIS_SOURCES, read_only=True)]
    for f in fields(ObserverParams):
        if f.name == 'lam':
            continue
        text, lo, hi = _OBSERVER_FIELDS[f.name]
        value = getattr(base, f.name)
        out.append(_spec(f'observer.{f.name}', value if isinstance(value, str) else float(value),
                         f'Own observer (hysteresis_source internal): {text}', lo, hi,
                         _OBSERVER_CHOICES.get(f.name, ()), f.name in _OBSERVER_READ_ONLY))
    return out


def observer_specs() -> list[ParamSpec]:
    """hysteresis_observer: every ObserverParams field and the nominal model."""
    base = ObserverParams()
    out = common_specs() + input_specs() + [
        _spec('input_depth', OBSERVER_INPUT_DEPTH, 'History depth of the /mre/state '
              'subscription [messages]. The observer node is off the control path (the '
              'controller runs its own copy) and its estimate integrates every sample, so '
              'it queues samples rather than dropping them when it falls behind '
              '(structural).', 1, 100000, read_only=True)]
    for f in fields(ObserverParams):
        text, lo, hi = _OBSERVER_FIELDS[f.name]
        value = getattr(base, f.name)
        value = value if isinstance(value, str) else float(value)
        out.append(_spec(f.name, value, text, lo, hi, _OBSERVER_CHOICES.get(f.name, ()),
                         f.name in _OBSERVER_READ_ONLY))
    return out + plant_field_specs('nominal', 'Controller\'s nominal model')


def lockstep_spec() -> ParamSpec:
    return _spec('lockstep', False, 'Lockstep mode: the plant steps only when the current '
                 'of the last sample has arrived. Stamps are then simulated time, so the '
                 'nodes report no wall-clock latency (the plant reports the round trip) and '
                 'the driver\'s watchdog is off (the plant\'s lockstep_timeout takes its '
                 'place) (structural).', read_only=True)


def driver_specs() -> list[ParamSpec]:
    """current_driver: the nominal model, the current limit, the watchdog."""
    return common_specs() + control_specs() + input_specs() + [
        _spec('i_max', float(ControllerParams().i_max), _CONTROLLER_FIELDS['i_max'][0],
              0.0, 100.0),
        _spec('slew_rate', 0.0, 'Largest change of the commanded current [A/s] (the '
              'coil\'s dI/dt limit); 0 disables it (the default: the driver then equals '
              'the offline loop exactly).', 0.0, 1e6),
        _spec('watchdog_timeout', 0.005, 'Watchdog [s] (real time only; armed by the first '
              'force command): with no valid force command for this long (wall clock), '
              'failsafe_current is commanded, and again every watchdog_timeout/2 until '
              'commands return (default 5 control periods at 1 kHz).', 1e-4, 10.0),
        _spec('failsafe_current', 0.0, 'Current commanded when the watchdog trips and on '
              'shutdown [A], in [0, i_max]. 0 A de-energises the coil: the MRE\'s softest '
              'passive state, which is stable, needs no power and no working controller, '
              'and is what the absorber does if the supply fails.', 0.0, 100.0),
    ] + plant_field_specs('nominal', 'Controller\'s nominal model')


def plant_specs() -> list[ParamSpec]:
    """plant_simulator: scenario, timing, the true plant and road options."""
    sets = ('',) + tuple(sorted(PARAMETER_SETS))
    return common_specs() + control_specs() + [
        _spec('scenario', 'bump', 'Road scenario (as mre simulate --scenario).',
              choices=sorted(SCENARIOS), read_only=True),
        _spec('duration', 0.0, 'Simulated time [s]; the node exits after it. 0 runs '
              'forever.', 0.0, 1e7, read_only=True),
        _spec('substeps', 1, 'RK4 substeps per control period [-] (structural).', 1, 1000,
              read_only=True),
        _spec('ticks_per_period', 4, 'Real time on the rclpy transport: wall-clock timer '
              'ticks per control period [-]; the sample due by the clock is published at '
              'the first tick after its time (the native transport wakes at each '
              "sample's time instead) (structural).", 1, 100, read_only=True),
        _spec('sample_spin', 1e-4, 'Real time on the native transport, with the plant in '
              "one process with other loop nodes (--single-process): end the wait for each "
              "sample's time this long before it and poll until it [s], so the sample is "
              'taken on time (a timed wait ended 45-70 µs late at p50 and 160-240 µs at '
              'p99 on the 2-core VM; polling within a microsecond). Costs up to this much '
              'CPU per period; 0: a timed wait only. A plant alone in its process does '
              'not poll (on two cores that slowed the other processes) (structural).',
              0.0, 1e-3, read_only=True),
        _spec('lockstep_timeout', 0.5, 'Lockstep: step with the held current if the '
              'current of the sample has not arrived after this long [s] (counted and '
              'reported as timeouts).', 1e-3, 3600.0),
        _spec('lockstep_retry', 0.05, 'Lockstep: re-publish the pending sample after '
              'this long without its current [s]; nodes answer a repeated stamp with '
              'their cached output.', 1e-3, 60.0),
        _spec('startup_timeout', 10.0, 'Wait at most this long for min_subscribers '
              'subscribers on the state topic (the wait_for_nodes among them) and a current '
              'publisher before the first sample [s]; then start anyway, with a warning.',
              0.0, 3600.0),
        _spec('startup_settle', 0.25, 'After the subscribers have matched, wait this long '
              'before the first sample [s]: matching is seen by the publisher first, and a '
              'reader that has not yet matched drops best-effort samples.', 0.0, 60.0),
        _spec('min_subscribers', len(LOOP_READERS), 'Subscribers of the state topic to '
              'wait for before the first sample [-] (controller and driver; mre run adds '
              'the observer and its recorder, or its own monitor when the run is not '
              'recorded, which read the observer\'s output).', 0, 100, read_only=True),
        _spec('wait_for_nodes', ','.join(LOOP_READERS), 'Nodes that must have subscribed '
              'to the state topic before the first sample, comma-separated (a bare name in '
              'any namespace, or /namespace/name), on top of the min_subscribers count: a '
              'reader of another program on the domain (ros2 topic echo) cannot start the '
              'run early. Empty: the count alone. (A string, not a string array: an empty '
              'array has no type in a ROS 2 params file or on the command line.)',
              read_only=True),
        _spec('plant_set', '', 'Named true-plant parameter set; empty: use the plant.* '
              'parameters. A named set overwrites all plant.* at start-up.', choices=sets,
              read_only=True),
        _spec('road', '', 'Road options as key=value,key=value (e.g. height=0.01,'
              'start=0.2), on top of the scenario\'s.', read_only=True),
        initial_current_spec(),
    ] + sensor_specs() + [
        _spec('state_source', 'plant', 'Who publishes /mre/state: plant (this node, the '
              'true state) or estimator (the state_estimator node, from the raw sensor '
              'topics; this node then publishes its true state on /mre/state_truth and '
              'waits for the readers of that topic and of the sensor topics) '
              '(structural).', choices=STATE_SOURCES, read_only=True),
    ] + plant_field_specs('plant', 'True plant')


def initial_current_spec() -> ParamSpec:
    """The current before the first command (the plant holds it; the estimator reports
    it as applied until the first command)."""
    return _spec('initial_current', 0.0, 'Coil current held before the first command [A] '
                 '(mre run sets passive_current for the passive strategy).', 0.0, 100.0,
                 read_only=True)


def sensor_specs() -> list[ParamSpec]:
    """The sensor grade and its noise seed (the plant's raw topics; the estimator's
    noise model)."""
    return [
        _spec('sensors', 'ideal', 'Sensor grade (docs/estimation.md) of the raw sensor '
              'topics /mre/sensors/* the plant publishes (ideal: exact, published only '
              'with state_source estimator; typical, poor: always) and of the noise model '
              'the state_estimator is tuned for (structural).',
              choices=tuple(GRADES), read_only=True),
        _spec('sensor_seed', 0, 'Seed of the sensor noise [-] (same seed, same samples as '
              'mre simulate --sensor-seed) (structural).', 0, 2 ** 31 - 1, read_only=True),
    ]


# field -> (description with units, lo, hi); the ranges are EstimatorParams.RANGES
_ESTIMATOR_FIELDS: dict[str, str] = {
    'model': 'Process model: kinematic (measured accelerations as inputs, no plant model) '
             'or quarter_car (the nominal quarter car; for study) (structural).',
    'washout_hz': 'Crossover of the position washout [Hz]: xs, xu content below it is '
                  'given up (the pseudo-measurement xs = xu = 0).',
    'acc_sd_floor': 'Least white acceleration sd per sample the filter assumes [m/s^2] '
                    '(a numerical floor for an exact sensor).',
    'deflection_sd_floor': 'Least deflection measurement sd [m].',
    'bias_sd0': 'Prior sd of each accelerometer bias [m/s^2] (initial condition).',
    'deflection_bias_sd0': 'kinematic: prior sd of the deflection sensor zero error [m] '
                           '(initial condition).',
    'position_sd0': 'Prior sd of the positions [m] (initial condition).',
    'velocity_sd0': 'Prior sd of the velocities [m/s] (initial condition).',
    'model_acc_sd': 'quarter_car: sd of the unmodelled acceleration per sample [m/s^2].',
    'road_rate_sd': 'quarter_car: sd of the road velocity of the zr random walk [m/s].',
    'acc_prior_sd': 'kinematic: sd of an acceleration whose sensor is lost [m/s^2].',
    'missing_limit': 'Rejected or missing samples in a row after which a channel is lost '
                     '(degraded, /diagnostics WARN) [-].',
    'noise_fit_rate': 'kinematic: rate of the innovation-based fit of the force-step noise '
                      '(after coil current changes) and the curvature noise (elsewhere) '
                      '[-]; 0: the derived terms as they are.',
}
_ESTIMATOR_READ_ONLY = {'model', 'bias_sd0', 'deflection_bias_sd0', 'position_sd0',
                        'velocity_sd0'}


def estimator_specs() -> list[ParamSpec]:
    """state_estimator: every EstimatorParams field, the sensor grade, the readers to
    wait for, the timing of incomplete samples."""
    base = EstimatorParams()
    out = common_specs() + control_specs() + sensor_specs()[:1]
    for f in fields(EstimatorParams):
        value = getattr(base, f.name)
        lo, hi = EstimatorParams.RANGES.get(f.name, (None, None))
        if f.name == 'missing_limit':
            lo, hi = 1, 100000
        out.append(_spec(f.name, value if isinstance(value, (str, int)) else float(value),
                         _ESTIMATOR_FIELDS[f.name], lo, hi,
                         MODELS if f.name == 'model' else (),
                         f.name in _ESTIMATOR_READ_ONLY))
    return out + [
        initial_current_spec(),
        _spec('sensor_timeout', 0.05, 'A sensor topic with no message for this long [s] is '
              'missing: /diagnostics WARN, and samples no longer wait for it (not in lockstep: '
              'there wall time says nothing, and a sample waits for every channel until a '
              'newer sample arrives).', 1e-3, 60.0),
        _spec('min_subscribers', len(LOOP_READERS), 'Subscribers of /mre/state to wait for '
              'before subscribing to the sensor topics [-] (so the plant, which waits for '
              'this node on them, starts once the whole loop is matched).', 0, 100,
              read_only=True),
        _spec('wait_for_nodes', ','.join(LOOP_READERS), 'Nodes that must have subscribed to '
              '/mre/state before this node subscribes to the sensor topics, '
              'comma-separated (as the plant\'s wait_for_nodes).', read_only=True),
    ] + plant_field_specs('nominal', 'Estimator\'s model (quarter_car)')


NODE_SPECS = {
    'plant_simulator': plant_specs,
    'hysteresis_observer': observer_specs,
    'switching_controller': controller_specs,
    'current_driver': driver_specs,
    ESTIMATOR_NODE: estimator_specs,
}
"""Node name -> its parameter table."""


def node_sections(values: Mapping[str, Any], nodes: Iterable[str] | None = None
                  ) -> dict[str, dict[str, Any]]:
    """``{node: {name: value}}``: each of ``values`` in the section of every node (of
    ``nodes``, default all) that declares it. A node's own section beats ``/**`` in any
    file order (:mod:`mre_control.ros.params_files`), so a params file written so wins
    over the package file whatever it sets there. ValueError for a name no node
    declares."""
    out: dict[str, dict[str, Any]] = {}
    taken: set[str] = set()
    for name, table in NODE_SPECS.items():
        declared = {s.name for s in table()}
        taken |= declared
        if nodes is not None and name not in nodes:
            continue
        mine = {k: v for k, v in values.items() if k in declared}
        if mine:
            out[name] = mine
    unknown = sorted(set(values) - taken)
    if unknown:
        raise ValueError(f'{", ".join(unknown)}: declared by no node of the suite')
    return out
