"""Discrete Kalman filter from raw rig sensors to the controller's state (xs, vs, xu, vu).

Two process models (``EstimatorParams.model``):

``kinematic``
    State ``(xs, vs, xu, vu, bs, bu, bd)``: positions [m], velocities [m/s],
    accelerometer offsets [m/s²] and the deflection sensor's zero error [m]. The measured
    accelerations are the inputs (trapezoidal over the period); the deflection is the
    measurement. Needs no plant model; its process noise is what the trapezoid neglects
    (:mod:`mre_control.core.kinematic`): the sensor noise, the curvature of the
    acceleration and, in a period where the applied current changed, the absorber's
    force step at an unknown time; the scales of the last two are fitted online to the
    innovations (``noise_fit_rate``). Each channel's known sample delay is
    modelled: the filter runs ``lag`` samples behind (the largest delay of the suite) on
    channels realigned to a common time, and its output is that estimate carried
    forward to the present on the accelerations that have arrived since, the last one
    held.
``quarter_car``
    State ``(xs, vs, xu, vu, zr, bs, bu)``: the quarter car (8a)-(8b) with the nominal
    absorber at the applied current, its hysteretic force Phi from the Bouc–Wen
    observer (:func:`mre_control.core.observer.observer_step`, without correction)
    driven by the estimated deflection; the road zr is a random walk (a disturbance).
    Accelerations and deflection are all measurements.

Absolute positions. Accelerations and the deflection see xs and xu only through double
integration: a common shift of both (and of the road) is unobservable, and a bias
makes the integral drift. Both models therefore take a *washout* pseudo-measurement
``xs = 0``, ``xu = 0`` each sample (the rig moves about its static equilibrium). Its
variance is chosen so that the filter is, in steady state, a complementary filter
whose crossover is ``washout_hz``: for a double integrator driven by white
acceleration noise of intensity q [(m/s²)² s] and a position measurement of intensity r
[m² s] the crossover is ``(q / r)^(1/4)`` rad/s, so ``r = q / (2 pi washout_hz)^4``
(kinematic: with q each period's own acceleration variance). Content of xs below
``washout_hz`` is lost: that is what S = vs + lam xs costs.

Bad samples. A non-finite reading, or one at a channel's rail (saturated: the true
value is unknown), is rejected and counted; it never reaches the state. The kinematic
model holds the last good acceleration, with variance ``acc_prior_sd²`` (what the mass
did over that period is not known: the deflection and the other mass tell), for up to
``missing_limit`` samples, then uses 0; the quarter-car model drops the missing rows of the
measurement (its own prediction fills in). A channel rejected for more than
``missing_limit`` samples in a row is flagged ``lost`` until a good sample arrives. A
non-finite result (never observed) resets the filter to its initial state (counted).

NIS: the normalised innovation squared ``nu^T S^-1 nu`` of the sensor rows of each
update (not the washout rows), with its degrees of freedom (the number of sensor rows
used: 1 kinematic, 3 quarter_car; 0 and NaN when every channel was rejected); on a
consistent filter its mean over N samples of m rows lies in
``chi2(N m)^-1(0.025, 0.975) / N`` (:func:`nis_band`). For the kinematic model it is the
NIS of the realigned sample ``lag`` periods back.

Per-sample noise. ``update`` takes an optional variance per channel (a sensor message's
own covariance); None uses the suite's (noise and LSB).
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, fields
import math
from typing import Any, NamedTuple

import numpy as np

from . import kinematic as kin
from .errors import require, require_finite
from .observer import ObserverParams, observer_init
from .params import PlantParams
from .quarter_car_filter import QuarterCarModel
from .sensors import CHANNELS, SensorSuite

MODELS = ('kinematic', 'quarter_car')
STEP_SPAN = 25
"""Samples after a current change whose NIS the step-noise scale is fitted to: without the
fit the NIS stays raised for about this long after a step (the velocity error the step
leaves is corrected through the deflection over some 20 samples; docs/estimation.md)."""
NIS_CAP = 20.0
"""Largest NIS one sample may feed the step-noise fit (chi²(1) exceeds it with probability
8e-6): a saturated or glitched sample must not blow the scale up."""
STEP_SCALE_LIMITS = (1e-3, 1e3)
"""Range of the fitted step-noise scale [-]."""
CURVATURE_SCALE_LIMITS = (1.0, 1e3)
"""Range of the fitted curvature-noise scale [-]: the curvature of the samples is what a
smooth acceleration misses at least; the fit only adds what a rough one (a road's
roughness through the tyre) does between the samples."""
STATE_NAMES = {'kinematic': kin.STATE,
               'quarter_car': ('xs', 'vs', 'xu', 'vu', 'zr', 'bs', 'bu')}


@dataclass(frozen=True)
class EstimatorParams:
    """Estimator settings, SI units.

    Attributes
    ----------
    model : str
        'kinematic' (default) or 'quarter_car', see module doc.
    washout_hz : float
        Crossover of the position washout [Hz], in [1e-4, 10].
    acc_sd_floor : float
        Least white acceleration sd per sample assumed [m/s²] (a numerical floor for an
        exact sensor; the within-period variation has its own process noise), in
        [1e-6, 10].
    deflection_sd_floor : float
        Least deflection measurement sd [m], in [1e-9, 1e-2].
    bias_sd0 : float
        Prior sd of each accelerometer bias [m/s²], in [0, 100].
    deflection_bias_sd0 : float
        kinematic: prior sd of the deflection sensor's zero error [m], in [0, 1e-2].
    position_sd0, velocity_sd0 : float
        Prior sd of positions [m] and velocities [m/s] (the run starts at rest), in
        [1e-9, 1] and [1e-9, 10].
    model_acc_sd : float
        quarter_car: sd of the unmodelled acceleration per sample [m/s²], in [1e-6, 100].
    road_rate_sd : float
        quarter_car: sd of the road velocity driving the zr random walk [m/s],
        in [1e-6, 100].
    acc_prior_sd : float
        kinematic: sd of an acceleration whose sensor is lost [m/s²], in [1e-3, 1e3].
    missing_limit : int
        Rejected samples in a row after which a channel is flagged lost, in [1, 100000].
    noise_fit_rate : float
        kinematic: rate [-] of the innovation-based fit of the force-step and curvature
        noise scales (0: the derived terms as they are), in [0, 1].
    """

    model: str = 'kinematic'
    washout_hz: float = 0.05
    acc_sd_floor: float = 1e-3
    deflection_sd_floor: float = 1e-7
    bias_sd0: float = 1.0
    deflection_bias_sd0: float = 1e-4
    position_sd0: float = 1e-6
    velocity_sd0: float = 1e-6
    model_acc_sd: float = 0.5
    road_rate_sd: float = 0.5
    acc_prior_sd: float = 20.0
    missing_limit: int = 20
    noise_fit_rate: float = 0.06

    RANGES = {
        'washout_hz': (1e-4, 10.0), 'acc_sd_floor': (1e-6, 10.0),
        'deflection_sd_floor': (1e-9, 1e-2), 'bias_sd0': (0.0, 100.0),
        'deflection_bias_sd0': (0.0, 1e-2),
        'position_sd0': (1e-9, 1.0), 'velocity_sd0': (1e-9, 10.0),
        'model_acc_sd': (1e-6, 100.0), 'road_rate_sd': (1e-6, 100.0),
        'acc_prior_sd': (1e-3, 1e3), 'noise_fit_rate': (0.0, 1.0),
    }

    def __post_init__(self) -> None:
        require(self.model in MODELS, 'model', self.model, f'one of {MODELS}')
        for f in fields(self):
            if f.name in self.RANGES:
                value = getattr(self, f.name)
                require_finite(f.name, value)
                lo, hi = self.RANGES[f.name]
                require(lo <= value <= hi, f.name, value, f'in [{lo}, {hi}]')
        require(isinstance(self.missing_limit, int) and 1 <= self.missing_limit <= 100000,
                'missing_limit', self.missing_limit, 'an integer in [1, 100000]')


def nis_band(samples: int, dof_per_sample: float, level: float = 0.95) -> tuple[float, float]:
    """Two-sided ``level`` band of the mean NIS over ``samples`` updates of
    ``dof_per_sample`` rows each, for a consistent filter (chi-square)."""
    from scipy.stats import chi2
    k = samples * dof_per_sample
    tail = 0.5 * (1.0 - level)
    return float(chi2.ppf(tail, k) / samples), float(chi2.ppf(1.0 - tail, k) / samples)


class EstimatorOutput(NamedTuple):
    """One estimate: positions [m], velocities [m/s], biases [m/s²], NIS [-] and its
    degrees of freedom, and whether any channel is lost (degraded)."""

    xs: float
    vs: float
    xu: float
    vu: float
    bs: float
    bu: float
    nis: float
    dof: int
    degraded: bool


class StateEstimator(QuarterCarModel):
    """The Kalman filter of the module doc, one sample at a time.

    Parameters
    ----------
    params : EstimatorParams
    suite : SensorSuite
        The sensors the filter is tuned for (noise, LSB, drift, rails, delays).
    dt : float
        Sample period [s].
    nominal : PlantParams
        Model of the plant (``quarter_car`` only, but always validated).
    """

    def __init__(self, params: EstimatorParams, suite: SensorSuite, dt: float,
                 nominal: PlantParams = PlantParams()):
        require(dt > 0.0 and math.isfinite(dt), 'dt', dt, '> 0 s')
        self.params, self.suite, self.dt, self.nominal = params, suite, dt, nominal
        self.names = STATE_NAMES[params.model]
        self.rejected = {f'{c}_{why}': 0 for c in CHANNELS
                         for why in ('non_finite', 'range', 'missing')}
        self.resets = 0
        # kinematic: every channel realigned to the time of the most delayed one
        self.delays = tuple(suite.channel(c).delay for c in CHANNELS)
        self._rails = {c: suite.channel(c).rails for c in CHANNELS}
        self.lag = max(self.delays) if params.model == 'kinematic' else 0
        self._setup()
        self.reset()

    def configure(self, params: EstimatorParams, nominal: PlantParams | None = None) -> None:
        """New settings (a live parameter change): the noise model is rebuilt, the state
        and its covariance carry over. The state layout (``model``) cannot change."""
        require(params.model == self.params.model, 'model', params.model,
                f'{self.params.model} (the running filter\'s; restart to change it)')
        self.params = params
        if nominal is not None:
            self.nominal = nominal
        self._setup()

    # -- noise model -------------------------------------------------------------------
    def _acc_var(self, name: str) -> float:
        spec = self.suite.channel(name)
        return max(spec.white_variance(self.dt), self.params.acc_sd_floor ** 2)

    def _setup(self) -> None:
        op, dt = self.params, self.dt
        self._var_s, self._var_u = self._acc_var('acc_s'), self._acc_var('acc_u')
        defl = self.suite.deflection
        self._r_defl = max(defl.white_variance(dt), op.deflection_sd_floor ** 2)
        # Washout: r = q / w^4 with q the acceleration intensity [(m/s²)² s]; per sample
        # a measurement of intensity r has variance r / dt.
        w = 2.0 * math.pi * op.washout_hz
        q_s = (self._var_s if op.model == 'kinematic' else op.model_acc_sd ** 2) * dt
        q_u = (self._var_u if op.model == 'kinematic' else op.model_acc_sd ** 2) * dt
        self._r_pos = (q_s / w ** 4 / dt, q_u / w ** 4 / dt)
        self._drift = tuple(self.suite.channel(c).bias_drift ** 2 * dt for c in CHANNELS)
        self._obs_params = ObserverParams(c6=0.0)

    def reset(self) -> None:
        """Back to the prior: at rest, offsets unknown (``bias_sd0``,
        ``deflection_bias_sd0``); the realignment buffers emptied."""
        op = self.params
        sd = {'xs': op.position_sd0, 'xu': op.position_sd0, 'zr': op.position_sd0,
              'vs': op.velocity_sd0, 'vu': op.velocity_sd0, 'bs': op.bias_sd0,
              'bu': op.bias_sd0, 'bd': op.deflection_bias_sd0}
        var = [max(sd[k], 1e-12) ** 2 for k in self.names]
        self.x: Any
        self.p: Any
        if op.model == 'kinematic':
            self.x = [0.0] * len(var)
            self.p = [[v if i == j else 0.0 for j in range(len(var))]
                      for i, v in enumerate(var)]
            # (reading or None, its variance or None) per channel, oldest first: the
            # oldest is the reading of the filter's time, lag samples back
            self._queue: list[deque[tuple[Any, Any]]] = [
                deque(maxlen=self.lag - d + 1) for d in self.delays]
            self._currents: deque[float] = deque(maxlen=self.lag + 2)
            self._acc = [[math.nan, math.nan], [math.nan, math.nan]]  # a_{j-2}, a_{j-1}
            self._aligned_miss = [0, 0]
            self._stepped = False        # whether the previous period had a force step
            self._since_step = STEP_SPAN   # periods since the last current change
            self._step_scale = 1.0         # fitted scales of the step and curvature noise
            self._curvature_scale = 1.0
            self._now = [0.0] * len(var)
        else:
            self.x = np.zeros(len(var))
            self.p = np.diag(var)
        self._miss = {c: 0 for c in CHANNELS}
        self._obs = observer_init(self._obs_params)
        self._phi = 0.0
        self._first = True

    # -- sample intake -----------------------------------------------------------------
    def _accept(self, name: str, value: float | None) -> bool:
        """Whether a raw reading can be used; counts the rejects (None: no reading
        arrived, counted as missing) and the run of them."""
        if value is None:
            self.rejected[f'{name}_missing'] += 1
        elif not math.isfinite(value):
            self.rejected[f'{name}_non_finite'] += 1
        else:
            lo, hi = self._rails[name]
            if lo < value < hi:
                self._miss[name] = 0
                return True
            self.rejected[f'{name}_range'] += 1
        self._miss[name] += 1
        return False

    @property
    def step_scale(self) -> float:
        """The fitted scale of the force-step noise [-] (1: the uniform-timing model)."""
        return self._step_scale if self.params.model == 'kinematic' else 1.0

    @property
    def curvature_scale(self) -> float:
        """The fitted scale of the curvature noise [-] (1: a smooth acceleration)."""
        return self._curvature_scale if self.params.model == 'kinematic' else 1.0

    @property
    def lost(self) -> dict[str, bool]:
        """Channels rejected for more than ``missing_limit`` samples in a row."""
        return {c: n > self.params.missing_limit for c, n in self._miss.items()}

    # -- the kinematic model -----------------------------------------------------------
    def _period_current(self, back: int) -> float:
        """The current [A] applied over the period that ended ``back`` samples before the
        newest one (the first one before there was any)."""
        c = self._currents
        return c[-1 - back] if back < len(c) else c[0]

    def _acceleration(self, m: int, reading: tuple[float | None, float | None], stepped: bool
                      ) -> tuple[float, float, float, kin.Block]:
        """Mass ``m``'s accelerations at the start and end of the realigned period [m/s²],
        the size of its force step (0 if none) and its own process noise."""
        op, dt = self.params, self.dt
        value, variance = reading
        a_prev, a0 = self._acc[m]
        self._aligned_miss[m] = 0 if value is not None else self._aligned_miss[m] + 1
        lost = self._aligned_miss[m] > op.missing_limit
        if value is not None:
            a1 = value
        else:            # hold the last good acceleration, or 0 once the sensor is lost
            a1 = 0.0 if lost or math.isnan(a0) else a0
        if math.isnan(a0):          # the first period: no earlier sample, hold this one
            a0 = a1
        var = self._var_s if m == 0 else self._var_u
        if variance is not None:
            var = max(variance, op.acc_sd_floor ** 2)
        if lost:
            a0, var = 0.0, op.acc_prior_sd ** 2
        elif value is None:   # held: what the mass did over this period is not known
            var = op.acc_prior_sd ** 2
        self._acc[m] = [a0, a1]
        qxx, qxv, qvv = kin.white_noise(var, dt)
        change = 0.0
        if stepped:
            # the change between the samples less what their noise explains (2 var)
            d = a1 - a0
            change = math.copysign(math.sqrt(max(d * d - 2.0 * var, 0.0)), d)
        elif not (self._stepped or math.isnan(a_prev)):
            # (a second difference across a step would be the step, not curvature)
            d2 = math.sqrt(max((a1 - 2.0 * a0 + a_prev) ** 2 - 6.0 * var, 0.0))
            cxx, cxv, cvv = (self._curvature_scale * v for v in kin.curvature_noise(d2, dt))
            qxx, qxv, qvv = qxx + cxx, qxv + cxv, qvv + cvv
        return a0, a1, change, (qxx, qxv, qvv)

    def _period(self, aligned: list[tuple[float | None, float | None]], stepped: bool
                ) -> tuple[list[tuple[float, float]], list[list[float]]]:
        """Both masses' increments over the realigned period and the process noise of
        (xs, vs, xu, vu)."""
        per = [self._acceleration(m, aligned[m], stepped) for m in (0, 1)]
        q = [[0.0] * 4 for _ in range(4)]
        for m, (_, _, _, (qxx, qxv, qvv)) in enumerate(per):
            i = 2 * m
            q[i][i], q[i][i + 1], q[i + 1][i], q[i + 1][i + 1] = qxx, qxv, qxv, qvv
        if stepped:      # one step, one time: both masses' errors scale the same timing
            txx, txv, tvv = kin.step_timing(self.dt)
            timing = ((txx, txv), (txv, tvv))
            g = [per[i // 2][2] for i in range(4)]
            for i in range(4):
                for j in range(4):
                    q[i][j] += self._step_scale * g[i] * g[j] * timing[i % 2][j % 2]
        return [kin.increments(a0, a1, self.dt) for a0, a1, _, _ in per], q

    def _fit_scales(self, nis: float) -> None:
        """Innovation-based fit of the two noise terms whose size the samples do not
        give: ``log scale`` moves by ``noise_fit_rate * (NIS - 1)``, the step scale on
        each sample within STEP_SPAN of a current change (how the force steps within the
        period is the rig's: amplifier, coil, absorber), the curvature scale on the
        others (how rough the acceleration is between samples), so that the NIS of each
        kind of sample averages 1."""
        rate = self.params.noise_fit_rate
        if not rate:
            return
        factor = math.exp(rate * (min(nis, NIS_CAP) - 1.0))
        if self._since_step < STEP_SPAN:
            lo, hi = STEP_SCALE_LIMITS
            self._step_scale = min(max(self._step_scale * factor, lo), hi)
        else:
            lo, hi = CURVATURE_SCALE_LIMITS
            self._curvature_scale = min(max(self._curvature_scale * factor, lo), hi)

    def _step_kinematic(self, readings: list[tuple[float | None, float | None]],
                        current: float) -> tuple[float, int]:
        for queue, reading in zip(self._queue, readings):
            queue.append(reading)
        self._currents.append(current)
        if len(self._currents) <= self.lag:
            # the realigned time is before the first sample: the sensors repeat their
            # first reading until the delayed ones arrive (the rig at rest); the prior holds
            return math.nan, 0
        aligned = [queue[0] for queue in self._queue]
        # a current change at the start of the realigned period steps the absorber force
        stepped = self._period_current(self.lag) != self._period_current(self.lag + 1)
        inputs, noise = self._period(aligned, stepped)
        self._stepped = stepped
        self._since_step = 0 if stepped else self._since_step + 1
        x, p, dt = self.x, self.p, self.dt
        if not self._first:      # the first sample is the state at t0: no period yet
            kin.predict(x, p, inputs, noise, self._drift, dt)
        self._first = False
        nis, dof = math.nan, 0
        value, variance = aligned[2]
        if value is not None:
            r = self._r_defl if variance is None else max(
                variance, self.params.deflection_sd_floor ** 2)
            nu, s = kin.update(x, p, kin.DEFLECTION_ROW, value, r)
            nis, dof = nu * nu / s, 1
            self._fit_scales(nis)
        # Washout xs = 0, xu = 0 (a prior on the motion, not a sensor: not in the NIS),
        # with r = q / w^4 for this period's acceleration variance q dt = Q_vv / dt, so
        # the crossover stays washout_hz whatever the period's process noise.
        w4 = (2.0 * math.pi * self.params.washout_hz) ** 4
        for ix, iv, _ in kin.MASSES:
            kin.update(x, p, ((ix, 1.0),), 0.0, noise[iv][iv] / (dt * dt * w4))
        self._now = self._carried_forward()
        return nis, dof

    def _carried_forward(self) -> list[float]:
        """The realigned estimate carried over the last ``lag`` periods to the newest
        sample: each mass on the accelerations that have arrived for them, then the last
        one held (less the estimated offset)."""
        out = list(self.x)
        if not self.lag:
            return out
        h = 0.5 * self.dt * self.dt
        for m, (ix, iv, ib) in enumerate(kin.MASSES):
            pos, vel, b = out[ix], out[iv], out[ib]
            a0 = self._acc[m][1]
            newer = [value for value, _ in list(self._queue[m])[1:]]
            for s in range(self.lag):
                value = newer[s] if s < len(newer) else None
                a1 = a0 if value is None else value
                dx, dv = kin.increments(a0, a1, self.dt)
                pos += self.dt * vel - h * b + dx
                vel += dv - self.dt * b
                a0 = a1
            out[ix], out[iv] = pos, vel
        return out

    # -- public step ---------------------------------------------------------------------
    def update(self, acc_s: float | None, acc_u: float | None, deflection: float | None,
               current: float = 0.0,
               variances: tuple[float | None, float | None, float | None] | None = None
               ) -> EstimatorOutput:
        """Take one raw sample (accelerations [m/s²], deflection [m]; None for a channel
        whose reading did not arrive) and the coil current [A] applied over the period
        that ended at it; return the estimate.

        ``variances``: the noise variance of each reading [(m/s²)², (m/s²)², m²] (a
        sensor message's covariance), None for the suite's (kinematic model only)."""
        given = (acc_s, acc_u, deflection)
        good = tuple(self._accept(c, None if v is None else float(v))
                     for c, v in zip(CHANNELS, given))
        raw = tuple(math.nan if v is None else float(v) for v in given)
        current = float(current) if math.isfinite(current) else 0.0
        if self.params.model == 'kinematic':
            var = variances if variances is not None else (None, None, None)
            nis, dof = self._step_kinematic(
                [(raw[j] if good[j] else None, var[j]) for j in range(3)], current)
            finite = all(math.isfinite(v) for v in self.x) and all(
                math.isfinite(self.p[i][i]) for i in range(len(self.x)))
        else:
            x, p, nis, dof = self._step_quarter_car(good, raw, self.dt, current)
            self._first = False
            finite = bool(np.all(np.isfinite(x)) and np.all(np.isfinite(p)))
            if finite:
                self.x, self.p = x, 0.5 * (p + p.T)
        if not finite or math.isinf(nis):
            self.resets += 1
            self.reset()
            nis = math.nan
        return self.output(nis, dof)

    def output(self, nis: float = math.nan, dof: int = 0) -> EstimatorOutput:
        """The present estimate (see :class:`EstimatorOutput`); for the kinematic model
        carried forward to the newest sample."""
        now = self._now if self.params.model == 'kinematic' else self.x.tolist()
        v = dict(zip(self.names, now))
        return EstimatorOutput(v['xs'], v['vs'], v['xu'], v['vu'], v['bs'], v['bu'], nis,
                               dof, any(self.lost.values()))
