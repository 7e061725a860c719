"""Hysteresis observer (21) with the correction term (31f).

The paper writes the observer for Phi = (1 - alpha) k0 z directly. Phi jumps whenever
the coil current changes (its factor (1 - alpha(I)) k0(I) does) while z does not, and
(9b) holds only at constant current. The default ``form='z'`` therefore observes z and
reports ``Phi^ = (1 - alpha(I)) k0(I) z^``, which equals (21) at constant current and
stays exact when the current moves every sample; ``form='phi'`` is (21) as printed.

Discretisation: Bouc–Wen is rate-independent, ``dz = A dx - beta |dx| z - gamma dx |z|``,
so the observer integrates it over the measured deflection increment of each sample
period (an RK2 step in dx) rather than in time. When the deflection rate changes sign
within the period, the path is split at the turning point of the cubic Hermite
interpolant of (x, v) at both ends, so the reversal is not lost. A piece too long for
one stable RK2 step (fast strokes: see :data:`RK2_STEP_LIMIT`) is taken in substeps.

The correction is ``theta = -c6 S`` (static, the form the Lyapunov argument (35) needs;
default) or ``theta' = -c6 S`` (integral, as (31f) is printed).
"""
from __future__ import annotations

from dataclasses import dataclass
import math
from typing import NamedTuple

import numpy as np

from .absorber import hysteretic_stiffness
from .backend import SCALAR, safe_denominator
from .errors import require, require_finite
from .params import PlantParams

OBSERVER_FORMS = ('z', 'phi')
CORRECTIONS = ('static', 'integral')


@dataclass(frozen=True)
class ObserverParams:
    """Observer settings.

    Attributes
    ----------
    lam : float
        Sliding-surface slope lambda of S = vs + lambda xs (11) [1/s].
    c6 : float
        Correction gain c6 [N/m]: theta = -c6 S [N/s] enters dPhi^/dt.
    form : str
        'z' (default) or 'phi' (as printed), see module doc.
    correction : str
        'static' (theta = -c6 S, default) or 'integral' (theta' = -c6 S).
    state0 : float
        Initial estimate: z^(0) [m] for form 'z', Phi^(0) [N] for form 'phi'.
    """

    lam: float = 2.0
    c6: float = 1.0
    form: str = 'z'
    correction: str = 'static'
    state0: float = 0.0

    def __post_init__(self) -> None:
        for name in ('lam', 'c6', 'state0'):
            require_finite(name, getattr(self, name))
        require(self.lam > 0.0, 'lam', self.lam, '> 0 1/s')
        require(self.c6 >= 0.0, 'c6', self.c6, '>= 0')
        require(self.form in OBSERVER_FORMS, 'form', self.form, f'one of {OBSERVER_FORMS}')
        require(self.correction in CORRECTIONS, 'correction', self.correction,
                f'one of {CORRECTIONS}')


class ObserverState(NamedTuple):
    """Observer memory: estimate (z^ [m] or Phi^ [N]), integral correction [N/s], and the
    previous sample's deflection [m], deflection rate [m/s] and S [m/s]."""

    estimate: float
    theta: float
    x_prev: float
    v_prev: float
    s_prev: float


def observer_init(op: ObserverParams, x0=0.0, v0=0.0, s0=0.0) -> ObserverState:
    """Observer state before the first sample: deflection x0 [m], rate v0 [m/s], S0 [m/s]."""
    return ObserverState(op.state0, 0.0, x0, v0, s0)


def _bouc_wen_increment(a_eff, beta, gamma, dx, s):
    return a_eff * dx - beta * abs(dx) * s - gamma * dx * abs(s)


RK2_STEP_LIMIT = 1.0
"""Largest ``(beta + |gamma|) |dx|`` of one RK2 step in the deflection [-]. The step is
stable up to 2 (the linear decay rate of z per metre is beta + |gamma|); a larger
increment is split into equal substeps. With Table 1 at 4 A this is 0.19 mm per period
(0.19 m/s deflection rate at 1 kHz); below it the step is the single RK2 step."""
MAX_SUBSTEPS = 256
"""At most this many substeps per monotone piece (|dx| up to 49 mm per period)."""


def _rk2(a_eff, beta, gamma, dx, s):
    mid = s + 0.5 * _bouc_wen_increment(a_eff, beta, gamma, dx, s)
    return s + _bouc_wen_increment(a_eff, beta, gamma, dx, mid)


def _rk2_in_deflection(a_eff, beta, gamma, dx, s, xp=SCALAR):
    """Integrate Bouc-Wen over the monotone increment dx [m] from s: one RK2 step, or
    equal substeps where one would exceed :data:`RK2_STEP_LIMIT` (per run on arrays)."""
    stiffness = (abs(beta) + abs(gamma)) * abs(dx)
    if xp is SCALAR:
        if not stiffness > RK2_STEP_LIMIT:         # (also NaN: the guard handles it)
            return _rk2(a_eff, beta, gamma, dx, s)
        n = min(math.ceil(stiffness / RK2_STEP_LIMIT), MAX_SUBSTEPS)
        h = dx / n
        for _ in range(n):
            s = _rk2(a_eff, beta, gamma, h, s)
        return s
    n = np.clip(np.ceil(np.nan_to_num(stiffness) / RK2_STEP_LIMIT), 1, MAX_SUBSTEPS)
    h = dx / n
    for i in range(int(np.max(n))):
        s = np.where(i < n, _rk2(a_eff, beta, gamma, h, s), s)
    return s


def turning_split(x0, v0, x1, v1, dt: float, xp=SCALAR):
    """Split the deflection increment of a period into two monotone pieces ``(d1, d2)``.

    If the rate changes sign, the turning point is taken at the time where the linearly
    interpolated rate vanishes, on the cubic Hermite interpolant of the end points;
    otherwise ``(x1 - x0, 0)``.
    """
    reverses = v0 * v1 < 0.0
    tau = xp.where(reverses, v0 / safe_denominator(v0 - v1, xp), 1.0)
    t2, t3 = tau * tau, tau * tau * tau
    x_turn = ((2.0 * t3 - 3.0 * t2 + 1.0) * x0 + (t3 - 2.0 * t2 + tau) * dt * v0
              + (3.0 * t2 - 2.0 * t3) * x1 + (t3 - t2) * dt * v1)
    d1 = xp.where(reverses, x_turn - x0, x1 - x0)
    return d1, (x1 - x0) - d1


def observer_step(st: ObserverState, x, v, s_new, current, dt: float, op: ObserverParams,
                  nominal: PlantParams, xp=SCALAR):
    """Advance the observer over one sample period; return ``(state, phi_hat)``.

    Parameters
    ----------
    st : ObserverState
        State at the previous sample.
    x : float or ndarray
        Deflection xs - xu at the new sample [m].
    v : float or ndarray
        Deflection rate vs - vu at the new sample [m/s].
    s_new : float or ndarray
        Sliding variable S = vs + lambda xs at the new sample [m/s].
    current : float or ndarray
        Coil current applied over the period that just ended [A].
    dt : float
        Sample period [s].
    """
    a = nominal.A_a + nominal.A_b * current
    beta = nominal.beta_a + nominal.beta_b * current
    gamma = nominal.gamma_a + nominal.gamma_b * current
    kappa = hysteretic_stiffness(current, nominal)
    d1, d2 = turning_split(st.x_prev, st.v_prev, x, v, dt, xp)
    if op.correction == 'static':
        theta = -op.c6 * st.s_prev
        theta_state = st.theta
    else:
        theta = st.theta
        theta_state = st.theta - op.c6 * st.s_prev * dt
    if op.form == 'z':
        a_eff, corr = a, dt * theta / kappa
    else:
        a_eff, corr = a * kappa, dt * theta
    est = _rk2_in_deflection(a_eff, beta, gamma, d2,
                             _rk2_in_deflection(a_eff, beta, gamma, d1, st.estimate, xp),
                             xp) + corr
    phi_hat = kappa * est if op.form == 'z' else est
    return ObserverState(est, theta_state, x, v, s_new), phi_hat


class HysteresisObserver:
    """Stateful observer (what the hysteresis_observer node holds).

    Divergence guard: a non-finite input, or a current at which the nominal model's
    (1 - alpha) k0 is not positive (never in [0, i_max]), is refused (estimate held,
    counted in :attr:`rejected_inputs`); a non-finite estimate or correction state, or an
    estimate beyond ten times the largest hysteretic force the nominal model allows,
    resets the observer (:attr:`resets`).
    """

    def __init__(self, params: ObserverParams, nominal: PlantParams, dt: float):
        self.params = params
        self.nominal = nominal
        self.dt = dt
        self.state = observer_init(params)
        self.phi_hat = self._initial_phi()
        self.resets = 0
        self.rejected_inputs = 0

    @property
    def nominal(self) -> PlantParams:
        """The nominal model; setting it also moves the divergence limit with it."""
        return self._nominal

    @nominal.setter
    def nominal(self, value: PlantParams) -> None:
        self._nominal = value
        bound = max(hysteretic_stiffness(i, value) * value.z_bound(i)
                    for i in (0.0, value.i_max))
        self.phi_limit = 10.0 * bound

    def _initial_phi(self) -> float:
        if self.params.form == 'z':
            return hysteretic_stiffness(0.0, self.nominal) * self.params.state0
        return self.params.state0

    def reset(self, x0: float = 0.0, v0: float = 0.0, s0: float = 0.0) -> None:
        """Forget the estimate; restart from the configured initial state."""
        self.state = observer_init(self.params, x0, v0, s0)
        self.phi_hat = self._initial_phi()

    def update(self, x: float, v: float, s: float, current: float) -> float:
        """Take the new sample's deflection x [m], rate v [m/s] and S [m/s], and the
        current [A] applied since the last sample; return Phi^ [N]."""
        if (not all(math.isfinite(a) for a in (x, v, s, current))
                or not hysteretic_stiffness(current, self.nominal) > 0.0):
            self.rejected_inputs += 1
            return self.phi_hat
        state, phi_hat = observer_step(self.state, x, v, s, current, self.dt, self.params,
                                       self.nominal)
        if (math.isfinite(phi_hat) and abs(phi_hat) <= self.phi_limit
                and math.isfinite(state.theta)):
            self.state, self.phi_hat = state, phi_hat
        else:
            self.resets += 1
            self.reset(x, v, s)
        return self.phi_hat


class StampedObserver:
    """The observer fed by stamped samples, as the nodes receive them.

    The first sample, and the first after a stamp gap longer than ``restart_gap`` [s]
    (a new run), start the observer from its initial state at that sample, as the
    offline loop does at k = 0; after lost samples one update spans the whole gap
    (whole periods of ``dt`` [s]). Used by the hysteresis_observer node and by the
    controller's own copy (``hysteresis_source='internal'``), so both give the same
    Phi^ for the same samples.
    """

    def __init__(self, params: ObserverParams, nominal: PlantParams, dt: float,
                 restart_gap: float = 1.0):
        self.core = HysteresisObserver(params, nominal, dt)
        self.dt = dt
        self.dt_ns = max(int(round(dt * 1e9)), 1)
        self.restart_gap_ns = int(restart_gap * 1e9)
        self.last_stamp: int | None = None
        self.restarts = 0

    @property
    def params(self) -> ObserverParams:
        return self.core.params

    @params.setter
    def params(self, value: ObserverParams) -> None:
        self.core.params = value       # memory (estimate, last sample) carries over

    @property
    def nominal(self) -> PlantParams:
        return self.core.nominal

    @nominal.setter
    def nominal(self, value: PlantParams) -> None:
        self.core.nominal = value

    @property
    def phi_hat(self) -> float:
        return self.core.phi_hat

    def update(self, stamp_ns: int, xs: float, vs: float, xu: float, vu: float,
               current: float) -> float:
        """Phi^ [N] at a sample newer than the last one: positions [m], velocities
        [m/s], and the current [A] applied over the period that ended at it."""
        core = self.core
        last = self.last_stamp
        x, v, s = xs - xu, vs - vu, vs + core.params.lam * xs
        if last is None or stamp_ns - last > self.restart_gap_ns:
            op = core.params
            core.reset(x, v, s)
            core.phi_hat = (hysteretic_stiffness(current, core.nominal) * op.state0
                            if op.form == 'z' else op.state0)
            self.restarts += last is not None
        else:
            core.dt = max(1, round((stamp_ns - last) / self.dt_ns)) * self.dt
            core.update(x, v, s, current)
        self.last_stamp = stamp_ns
        return core.phi_hat
