"""The switching adaptive controller (30) and the baselines it is compared with.

One control step at sample k takes the measured state, the observer's Phi^ and the
controller memory, and returns the feasible force command and the new memory:

* adaptive linearizing law (24) ``u_a = (k S - b2^ x - b3^ v + lam vs) / b1^``;
* RBF law (25) ``u_ann = W^T Z(S) + eps^ + k_ann S``;
* smooth switching (19) ``eta``; desired force (23) ``u_c = eta u_a + (1-eta) u_ann - Phi^``;
* auxiliary anti-saturation state xi (28)-(29) and the feasible-force saturation
  (26)-(27) at the present deflection, from the nominal inverse model;
* update laws (31a)-(31e), integrated by forward Euler over the sample period.

``x = xs - xu`` and ``v = vs - vu`` (the paper's x_r); ``lam vs`` is the paper's
"lambda x_s" (slip 5). Signs of (31a)-(31c) are re-derived from (32): see
docs/derivation.md; ``update_signs='printed'`` reproduces the paper's.

Strategies: ``proposed`` (eta from (19)), ``adaptive`` (eta = 1), ``ann`` (eta = 0),
``passive`` (constant current), ``skyhook`` and ``groundhook`` (semiactive, clipped to
the same feasible set).
"""
from __future__ import annotations

from dataclasses import dataclass, fields, replace
from functools import cached_property, lru_cache
import math
from typing import Any, NamedTuple

import numpy as np

from .absorber import active_force
from .backend import SCALAR, safe_denominator
from .composite import (
    Covariance,
    composite_update,
    composite_update_scalar,
    initial_covariance,
)
from .errors import ParameterError, require, require_finite
from .inverse import feasible_force_range
from .params import PlantParams
from .rbf import rbf_centres, rbf_features, rbf_output, rbf_update, rbf_zero_weights
from .switching import normalized_switching_weight, switching_weight

STRATEGIES = ('proposed', 'adaptive', 'ann', 'passive', 'skyhook', 'groundhook')
PAPER_STRATEGIES = ('proposed', 'adaptive', 'ann')
UPDATE_SIGNS = ('derived', 'printed')
AUX_MODES = ('derived', 'paper', 'off')
ADAPTATIONS = ('composite', 'gradient')
SWITCHINGS = ('normalized', 'paper')


@dataclass(frozen=True)
class ControllerParams:
    """Gains and settings of the controller, SI units.

    Attributes
    ----------
    strategy : str
        One of :data:`STRATEGIES`.
    lam : float
        lambda of S = vs + lambda xs (11) [1/s].
    k_sliding : float
        k of the adaptive law (24) [1/s] (S' -> -k S with exact estimates).
    k_sliding_ann : float
        k of the RBF law (25) [N s/m]: (25) adds a force, so its k has other units.
    c1, c2, c3 : float
        Adaptation gains of b1^ [1/(kg m² s^-2)...], b2^, b3^ (31a)-(31c) (paper: 2).
    c4, c5 : float
        Adaptation gains of W^ and eps^ (31d)-(31e) (paper: 4).
    switch_width : float
        delta of (19) (paper: 0.1).
    k_aux, eps_aux, mu_aux : float
        k_lambda [1/s], epsilon [N] and dead zone mu [N] of the auxiliary state (28).
    aux_mode : str
        'derived' (default), 'paper' (28) as printed, or 'off'.
    update_signs : str
        'derived' (default, from (32)) or 'printed' (31a)-(31c); ``gradient`` adaptation only.
    adaptation : str
        'composite' (default: recursive least squares on the prediction error with the
        applied force, plus the saturation-aware tracking error, projected; see
        core/composite.py) or 'gradient' (the paper's (31a)-(31c)).
    switching : str
        'normalized' (default: (19) on the distance of the estimates from the nominal
        model's b, :func:`~.switching.normalized_switching_weight`) or 'paper' ((19) as
        printed, ``min(|b1^|, 1/|b2^|, 1/|b3^|)`` in SI).
    b1_min, b1_max : float
        Projection bounds of b1^ [1/kg] (composite); must contain the nominal 1/ms.
    bound_ratio : float
        b2^, b3^ are projected onto [0, bound_ratio * nominal] (composite) [-].
    forget_time : float
        Memory of the least-squares estimator [s]: forgetting factor exp(-dt/forget_time).
    p0 : float
        Initial covariance of the normalised estimates b_i^/b_i,nom [-].
    p_max : float
        Bound on the trace of that covariance: no forgetting at or above it [-].
    c_track : float
        Weight of the tracking error in the composite law [1/s²] (0: prediction error only).
    dead_zone : float
        Prediction errors up to this size do not adapt [m/s²].
    rbf_count, rbf_span, rbf_width : int, float, float
        Number of Gaussian neurons, half-range of their centres [m/s], width [m/s].
    b1_hat0, b2_hat0, b3_hat0 : float
        Initial estimates (paper: 0.01 each).
    eps_hat0, xi0 : float
        Initial RBF bias [N] and auxiliary state [N]; W^(0) = 0.
    estimate_limit : float
        Numerical guard: estimates are kept within +-estimate_limit (reported).
    passive_current : float
        Coil current of the ``passive`` strategy [A].
    c_sky, c_ground : float
        Skyhook / groundhook gains [N s/m].
    i_max : float
        Current limit the feasible set is computed for [A].
    """

    strategy: str = 'proposed'
    lam: float = 2.0
    k_sliding: float = 80.0
    k_sliding_ann: float = 200.0
    c1: float = 2.0
    c2: float = 2.0
    c3: float = 2.0
    c4: float = 4.0
    c5: float = 4.0
    switch_width: float = 0.1
    k_aux: float = 2.0
    eps_aux: float = 0.01
    mu_aux: float = 1e-3
    aux_mode: str = 'derived'
    update_signs: str = 'derived'
    adaptation: str = 'composite'
    switching: str = 'normalized'
    b1_min: float = 0.005
    b1_max: float = 10.0
    bound_ratio: float = 10.0
    forget_time: float = 2.0
    p0: float = 1.0
    p_max: float = 100.0
    c_track: float = 1000.0
    dead_zone: float = 0.0
    rbf_count: int = 7
    rbf_span: float = 0.3
    rbf_width: float = 0.1
    b1_hat0: float = 0.01
    b2_hat0: float = 0.01
    b3_hat0: float = 0.01
    eps_hat0: float = 0.0
    xi0: float = 0.0
    estimate_limit: float = 1e9
    passive_current: float = 0.0
    c_sky: float = 1500.0
    c_ground: float = 1500.0
    i_max: float = 4.0

    def __post_init__(self) -> None:
        require(self.strategy in STRATEGIES, 'strategy', self.strategy, f'one of {STRATEGIES}')
        require(self.aux_mode in AUX_MODES, 'aux_mode', self.aux_mode, f'one of {AUX_MODES}')
        require(self.update_signs in UPDATE_SIGNS, 'update_signs', self.update_signs,
                f'one of {UPDATE_SIGNS}')
        require(self.adaptation in ADAPTATIONS, 'adaptation', self.adaptation,
                f'one of {ADAPTATIONS}')
        require(self.switching in SWITCHINGS, 'switching', self.switching,
                f'one of {SWITCHINGS}')
        for f in fields(self):
            if f.type in ('float', float):
                require_finite(f.name, getattr(self, f.name))
        for name in ('lam', 'switch_width', 'rbf_width', 'eps_aux', 'mu_aux', 'i_max',
                     'estimate_limit', 'rbf_span', 'b1_min', 'bound_ratio', 'forget_time',
                     'p0', 'p_max'):
            require(getattr(self, name) > 0.0, name, getattr(self, name), '> 0')
        for name in ('k_sliding', 'k_sliding_ann', 'c1', 'c2', 'c3', 'c4', 'c5', 'k_aux',
                     'c_sky', 'c_ground', 'c_track', 'dead_zone'):
            require(getattr(self, name) >= 0.0, name, getattr(self, name), '>= 0')
        require(isinstance(self.rbf_count, int) and 1 <= self.rbf_count <= 1000,
                'rbf_count', self.rbf_count, 'an integer in [1, 1000]')
        require(0.0 <= self.passive_current <= self.i_max, 'passive_current',
                self.passive_current, f'in [0, i_max={self.i_max}] A')
        require(self.b1_hat0 != 0.0, 'b1_hat0', self.b1_hat0, 'non-zero')
        require(self.b1_max > self.b1_min, 'b1_max', self.b1_max,
                f'> b1_min={self.b1_min} 1/kg')
        require(self.p_max > 3.0 * self.p0, 'p_max', self.p_max,
                f'> 3 p0 = {3.0 * self.p0} (the trace of the initial covariance)')
        if self.adaptation == 'composite':
            require(self.b1_min <= self.b1_hat0 <= self.b1_max, 'b1_hat0', self.b1_hat0,
                    f'in [b1_min, b1_max] = [{self.b1_min}, {self.b1_max}] 1/kg')

    def with_values(self, **values: Any) -> 'ControllerParams':
        """Validated copy with some fields replaced (types coerced to the field's)."""
        kinds = {f.name: f.type for f in fields(self)}
        out: dict[str, Any] = {}
        for key, value in values.items():
            if key not in kinds:
                raise ParameterError(key, value, f'one of {sorted(kinds)}')
            kind = kinds[key]
            try:
                if kind in ('int', int):
                    number = float(value)
                    if not number.is_integer():
                        raise ValueError(value)
                    out[key] = int(number)
                else:
                    out[key] = str(value) if kind in ('str', str) else float(value)
            except (TypeError, ValueError):
                raise ParameterError(key, value, f'a value of type {kind}') from None
        return replace(self, **out)

    @cached_property
    def centres(self) -> np.ndarray:
        """RBF centres [m/s] (computed once per parameter set)."""
        return rbf_centres(self.rbf_count, self.rbf_span)

    @cached_property
    def centres_tuple(self) -> tuple[float, ...]:
        """RBF centres [m/s] as Python floats (the scalar backend's form)."""
        return tuple(float(c) for c in self.centres)


def check_nominal(cp: ControllerParams, nominal: PlantParams) -> None:
    """Raise :class:`ParameterError` unless the projection bounds contain the nominal b1."""
    b1 = nominal.b_true[0]
    require(cp.b1_min <= b1, 'b1_min', cp.b1_min, f'<= the nominal b1 = 1/ms = {b1:.6g} 1/kg')
    require(b1 <= cp.b1_max, 'b1_max', cp.b1_max, f'>= the nominal b1 = 1/ms = {b1:.6g} 1/kg')


class ControllerState(NamedTuple):
    """Controller memory.

    Estimates b1^..b3^ (SI), RBF weights W^ [N] and bias eps^ [N], auxiliary state xi [N];
    for the composite adaptation also the covariance of the normalised estimates, chi
    [m/s] (the part of S due to the applied force differing from the adaptive law's), and
    the previous sample's vs [m/s], x [m], v [m/s], Phi^ [N] and applied force u [N];
    ``primed`` is 1.0 once a previous sample exists.
    """

    b1: Any
    b2: Any
    b3: Any
    w: Any
    eps: Any
    xi: Any
    p11: Any = 0.0
    p12: Any = 0.0
    p13: Any = 0.0
    p22: Any = 0.0
    p23: Any = 0.0
    p33: Any = 0.0
    chi: Any = 0.0
    vs_last: Any = 0.0
    x_last: Any = 0.0
    v_last: Any = 0.0
    phi_last: Any = 0.0
    u_last: Any = 0.0
    primed: Any = 0.0


class ControlOutput(NamedTuple):
    """Everything one control step computed (all [N] unless noted)."""

    force: Any        # feasible command u, what the driver realises
    u_c: Any          # desired force (23)
    u_a: Any          # adaptive law (24)
    u_ann: Any        # RBF law (25)
    u_au: Any         # auxiliary term (29)
    excess: Any       # u_cmd - u, the saturation excess of (27)
    eta: Any          # switching weight (19) [-]
    s: Any            # sliding variable (11) [m/s]
    u_min: Any
    u_max: Any


def controller_init(cp: ControllerParams, runs: int | None = None) -> ControllerState:
    """Initial memory; ``runs`` gives a batch of that many identical runs (numpy arrays)."""
    zero = 0.0 if runs is None else np.zeros(runs)
    cov = initial_covariance(cp.p0, zero)
    return ControllerState(zero + cp.b1_hat0, zero + cp.b2_hat0, zero + cp.b3_hat0,
                           rbf_zero_weights(cp.rbf_count, runs), zero + cp.eps_hat0,
                           zero + cp.xi0, *cov, *([zero] * 7))


@lru_cache(maxsize=16)
def forgetting_factor(dt: float, forget_time: float) -> float:
    """``exp(-dt / forget_time)``: the least-squares forgetting per sample [-]."""
    return math.exp(-dt / forget_time)


def _composite_estimates(meas, phi_hat, st: ControllerState, cp: ControllerParams,
                         nominal_b: tuple, dt: float, xp):
    """Composite update of b1^..b3^ at this sample (core/composite.py).

    Returns the new estimates (SI) and covariance. The prediction error uses the
    difference quotient of vs over the period that ended and the regressor at its
    midpoint, with the force applied over it (the previous command); the tracking error
    is S_d = S - chi.
    """
    xs, vs, xu, vu = meas[0], meas[1], meas[2], meas[3]
    x = xs - xu
    v = vs - vu
    n1, n2, n3 = nominal_b
    b_old = (st.b1, st.b2, st.b3)
    cov = (st.p11, st.p12, st.p13, st.p22, st.p23, st.p33)
    theta = (b_old[0] / n1, b_old[1] / n2, b_old[2] / n3)
    y = (vs - st.vs_last) / dt
    psi = (n1 * (st.u_last + 0.5 * (phi_hat + st.phi_last)), n2 * (0.5 * (x + st.x_last)),
           n3 * (0.5 * (v + st.v_last)))
    s_mod = vs + cp.lam * xs - st.chi
    psi_now = (n1 * (st.u_last + phi_hat), n2 * x, n3 * v)
    bounds = ((cp.b1_min / n1, cp.b1_max / n1), (0.0, cp.bound_ratio), (0.0, cp.bound_ratio))
    rest = (psi, y, psi_now, s_mod, forgetting_factor(dt, cp.forget_time), cp.p_max,
            cp.dead_zone, dt * cp.c_track, bounds)
    if xp is SCALAR:   # the node's path: one run on Python floats
        if not st.primed > 0.0:
            return b_old, cov
        (t1, t2, t3), cov_new = composite_update_scalar(theta, cov, *rest)
        return (t1 * n1, t2 * n2, t3 * n3), cov_new
    theta_new, cov_new = composite_update(theta, Covariance(*cov), *rest, xp=xp)
    primed = st.primed > 0.0
    b = tuple(xp.where(primed, t * n, old) for t, n, old in zip(theta_new, nominal_b, b_old))
    return b, tuple(xp.where(primed, new, old) for new, old in zip(cov_new, cov))


def _aux_rate_split(xi, s, excess, cp: ControllerParams, dt: float, xp):
    """Advance xi over dt for the auxiliary system; see docs/derivation.md (A).

    The parts of xi' that are singular in xi (``-c / xi``) are integrated exactly as
    ``d(xi²)/dt = -2c`` so a small xi cannot overshoot through zero; the rest by Euler.
    """
    outside = abs(xi) >= cp.mu_aux
    if cp.aux_mode == 'derived':
        # xi' = -k xi - excess - (|S e| + e²/2) / xi   (|xi| >= mu)
        # xi' = -k xi - excess                         (|xi| <  mu)
        linear = xi + dt * (-cp.k_aux * xi - excess)
        c = abs(s * excess) + 0.5 * excess * excess
    else:
        # (28) as printed: xi' = -k xi - (S e + |xi|) / xi + tanh(xi / eps) (|xi| >= mu), else 0
        sgn = xp.where(xi < 0.0, -1.0, 1.0)
        linear = xi + dt * (-cp.k_aux * xi - sgn + xp.tanh(xi / cp.eps_aux))
        linear = xp.where(outside, linear, xi)
        c = s * excess
    sq = xp.maximum(linear * linear - 2.0 * c * dt, 0.0)
    sgn_lin = xp.where(linear < 0.0, -1.0, 1.0)
    magnitude = xp.sqrt(sq)
    if cp.aux_mode == 'derived':
        # In continuous time the pull-in term holds xi on the boundary |xi| = mu (it only
        # acts outside the dead zone); a sampled step must not overshoot it to zero.
        magnitude = xp.maximum(magnitude, xp.minimum(abs(linear), cp.mu_aux))
    return xp.where(outside, sgn_lin * magnitude, linear)


def control_step(meas, phi_hat, st: ControllerState, cp: ControllerParams,
                 nominal: PlantParams, dt: float, xp=SCALAR):
    """One control sample: return ``(new_state, ControlOutput)``.

    Parameters
    ----------
    meas : sequence
        ``(xs, vs, xu, vu)`` measured at this sample [m, m/s, m, m/s].
    phi_hat : float or ndarray
        Observer estimate Phi^ [N] at this sample.
    st : ControllerState
        Memory after the previous sample.
    cp : ControllerParams
        Gains and strategy.
    nominal : PlantParams
        The controller's model of the absorber (feasible set, passive force).
    dt : float
        Sample period [s], the Euler step of the update laws.
    """
    xs, vs, xu, vu = meas[0], meas[1], meas[2], meas[3]
    x = xs - xu
    v = vs - vu
    s = vs + cp.lam * xs
    u_min, u_max = feasible_force_range(x, v, nominal, cp.i_max, xp)
    strategy = cp.strategy
    if strategy not in PAPER_STRATEGIES:
        if strategy == 'passive':
            u_c = active_force(cp.passive_current, x, v, nominal)
        elif strategy == 'skyhook':
            u_c = cp.c_sky * vs
        else:  # groundhook
            u_c = -cp.c_ground * vu
        force = xp.clip(u_c, u_min, u_max)
        zero = 0.0 * s
        out = ControlOutput(force, u_c, zero, zero, zero, u_c - force, zero, s, u_min, u_max)
        if cp.adaptation == 'composite':   # so a switch to an adaptive law starts primed
            st = st._replace(vs_last=vs, x_last=x, v_last=v, phi_last=phi_hat, u_last=force,
                             primed=1.0 + zero)
        return st, out

    composite = cp.adaptation == 'composite'
    nominal_b = nominal.b_true
    if composite:
        (b1, b2, b3), cov = _composite_estimates(meas, phi_hat, st, cp, nominal_b, dt, xp)
    else:
        b1, b2, b3 = st.b1, st.b2, st.b3
    if strategy == 'proposed':
        eta = (normalized_switching_weight(b1, b2, b3, nominal_b, cp.switch_width, xp)
               if cp.switching == 'normalized'
               else switching_weight(b1, b2, b3, cp.switch_width, xp))
    else:
        eta = 1.0 + 0.0 * s if strategy == 'adaptive' else 0.0 * s
    inv_b1 = 1.0 / safe_denominator(b1, xp)
    f_lin = cp.k_sliding * s - b2 * x - b3 * v + cp.lam * vs
    u_a = f_lin * inv_b1
    z_feat = rbf_features(s, cp.centres_tuple if xp is SCALAR else cp.centres,
                          cp.rbf_width, xp)
    u_ann = rbf_output(st.w, z_feat, xp) + st.eps + cp.k_sliding_ann * s
    u_c = eta * u_a + (1.0 - eta) * u_ann - phi_hat

    xi = st.xi
    if cp.aux_mode == 'paper':
        excess = u_c - xp.clip(u_c, u_min, u_max)      # delta of (27)
        u_au = -excess - xi                               # (29)
        force = xp.clip(u_c + u_au, u_min, u_max)
    else:
        u_au = -xi if cp.aux_mode == 'derived' else 0.0 * s
        u_cmd = u_c + u_au
        force = xp.clip(u_cmd, u_min, u_max)
        excess = u_cmd - force
    xi_new = (_aux_rate_split(xi, s, excess, cp, dt, xp) if cp.aux_mode != 'off' else xi)

    ann_gain = (1.0 - eta) * s
    w_new = rbf_update(st.w, (dt * cp.c4) * ann_gain, z_feat, xp)
    eps_new = st.eps + dt * cp.c5 * ann_gain
    if composite:
        # chi' = -k chi + b1^ ((u_a - Phi^) - u): what the applied force's departure from
        # the adaptive law's did to S, removed from the error the estimates adapt on.
        chi = st.chi + dt * (-cp.k_sliding * st.chi + b1 * ((u_a - phi_hat) - force))
        p11, p12, p13, p22, p23, p33 = cov
        new = ControllerState(b1, b2, b3, w_new, eps_new, xi_new, p11, p12, p13, p22, p23,
                              p33, chi, vs, x, v, phi_hat, force, 1.0 + 0.0 * s)
    else:
        # Update laws (31a)-(31e). sign = -1 is what (32) demands under (13); +1 is printed.
        sign = -1.0 if cp.update_signs == 'derived' else 1.0
        ges = eta * s
        lim = cp.estimate_limit
        b1_new = xp.clip(b1 + dt * sign * cp.c1 * ges * f_lin * inv_b1, -lim, lim)
        b2_new = xp.clip(b2 + dt * sign * cp.c2 * ges * x, -lim, lim)
        b3_new = xp.clip(b3 + dt * sign * cp.c3 * ges * v, -lim, lim)
        new = st._replace(b1=b1_new, b2=b2_new, b3=b3_new, w=w_new, eps=eps_new, xi=xi_new)
    return new, ControlOutput(force, u_c, u_a, u_ann, u_au, excess, eta, s, u_min, u_max)


class SwitchingController:
    """Stateful controller (what the switching_controller node holds).

    Parameters can be swapped between steps with :meth:`set_params`; the memory
    (estimates, weights, xi) carries over, so a strategy change does not jump the
    adaptive state.

    Divergence guard: if a step yields a non-finite force or memory, or an estimate
    reaches ``estimate_limit``, the memory is reset to its initial values, that sample
    is served by the passive law (``passive_current``), and :attr:`resets` counts it.
    A non-finite input is refused the same way without touching the memory
    (:attr:`rejected_inputs`).
    """

    def __init__(self, params: ControllerParams, nominal: PlantParams, dt: float):
        self.params = params
        self.nominal = nominal
        self.dt = dt
        self.state = controller_init(params)
        self.last: ControlOutput | None = None
        self.resets = 0
        self.rejected_inputs = 0

    def set_params(self, params: ControllerParams) -> None:
        """Swap in new (already validated) parameters; resize W^ if rbf_count changed."""
        if params.rbf_count != self.params.rbf_count:
            self.state = self.state._replace(w=rbf_zero_weights(params.rbf_count))
        self.params = params

    def reset(self) -> None:
        """Return to the initial estimates (e.g. after a detected divergence)."""
        self.state = controller_init(self.params)

    def healthy(self, state: ControllerState) -> bool:
        """Memory finite and every estimate strictly inside +-estimate_limit."""
        values = (*state[:3], *state[4:], *state.w)
        # builtins mapped in C, not a generator: a quarter fewer instructions every
        # sample in the node; with every value finite, max |v| < lim is each |v| < lim
        return all(map(math.isfinite, values)) and max(map(abs, values)) < (
            self.params.estimate_limit)

    def _fallback(self, meas: tuple) -> ControlOutput:
        passive = replace(self.params, strategy='passive')
        return control_step(meas, 0.0, self.state, passive, self.nominal, self.dt)[1]

    def step(self, xs: float, vs: float, xu: float, vu: float, phi_hat: float) -> ControlOutput:
        """Compute the force command [N] for one sample; see :func:`control_step`."""
        meas = (xs, vs, xu, vu)
        if not all(math.isfinite(v) for v in (*meas, phi_hat)):
            self.rejected_inputs += 1
            self.last = self._fallback(tuple(v if math.isfinite(v) else 0.0 for v in meas))
            return self.last
        state, out = control_step(meas, phi_hat, self.state, self.params, self.nominal,
                                  self.dt)
        if math.isfinite(out.force) and self.healthy(state):
            self.state, self.last = state, out
        else:
            self.resets += 1
            self.reset()
            self.last = self._fallback(meas)
        return self.last
