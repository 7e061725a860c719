"""The composite adaptation (core/composite.py) and the scale-aware switching weight.

Oracles: the closed-form weighted least-squares solution for the RLS recursion, the
metric of P^-1 for the projection, and the true b of the plant for convergence.
"""
from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from mre_control.core.backend import ARRAY, SCALAR
from mre_control.core.composite import (
    Covariance,
    composite_update,
    composite_update_scalar,
    initial_covariance,
    project,
    project_coordinate,
    rls_step,
    tracking_step,
)
from mre_control.core.controller import ControllerParams, check_nominal
from mre_control.core.errors import ParameterError
from mre_control.core.params import TABLE1_MM
from mre_control.core.switching import normalized_switching_weight, trust_distance
from mre_sim.simulation import config_from_settings, simulate

COMPOSITE = ['adaptation=composite', 'switching=normalized']


def _matrix(p: Covariance) -> np.ndarray:
    return np.array([[p.p11, p.p12, p.p13], [p.p12, p.p22, p.p23], [p.p13, p.p23, p.p33]])


def _covariance(m: np.ndarray) -> Covariance:
    return Covariance(m[0, 0], m[0, 1], m[0, 2], m[1, 1], m[1, 2], m[2, 2])


@pytest.mark.parametrize('forget', [1.0, 0.99])
def test_rls_equals_the_weighted_least_squares_solution(forget):
    """After N steps, theta minimises sum forget^(N-k) (y_k + psi_k theta)² plus the prior
    forget^N (theta - theta0)^T P0^-1 (theta - theta0): the closed form, solved by numpy."""
    rng = np.random.default_rng(4)
    truth = np.array([1.0, 0.8, 1.3])
    theta0 = np.array([0.02, 1e-6, 4e-4])
    p0 = 2.0
    theta, p = tuple(theta0), initial_covariance(p0)
    info = np.eye(3) / p0
    rhs = info @ theta0
    for _ in range(200):
        psi = rng.normal(size=3) * np.array([2.0, 2.5, 1.2])
        y = -psi @ truth + 0.05 * rng.normal()
        theta, p, _ = rls_step(theta, p, tuple(psi), y, forget, 1e12, 0.0)
        info = forget * info + np.outer(psi, psi)
        rhs = forget * rhs - psi * y
    np.testing.assert_allclose(theta, np.linalg.solve(info, rhs), rtol=1e-9)
    np.testing.assert_allclose(_matrix(p), np.linalg.inv(info), rtol=1e-8, atol=1e-14)
    np.testing.assert_allclose(theta, truth, atol=0.05)


def test_rls_prediction_error_and_dead_zone():
    theta, p = (0.5, 0.5, 0.5), initial_covariance(1.0)
    psi, y = (1.0, 2.0, -1.0), 3.0
    _, _, e = rls_step(theta, p, psi, y, 0.9, 100.0, 0.0)
    assert e == pytest.approx(y + 0.5 * (1.0 + 2.0 - 1.0))
    same, p_same, _ = rls_step(theta, p, psi, y, 0.9, 100.0, dead_zone=abs(e))
    assert same == theta and p_same == p          # inside the dead zone: no update at all


def test_forgetting_stops_at_the_trace_bound():
    """Without excitation, forgetting inflates P by 1/forget per step until trace P
    reaches p_max, and no further (no covariance windup)."""
    theta, p = (1.0, 1.0, 1.0), initial_covariance(1.0)
    for _ in range(100):
        theta, p, _ = rls_step(theta, p, (0.0, 0.0, 0.0), 0.1, 0.9, 10.0, 0.0)
    trace = p.p11 + p.p22 + p.p33
    assert 10.0 <= trace < 10.0 / 0.9
    assert theta == (1.0, 1.0, 1.0)


def test_tracking_step_is_minus_gain_p_psi_s():
    p = _covariance(np.array([[2.0, 0.5, 0.1], [0.5, 1.0, 0.2], [0.1, 0.2, 3.0]]))
    psi = np.array([1.0, -2.0, 0.5])
    out = tracking_step((0.0, 0.0, 0.0), p, tuple(psi), 0.3, 0.01)
    np.testing.assert_allclose(out, -0.01 * 0.3 * _matrix(p) @ psi, rtol=1e-14)


def _random_spd(rng) -> np.ndarray:
    a = rng.normal(size=(3, 3))
    return a @ a.T + 0.1 * np.eye(3)


def test_projection_lands_on_the_bound_and_is_the_p_metric_projection():
    """The move P e_i (target - theta_i) / P_ii minimises (t - theta)^T P^-1 (t - theta)
    over the hyperplane t_i = target: compare with the Lagrange solution."""
    rng = np.random.default_rng(7)
    for _ in range(20):
        m = _random_spd(rng)
        theta = rng.normal(size=3)
        lo = theta[0] + 0.5        # theta_0 below its lower bound
        out = np.array(project_coordinate(tuple(theta), _covariance(m), 0, lo, lo + 1.0))
        assert out[0] == lo
        # Lagrange: t = theta + mu P e0 with t_0 = lo
        expected = theta + m[:, 0] * (lo - theta[0]) / m[0, 0]
        np.testing.assert_allclose(out, expected, rtol=1e-12)
        inside = project_coordinate(tuple(theta), _covariance(m), 0, theta[0] - 1.0,
                                    theta[0] + 1.0)
        assert inside == tuple(theta)


def test_projection_never_moves_away_from_a_point_inside_the_bounds():
    """The property the Lyapunov argument needs: for any b* inside the bounds,
    the P^-1-distance to b* does not grow (docs/derivation.md)."""
    rng = np.random.default_rng(11)
    bounds = ((0.1, 2.0), (0.0, 10.0), (0.0, 10.0))
    for _ in range(200):
        m = _random_spd(rng)
        inv = np.linalg.inv(m)
        theta = rng.normal(size=3) * 5.0
        star = np.array([rng.uniform(*b) for b in bounds])
        out = np.array(project(tuple(theta), _covariance(m), bounds))
        before = (theta - star) @ inv @ (theta - star)
        after = (out - star) @ inv @ (out - star)
        assert after <= before * (1.0 + 1e-12)
        assert bounds[0][0] <= out[0] <= bounds[0][1]     # b1's bound is exact


def _bits(values) -> list[bytes]:
    return [struct.pack('<d', v) for v in values]


def _update_cases(rng):
    """Inputs that reach every branch: the dead zone on and off, the trace bound
    below and above trace P, estimates outside either bound of each coordinate, a
    diagonal of P below TINY, signed zeros, and non-finite measurements."""
    bounds = ((0.0049, 9.8), (0.0, 10.0), (0.0, 10.0))
    for case in range(400):
        m = _random_spd(rng) * 10.0 ** rng.uniform(-3, 2)
        if case % 7 == 0:
            m[1, 1] = m[2, 2] = 1e-13
        theta, psi, psi_now = (tuple(float(v) for v in rng.normal(size=3) * scale)
                               for scale in (8.0, 3.0, 3.0))
        y = float(rng.normal() * 5.0)
        if case % 11 == 0:
            theta = (-0.0, 0.0, -0.0)
        if case % 13 == 0:
            y = (math.nan, math.inf, -math.inf)[case % 3]
        p = Covariance(*(float(v) for v in _covariance(m)))   # Python floats, as the node's
        p_max = float(np.trace(m)) * (0.5 if case % 2 else 2.0)
        e = y + sum(a * t for a, t in zip(psi, theta))
        dead_zone = abs(e) * 1.5 if case % 5 == 0 else 0.0
        yield (theta, p, psi, y, psi_now, float(rng.normal()), 0.9995, p_max,
               0.0 if math.isnan(dead_zone) else dead_zone, 1.0, bounds)


def test_the_scalar_update_is_the_kernels_to_the_bit():
    """The node's written-out update (composite_update_scalar) and the kernels it
    stands for (rls_step, tracking_step, project on SCALAR) give the same bits."""
    rng = np.random.default_rng(17)
    for args in _update_cases(rng):
        theta, p = composite_update(*args, xp=SCALAR)
        theta_s, p_s = composite_update_scalar(*args)
        assert _bits(theta_s) == _bits(theta), args
        assert _bits(p_s) == _bits(p), args


def test_trust_distance_is_unit_free_and_two_sided():
    nominal = TABLE1_MM.b_true
    assert trust_distance(*nominal, nominal) == 1.0
    # a factor 4 off in either direction, on any of the three, gives 0.25
    for i in range(3):
        for factor in (4.0, 0.25):
            b = list(nominal)
            b[i] *= factor
            assert trust_distance(*b, nominal) == pytest.approx(0.25)
    # rescaling every unit (the plant written in other units) changes nothing
    scale = (1e-3, 1e4, 7.0)
    b = (0.3, 5000.0, 30.0)
    scaled = tuple(v * s for v, s in zip(b, scale))
    nominal_scaled = tuple(v * s for v, s in zip(nominal, scale))
    assert trust_distance(*scaled, nominal_scaled) == pytest.approx(trust_distance(*b, nominal))
    assert trust_distance(-0.4, *nominal[1:], nominal) == 0.0   # b1 > 0 is known


def test_normalized_weight_keeps_c1_c2_c4():
    nominal = TABLE1_MM.b_true
    b1 = np.logspace(-8, 0, 50) * nominal[0]
    eta = normalized_switching_weight(b1, nominal[1], nominal[2], nominal, 0.1, ARRAY)
    assert np.all((eta >= 0.0) & (eta <= 1.0))                   # C1
    assert eta[0] < 1e-10                                        # C2: eta -> 0 as b1^ -> 0
    ratio = eta / b1
    assert ratio[0] < 1e-6 * ratio[-10]                          # C4: eta / b1^ -> 0
    assert normalized_switching_weight(*nominal, nominal, 0.1) == 1.0   # C3 at the nominal b
    assert np.all(np.diff(eta) >= 0.0)
    scalar = [normalized_switching_weight(v, nominal[1], nominal[2], nominal, 0.1, SCALAR)
              for v in b1]
    np.testing.assert_allclose(eta, scalar, rtol=1e-14)


@pytest.mark.parametrize('settings, message', [
    (dict(adaptation='rls'), 'adaptation'),
    (dict(switching='fuzzy'), 'switching'),
    (dict(b1_min=1.0, b1_max=0.5), 'b1_max'),
    (dict(b1_min=0.0), 'b1_min'),
    (dict(p0=10.0, p_max=20.0), 'p_max'),
    (dict(forget_time=0.0), 'forget_time'),
    (dict(c_track=-1.0), 'c_track'),
    (dict(dead_zone=-0.1), 'dead_zone'),
    (dict(adaptation='composite', b1_hat0=0.001), 'b1_hat0'),
])
def test_bad_composite_parameters_are_refused(settings, message):
    with pytest.raises(ParameterError, match=message):
        ControllerParams(**settings)


def test_bounds_must_contain_the_nominal_b1():
    b1 = TABLE1_MM.b_true[0]
    check_nominal(ControllerParams(b1_min=0.9 * b1, b1_max=1.1 * b1, b1_hat0=b1), TABLE1_MM)
    with pytest.raises(ParameterError, match='b1_min'):
        check_nominal(ControllerParams(b1_min=1.1 * b1, b1_hat0=1.2 * b1), TABLE1_MM)
    with pytest.raises(ParameterError, match='b1_max'):
        check_nominal(ControllerParams(b1_max=0.9 * b1, b1_hat0=0.5 * b1), TABLE1_MM)
    with pytest.raises(ParameterError, match='nominal b1'):
        config_from_settings('bump', 'proposed', 0.1, settings=['b1_max=0.3', 'b1_hat0=0.1'])


@pytest.fixture(scope='module')
def random_runs():
    """10 s of the random road with the composite adaptation, proposed and adaptive."""
    out = {}
    for strategy in ('proposed', 'adaptive'):
        cfg = config_from_settings('random', strategy, 10.0, settings=COMPOSITE)
        out[strategy] = simulate(cfg, engine='python').columns
    return out


@pytest.mark.parametrize('strategy', ['proposed', 'adaptive'])
def test_estimates_converge_to_the_true_b_on_a_random_road(random_runs, strategy):
    cols = random_runs[strategy]
    truth = np.array(TABLE1_MM.b_true)
    final = np.array([cols['b1_hat'][-1], cols['b2_hat'][-1], cols['b3_hat'][-1]])
    np.testing.assert_allclose(final, truth, rtol=0.02)
    late = cols['t'] > 3.0
    for name, true in zip(('b1_hat', 'b2_hat', 'b3_hat'), truth):
        # settled: every late sample within 5 % of the truth
        assert np.max(np.abs(cols[name][late] / true - 1.0)) < 0.05, name


def test_proposed_hands_over_and_stays_clear_of_the_singularity(random_runs):
    cols = random_runs['proposed']
    t, eta = cols['t'], cols['eta']
    assert eta[t < 0.05].max() < 0.1          # the RBF law holds authority at the start
    assert eta[t > 3.0].mean() > 0.95         # the adaptive law after hand-over
    assert cols['b1_hat'].min() >= 0.01 - 1e-15   # never below its start, far from 0
    peak_uc = np.abs(cols['u_c']).max()
    assert peak_uc < 10.0 * np.abs(cols['u_max']).max()


def test_gradient_estimates_do_not_move_where_composite_ones_converge():
    """The contrast that motivates the design (paper-notes item 14): the printed laws'
    b2^ stays at its start on the same road."""
    cfg = config_from_settings('random', 'proposed', 3.0, settings=[
        'adaptation=gradient', 'switching=paper', 'k_sliding=10'])
    cols = simulate(cfg, engine='python').columns
    assert abs(cols['b2_hat'][-1] - 0.01) < 0.01
    assert cols['eta'][cols['t'] > 1.0].max() < 0.5
