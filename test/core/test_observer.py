"""Hysteresis observer (21), (31f): tracking, convergence, and the z-form departure."""
import numpy as np
import pytest

from mre_control.core.absorber import hysteretic_stiffness
from mre_control.core.observer import (
    HysteresisObserver,
    ObserverParams,
    observer_init,
    observer_step,
)
from mre_control.core.params import TABLE1_MM
from mre_sim.quarter_car import PlantState, rk4_step
from mre_sim.roads import Sine

DT = 1e-3


def plant_run(currents, road=Sine(amplitude=0.005, frequency=3.0), dt=DT):
    """Integrate the truth plant under a given current sequence; return per-sample
    deflection, S, z and the true Phi (with the current of the period before)."""
    p = TABLE1_MM
    state = PlantState(0.0, 0.0, 0.0, 0.0, 0.0)
    xs_, x_, z_ = [], [], []
    for k, current in enumerate(currents):
        xs_.append((state.xs, state.vs, state.vs - state.vu))
        x_.append(state.xs - state.xu)
        z_.append(state.z)
        t = k * dt
        state = rk4_step(state, road.displacement(np.array([t, t + dt / 2, t + dt])),
                         current, dt, p)
    return np.array(xs_), np.array(x_), np.array(z_)


def observe(op, x, v, s, currents):
    st = observer_init(op, x[0], v[0], s[0])
    out = [hysteretic_stiffness(0.0, TABLE1_MM) * op.state0 if op.form == 'z' else op.state0]
    for k in range(1, len(x)):
        st, phi_hat = observer_step(st, x[k], v[k], s[k], currents[k - 1], DT, op, TABLE1_MM)
        out.append(phi_hat)
    return np.array(out)


@pytest.fixture(scope='module')
def switching_current_run():
    currents = np.random.default_rng(3).uniform(0.0, 4.0, 1500)
    xs, x, z = plant_run(currents)
    s = xs[:, 1] + 2.0 * xs[:, 0]
    phi = np.concatenate([[0.0], hysteretic_stiffness(currents[:-1], TABLE1_MM) * z[1:]])
    return currents, x, xs[:, 2], s, phi


def test_z_form_tracks_phi_when_the_current_jumps_every_sample(switching_current_run):
    currents, x, v, s, phi = switching_current_run
    est = observe(ObserverParams(c6=0.0, form='z'), x, v, s, currents)
    err = np.abs(est - phi).max()
    assert err <= 5e-3 * np.abs(phi).max()


def test_printed_phi_form_drifts_when_the_current_jumps(switching_current_run):
    currents, x, v, s, phi = switching_current_run
    err_z = np.abs(observe(ObserverParams(c6=0.0, form='z'), x, v, s, currents) - phi).max()
    err_phi = np.abs(observe(ObserverParams(c6=0.0, form='phi'), x, v, s, currents) - phi).max()
    assert err_phi > 10.0 * err_z


def test_estimate_converges_from_a_wrong_start():
    currents = np.full(1000, 2.0)
    xs, x, z = plant_run(currents)
    s = xs[:, 1] + 2.0 * xs[:, 0]
    phi = np.concatenate([[0.0], hysteretic_stiffness(2.0, TABLE1_MM) * z[1:]])
    z0 = TABLE1_MM.z_bound(2.0)
    est = observe(ObserverParams(c6=0.0, state0=z0), x, xs[:, 2], s, currents)
    err = np.abs(est - phi)
    assert err[0] > 0.5 * hysteretic_stiffness(2.0, TABLE1_MM) * z0
    # Contraction at rate (beta - |gamma|)|v|: after half a period of motion the initial
    # error has gone below 2 % of the largest hysteretic force.
    assert err[400:].max() < 0.02 * np.abs(phi).max()


@pytest.mark.parametrize('form', ['z', 'phi'])
def test_static_correction_is_minus_c6_s(form):
    op = ObserverParams(c6=3.0, form=form, correction='static')
    st = observer_init(op, 0.001, 0.0, 0.05)
    st, phi_hat = observer_step(st, 0.001, 0.0, 0.05, 1.0, DT, op, TABLE1_MM)
    # No motion: only theta = -c6 S acts, so Phi^ moves by -c6 S dt exactly.
    assert phi_hat == pytest.approx(-3.0 * 0.05 * DT, rel=1e-12)


def test_integral_correction_accumulates():
    op = ObserverParams(c6=3.0, correction='integral')
    st = observer_init(op, 0.0, 0.0, 0.05)
    phis = []
    for _ in range(3):
        st, phi_hat = observer_step(st, 0.0, 0.0, 0.05, 0.0, DT, op, TABLE1_MM)
        phis.append(phi_hat)
    # theta_k = -c6 S k dt (explicit), Phi^ increments by theta_k dt each step.
    expected = np.cumsum([-3.0 * 0.05 * DT * k * DT for k in range(3)])
    np.testing.assert_allclose(phis, expected, rtol=1e-12, atol=1e-18)


def test_stateful_observer_matches_the_pure_function(switching_current_run):
    currents, x, v, s, _ = switching_current_run
    op = ObserverParams(c6=1.0)
    obs = HysteresisObserver(op, TABLE1_MM, DT)
    obs.reset(x[0], v[0], s[0])
    out = [obs.update(x[k], v[k], s[k], currents[k - 1]) for k in range(1, 200)]
    np.testing.assert_array_equal(out, observe(op, x[:200], v[:200], s[:200], currents)[1:])


@pytest.mark.parametrize('bad', [{'form': 'psi'}, {'correction': 'both'}, {'lam': 0.0},
                                 {'c6': -1.0}, {'c6': float('nan')}])
def test_invalid_observer_params_are_refused(bad):
    from mre_control.core.errors import ParameterError
    with pytest.raises(ParameterError, match=next(iter(bad))):
        ObserverParams(**bad)


def test_observer_refuses_non_finite_input_and_resets_on_divergence():
    obs = HysteresisObserver(ObserverParams(), TABLE1_MM, DT)
    obs.update(1e-4, 0.01, 0.01, 1.0)
    held, state = obs.phi_hat, obs.state
    assert obs.update(float('nan'), 0.0, 0.0, 1.0) == held
    assert obs.rejected_inputs == 1 and obs.state is state
    obs.state = obs.state._replace(estimate=1e6)        # a corrupted estimate
    obs.update(2e-4, 0.01, 0.01, 1.0)
    assert obs.resets == 1 and obs.phi_hat == 0.0


def test_the_divergence_limit_follows_a_new_nominal_model():
    """A live change of the nominal model (a node's parameter set) moves the limit the
    divergence guard resets at; it was computed once, at construction."""
    from dataclasses import replace

    from mre_control.core.observer import HysteresisObserver, ObserverParams
    from mre_control.core.params import PlantParams
    obs = HysteresisObserver(ObserverParams(), PlantParams(), 1e-3)
    before = obs.phi_limit
    obs.nominal = replace(PlantParams(), k0a=PlantParams().k0a * 4.0)
    assert obs.phi_limit > 3.0 * before
