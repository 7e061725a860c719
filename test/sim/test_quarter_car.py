"""Tests of the quarter-car truth model (mre_sim.quarter_car), equations (8a)-(8b) and (2).

Every expected value here is derived independently of the code under test:

* (a) an energy balance derived by hand from (8a)-(8b) (see ``test_energy_balance``);
* (b) the observed convergence order of RK4 on a smooth (linear-hysteresis) plant;
* (c) the exact solution of the linear 4x4 system by an eigendecomposition;
* (d) the algebraic identity alpha(I) k0(I) x + c0(I) v = alpha_a k0a x + c0a v + F_a (5a).
"""
from __future__ import annotations

import numpy as np
import pytest

from mre_control.core.absorber import active_force
from mre_control.core.params import PlantParams
from mre_sim.quarter_car import (
    REST,
    PlantState,
    QuarterCar,
    derivatives,
    rk4_step,
    sprung_acceleration,
)
from mre_sim.roads import Bump, Sine

P = PlantParams()
# beta = gamma = 0 at every current: z' = A(I) v, so z = A x + const (a smooth, linear plant).
P_LINEAR = PlantParams(beta_a=0.0, beta_b=0.0, gamma_a=0.0, gamma_b=0.0)


def _coeffs(p: PlantParams, current: float):
    """(k0, c0, alpha, A) at ``current`` [A], written out from (3a)-(3f), not via the code."""
    return (p.k0a + p.k0b * current, p.c0a + p.c0b * current,
            p.alpha_a + p.alpha_b * current, p.A_a + p.A_b * current)


def _integrate(p, road, current, dt, duration, state0=REST):
    """RK4 over ``duration`` [s] at step ``dt`` [s]; return times and the (n+1, 5) states."""
    n = int(round(duration / dt))
    nodes = road.displacement(np.arange(2 * n + 1) * (dt / 2.0)).tolist()
    out = np.empty((n + 1, 5))
    state = PlantState(*state0)
    out[0] = state
    for k in range(n):
        state = rk4_step(state, nodes[2 * k:2 * k + 3], current, dt, p)
        out[k + 1] = state
    return np.arange(n + 1) * dt, out


def _cumtrapz(y, dt):
    return np.concatenate(([0.0], np.cumsum(0.5 * (y[1:] + y[:-1]) * dt)))


# --------------------------------------------------------------------------- (a) energy


@pytest.mark.parametrize('current', [0.0, 2.0])
@pytest.mark.parametrize('road', [Bump(height=0.005, start=0.05), Sine(amplitude=0.002,
                                                                         frequency=5.0)],
                         ids=['bump', 'sine'])
def test_energy_balance(road, current):
    """Road work = stored energy + viscous loss + hysteretic work, at every instant.

    Derivation from (8a)-(8b) with F = alpha k0 x + c0 v + (1-alpha) k0 z, x = xs-xu,
    v = vs-vu, constant current:

        ms vs' = -(cs v + ks x + F),   mu vu' = cs v + ks x + F - kt (xu - zr).

    With E = ms vs²/2 + mu vu²/2 + ks x²/2 + kt (xu-zr)²/2 + alpha k0 x²/2:

        dE/dt = -(cs v + ks x + F) v - kt (xu-zr) vu + ks x v + kt (xu-zr)(vu - zr')
                + alpha k0 x v
              = -(cs + c0) v² - (1-alpha) k0 z v - kt (xu - zr) zr'.

    Hence W(t) = int -kt (xu-zr) zr' = dE + int (cs+c0) v² + int (1-alpha) k0 z v.
    Tolerance: |residual(t)| <= 1e-3 * W(T) for every t (observed ~3e-6 at dt = 1e-4 s
    with the trapezoid rule).
    """
    dt, duration = 1e-4, 1.0
    t, s = _integrate(P, road, current, dt, duration)
    xs, vs, xu, vu, z = s.T
    k0, c0, alpha, _ = _coeffs(P, current)
    zr, dzr = road.displacement(t), road.velocity(t)
    x, v = xs - xu, vs - vu
    energy = (0.5 * P.ms * vs**2 + 0.5 * P.mu * vu**2 + 0.5 * P.ks * x**2
              + 0.5 * P.kt * (xu - zr)**2 + 0.5 * alpha * k0 * x**2)
    road_work = _cumtrapz(-P.kt * (xu - zr) * dzr, dt)
    viscous = _cumtrapz((P.cs + c0) * v**2, dt)
    hysteretic = _cumtrapz((1.0 - alpha) * k0 * z * v, dt)
    total = road_work[-1]
    assert total > 1e-3  # the road does real work [J]; the check is not vacuous
    residual = road_work - (energy - energy[0] + viscous + hysteretic)
    np.testing.assert_allclose(residual, 0.0, atol=1e-3 * total)
    # every term of the balance matters at this tolerance
    for term in (energy[-1] - energy[0], viscous[-1], hysteretic[-1]):
        assert abs(term) > 1e-2 * total


@pytest.mark.parametrize('current', [0.0, 2.0])
def test_hysteretic_work_is_dissipative(current):
    """The Bouc-Wen loop dissipates: int z v dt >= z_end² / (2 A) > 0.

    From (2), d/dt [int z v - z²/(2A)] = z v - z z'/A = (beta |v| z² + gamma v z |z|)/A
    >= (beta - |gamma|) |v| z² / A >= 0 (PlantParams requires beta >= |gamma|). With
    z(0) = 0, the hysteretic work therefore exceeds the energy z can hold, and strictly
    so when beta > |gamma| and the absorber moves.
    """
    road = Bump(height=0.005, start=0.05)
    dt = 1e-4
    t, s = _integrate(P, road, current, dt, 1.0)
    xs, vs, xu, vu, z = s.T
    k0, _, alpha, a = _coeffs(P, current)
    work = _cumtrapz((1.0 - alpha) * k0 * z * (vs - vu), dt)
    held = (1.0 - alpha) * k0 * z**2 / (2.0 * a)
    dissipated = work - held
    assert work[-1] > 0.0
    assert dissipated[-1] > 5.0 * held[-1]   # observed ratio ~17 at 0 A, ~12 at 2 A
    # non-decreasing up to the quadrature error (1e-9 J, the integrand is ~1e-2 W)
    assert np.all(np.diff(dissipated) > -1e-9)


# --------------------------------------------------------------------------- (b) RK4


@pytest.mark.parametrize('current', [0.0, 1.0, 4.0])
def test_rk4_fourth_order(current):
    """Smooth plant, sine road: the observed order between dt, dt/2, dt/4 is 4 +- 0.4.

    Errors against a reference at dt/64 on the coarse grid, each component scaled by its
    peak so m and m/s are comparable.
    """
    road = Sine(amplitude=0.005, frequency=3.0)
    dt, duration = 2e-3, 0.4
    _, ref = _integrate(P_LINEAR, road, current, dt / 64, duration)
    ref_coarse = ref[::64]
    scale = np.max(np.abs(ref_coarse), axis=0)
    errors = []
    for j in range(3):
        _, sol = _integrate(P_LINEAR, road, current, dt / 2**j, duration)
        errors.append(np.max(np.abs(sol[::2**j] - ref_coarse) / scale))
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert errors[-1] > 1e-12  # above round-off, so the order is meaningful
    assert np.all((orders >= 3.6) & (orders <= 4.4)), (errors, orders)


@pytest.mark.parametrize('n', [2, 5])
def test_substeps_equal_repeated_single_steps(n):
    """One call with 2n+1 road nodes == n calls with 3 nodes and dt/n (hysteretic plant)."""
    rng = np.random.default_rng(3)
    state = PlantState(*rng.normal(0.0, [1e-3, 0.1, 1e-3, 0.1, 3e-4]))
    dt = 1e-3
    road = Sine(amplitude=0.004, frequency=7.0)
    nodes = road.displacement(0.2 + np.arange(2 * n + 1) * dt / (2 * n))
    once = rk4_step(state, nodes, 1.3, dt, P)
    single = state
    for j in range(n):
        single = rk4_step(single, nodes[2 * j:2 * j + 3], 1.3, dt / n, P)
    np.testing.assert_allclose(once, single, rtol=1e-13, atol=1e-18)
    # and substeps do change the answer versus one coarse step (the nodes are used)
    coarse = rk4_step(state, nodes[[0, n, 2 * n]], 1.3, dt, P)
    assert np.max(np.abs(np.array(coarse) - np.array(once))) > 1e-12


def test_quarter_car_wrapper_matches_rk4_step():
    car = QuarterCar(P, substeps=2)
    nodes = [0.0, 1e-4, 3e-4, 5e-4, 6e-4]
    expected = rk4_step(REST, nodes, 2.0, 1e-3, P)
    np.testing.assert_allclose(car.step(nodes, 2.0, 1e-3), expected, rtol=0, atol=0)
    np.testing.assert_allclose(car.acceleration(6e-4, 2.0),
                               sprung_acceleration(expected, 6e-4, 2.0, P), rtol=0, atol=0)
    with pytest.raises(ValueError):
        QuarterCar(P, substeps=0)


# --------------------------------------------------------------------------- (c) exact


def _linear_system(p: PlantParams, current: float):
    """(M, force per unit z offset) of the plant with z = A x + c, state (xs, vs, xu, vu)."""
    k0, c0, alpha, a = _coeffs(p, current)
    ke = p.ks + alpha * k0 + (1.0 - alpha) * k0 * a   # spring + MRE + linear hysteresis
    ce = p.cs + c0
    m = np.array([
        [0.0, 1.0, 0.0, 0.0],
        [-ke / p.ms, -ce / p.ms, ke / p.ms, ce / p.ms],
        [0.0, 0.0, 0.0, 1.0],
        [ke / p.mu, ce / p.mu, -(ke + p.kt) / p.mu, -ce / p.mu],
    ])
    kz = (1.0 - alpha) * k0
    return m, np.array([0.0, -kz / p.ms, 0.0, kz / p.mu])


@pytest.mark.parametrize('current', [0.0, 1.5, 4.0])
@pytest.mark.parametrize('z_start', ['consistent', 'zero'])
def test_linear_plant_matches_matrix_exponential(current, z_start):
    """Zero road, initial deflection: RK4 vs y(t) = y_eq + V e^(Lt) V^-1 (y0 - y_eq).

    With beta = gamma = 0, z = A x + c with c = z0 - A x0, so the 5-state plant is the 4x4
    system y' = M y + b c. Tolerance: each component within 1e-8 of its peak (RK4 at
    5e-5 s; observed <= 1e-9).
    """
    _, _, _, a = _coeffs(P_LINEAR, current)
    y0 = np.array([2e-3, 0.0, -1e-3, 0.0])
    x0 = y0[0] - y0[2]
    z0 = a * x0 if z_start == 'consistent' else 0.0
    offset = z0 - a * x0
    m, b = _linear_system(P_LINEAR, current)
    y_eq = -np.linalg.solve(m, b * offset)
    lam, vec = np.linalg.eig(m)
    coef = np.linalg.solve(vec, (y0 - y_eq).astype(complex))
    dt, duration = 5e-5, 0.3
    t, sol = _integrate(P_LINEAR, Sine(amplitude=0.0), current, dt,
                        duration, PlantState(y0[0], y0[1], y0[2], y0[3], z0))
    exact = y_eq[:, None] + np.real(vec @ (coef[:, None] * np.exp(np.outer(lam, t))))
    peak = np.max(np.abs(exact), axis=1)
    for i in range(4):
        np.testing.assert_allclose(sol[:, i], exact[i], rtol=0, atol=1e-8 * peak[i])
    # the hysteretic state stays on z = A x + c
    np.testing.assert_allclose(sol[:, 4], a * (sol[:, 0] - sol[:, 2]) + offset,
                               rtol=0, atol=1e-12 * max(abs(z0), a * abs(x0)))


# --------------------------------------------------------------------------- (d) f_active


def test_ideal_actuator_path_equals_current_path():
    """f_active = F_a(I, x, v) (5a) reproduces the current path: alpha(I) k0(I) x + c0(I) v
    = alpha_a k0a x + c0a v + F_a. A 1 N offset moves only vs' (-1/ms) and vu' (+1/mu)."""
    rng = np.random.default_rng(7)
    n = 200
    state = tuple(rng.normal(0.0, [2e-3, 0.2, 2e-3, 0.2, 5e-4], size=(n, 5)).T)
    zr = rng.normal(0.0, 3e-3, n)
    current = rng.uniform(0.0, 4.0, n)
    x, v = state[0] - state[2], state[1] - state[3]
    plain = np.array(derivatives(state, zr, current, P))
    fa = active_force(current, x, v, P)
    ideal = np.array(derivatives(state, zr, current, P, f_active=fa))
    scale = np.max(np.abs(plain), axis=1)
    for i in range(5):
        np.testing.assert_allclose(ideal[i], plain[i], rtol=1e-12, atol=1e-12 * scale[i])
    shifted = np.array(derivatives(state, zr, current, P, f_active=fa + 1.0))
    np.testing.assert_allclose(shifted - plain,
                               np.array([0.0, -1.0 / P.ms, 0.0, 1.0 / P.mu, 0.0])[:, None]
                               * np.ones(n), rtol=0, atol=1e-9)
    # sprung_acceleration goes the same way
    np.testing.assert_allclose(sprung_acceleration(state, zr, current, P, f_active=fa),
                               plain[1], rtol=1e-12, atol=1e-12 * scale[1])


def test_derivatives_at_rest_and_static_tyre_load():
    """At rest on a flat road nothing moves; a raised road pushes only the unsprung mass
    by kt*zr/mu, and z' = A(I) v with z = 0 (independent of beta, gamma)."""
    np.testing.assert_allclose(derivatives(REST, 0.0, 2.0, P), 0.0, atol=0)
    d = derivatives(REST, 1e-3, 2.0, P)
    np.testing.assert_allclose(d, [0.0, 0.0, 0.0, P.kt * 1e-3 / P.mu, 0.0], rtol=1e-15)
    d = derivatives(PlantState(0.0, 0.1, 0.0, 0.0, 0.0), 0.0, 2.0, P)
    np.testing.assert_allclose(d[4], (P.A_a + 2.0 * P.A_b) * 0.1, rtol=1e-15)


@pytest.mark.parametrize('current', [0.0, 2.0, 4.0])
def test_bouc_wen_rate_by_quadrant(current):
    """z' of (2), n = 1, written per sign quadrant of (v, z):
    v>0,z>0: v (A - (b+g) z);  v>0,z<0: v (A - (b-g) z);
    v<0,z>0: v (A + (b-g) z);  v<0,z<0: v (A + (b+g) z)."""
    rng = np.random.default_rng(5)
    a = P.A_a + P.A_b * current
    b = P.beta_a + P.beta_b * current
    g = P.gamma_a + P.gamma_b * current
    for sv in (1.0, -1.0):
        for sz in (1.0, -1.0):
            v = sv * rng.uniform(0.01, 0.5, 50)
            z = sz * rng.uniform(1e-5, 8e-4, 50)
            state = (np.zeros(50), v, np.zeros(50), np.zeros(50), z)
            if sv > 0:
                expected = v * (a - (b + g) * z) if sz > 0 else v * (a - (b - g) * z)
            else:
                expected = v * (a + (b - g) * z) if sz > 0 else v * (a + (b + g) * z)
            np.testing.assert_allclose(derivatives(state, 0.0, current, P)[4], expected,
                                       rtol=1e-12, atol=1e-15)


def test_bouc_wen_loading_curve():
    """Monotone loading from z = 0 at constant v > 0: dz/dx = A - (b+g) z, so
    z(x) = A/(b+g) (1 - exp(-(b+g) x)), which saturates at PlantParams.z_bound.
    z is integrated with RK4 (own loop) along x = v0 t from the plant's z' alone."""
    current, v0, dt = 1.0, 0.05, 1e-5
    a = P.A_a + P.A_b * current
    bg = (P.beta_a + P.beta_b * current) + (P.gamma_a + P.gamma_b * current)

    def rate(t, z):
        return derivatives((v0 * t, v0, 0.0, 0.0, z), 0.0, current, P)[4]

    z, t, out = 0.0, 0.0, [0.0]
    for _ in range(4000):   # x up to 2 mm, ~6 decay lengths
        k1 = rate(t, z)
        k2 = rate(t + dt / 2, z + dt / 2 * k1)
        k3 = rate(t + dt / 2, z + dt / 2 * k2)
        k4 = rate(t + dt, z + dt * k3)
        z += dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        t += dt
        out.append(z)
    x = v0 * np.arange(len(out)) * dt
    np.testing.assert_allclose(out, a / bg * (1 - np.exp(-bg * x)), rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(P.z_bound(current), a / bg, rtol=1e-15)
    assert out[-1] == pytest.approx(a / bg, rel=5e-3)
