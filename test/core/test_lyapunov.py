"""The re-derived update laws make the Lyapunov function (32) non-increasing.

Ideal plant: the quarter car (8a)-(8b) with an ideal force actuator (the commanded force
is applied exactly, no saturation), the controller's nominal model equal to the plant,
and the paper's hysteresis. Along a closed-loop trajectory with eta = 1 (the adaptive
law), V = S²/2 + sum b~_i²/(2 c_i) + b1 Phi~²/(2 c6) + b1 xi²/2 must not increase
(to within the discretisation of a 10 kHz sampled controller), for the derived signs;
the printed signs of (31a)-(31c) make it grow.
"""
import numpy as np

from mre_control.core.absorber import hysteretic_stiffness
from mre_control.core.controller import ControllerParams, control_step, controller_init
from mre_control.core.observer import ObserverParams, observer_init, observer_step
from mre_control.core.params import TABLE1_MM
from mre_sim.quarter_car import PlantState, rk4_step
from mre_sim.roads import Sine

DT = 1e-4


def lyapunov_trace(update_signs: str, duration: float = 1.0) -> np.ndarray:
    p = TABLE1_MM
    b1, b2, b3 = p.b_true
    cp = ControllerParams(strategy='adaptive', update_signs=update_signs, aux_mode='off',
                          k_sliding=5.0, b1_hat0=0.6 * b1, b2_hat0=b2 - 20.0,
                          b3_hat0=b3 + 2.0)
    op = ObserverParams(lam=cp.lam, c6=1.0)
    road = Sine(amplitude=0.002, frequency=3.0)
    state = PlantState(0.003, 0.0, 0.0, 0.0, 0.0)
    ctrl = controller_init(cp)
    obs = observer_init(op, state.xs - state.xu, state.vs - state.vu,
                        state.vs + cp.lam * state.xs)
    phi_hat = 0.0
    values = []
    for k in range(int(duration / DT)):
        xs, vs, xu, vu, z = state
        s = vs + cp.lam * xs
        if k:
            obs, phi_hat = observer_step(obs, xs - xu, vs - vu, s, 0.0, DT, op, p)
        phi = hysteretic_stiffness(0.0, p) * z
        values.append(0.5 * s * s + (ctrl.b1 - b1) ** 2 / (2 * cp.c1)
                      + (ctrl.b2 - b2) ** 2 / (2 * cp.c2) + (ctrl.b3 - b3) ** 2 / (2 * cp.c3)
                      + b1 * (phi_hat - phi) ** 2 / (2 * op.c6) + 0.5 * b1 * ctrl.xi ** 2)
        ctrl, out = control_step((xs, vs, xu, vu), phi_hat, ctrl, cp, p, DT)
        t = k * DT
        nodes = road.displacement(np.array([t, t + DT / 2, t + DT]))
        state = rk4_step(state, nodes, 0.0, DT, p, f_active=out.u_c)
    return np.array(values)


def test_derived_update_laws_do_not_increase_v():
    v = lyapunov_trace('derived')
    steps = np.diff(v)
    drop = v[0] - v[-1]
    assert drop > 0.0
    # The controller is sampled (zero-order hold at 10 kHz): the small rises it causes
    # must stay a few per cent of the decrease the continuous-time law guarantees.
    assert steps[steps > 0].sum() <= 0.05 * drop


def test_printed_update_laws_increase_v():
    v = lyapunov_trace('printed', duration=0.5)
    finite = v[: np.argmin(np.isfinite(v))] if not np.all(np.isfinite(v)) else v
    # V grows well beyond its start (and the loop may even diverge afterwards).
    assert finite.max() > v[0] + 0.5


def test_derived_trace_is_finite_and_estimates_bounded():
    assert np.all(np.isfinite(lyapunov_trace('derived', duration=0.2)))
