"""Bouc–Wen MRE absorber (1)-(5) under the paper's test conditions (Figures 4-5).

The evolution (2) is integrated here with an own RK4 (not mre_sim.quarter_car) under
a prescribed sinusoidal deflection x(t) = X0 sin(2 pi f t), X0 = 0.4 and 0.8 mm,
f = 1 and 15 Hz, I = 0..4 A, all conditions at once as numpy arrays. Expected
properties are analytic: the bound |z| <= A/(beta+gamma) (from the sign of dz/dx on
each branch), a positive loop area (beta >= |gamma| makes the hysteresis
dissipative), rate independence of z for n = 1 (dz/dt = v g(z, sign v)), and the
linear range z ~ A x when (beta + |gamma|) X0 << 1.
"""
import math

import numpy as np
import pytest

from mre_control.core.absorber import (
    absorber_force,
    active_force,
    hysteretic_force,
    hysteretic_stiffness,
    passive_force,
    z_rate,
)
from mre_control.core.params import TABLE1_LITERAL_SI, TABLE1_MM

AMPLITUDES = (0.4e-3, 0.8e-3)     # [m]
FREQUENCIES = (1.0, 15.0)         # [Hz]
CURRENTS = (0.0, 1.0, 2.0, 3.0, 4.0)   # [A]
STEPS_PER_CYCLE = 4000
CYCLES = 3


def integrate_loops(p, steps_per_cycle=STEPS_PER_CYCLE, cycles=CYCLES, z0=0.0):
    """RK4 of dz/dt = z_rate(v(t), z, I) for every (X0, f, I) condition.

    Returns a dict of arrays shaped (conditions, samples) for the last cycle, plus the
    whole z history's absolute maximum per condition.
    """
    grid = np.array([(x0, f, i) for x0 in AMPLITUDES for f in FREQUENCIES for i in CURRENTS])
    x0, freq, current = grid.T
    omega = 2.0 * math.pi * freq
    dt = 1.0 / (freq * steps_per_cycle)
    n = steps_per_cycle * cycles

    def vel(t):
        return x0 * omega * np.cos(omega * t)

    z = np.full(grid.shape[0], z0, dtype=float)
    zs = np.empty((n + 1, grid.shape[0]))
    zs[0] = z
    for k in range(n):
        t = k * dt
        k1 = z_rate(vel(t), z, current, p)
        k2 = z_rate(vel(t + 0.5 * dt), z + 0.5 * dt * k1, current, p)
        k3 = z_rate(vel(t + 0.5 * dt), z + 0.5 * dt * k2, current, p)
        k4 = z_rate(vel(t + dt), z + dt * k3, current, p)
        z = z + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        zs[k + 1] = z
    t = np.arange(n + 1)[:, None] * dt
    x = x0 * np.sin(omega * t)
    v = x0 * omega * np.cos(omega * t)
    last = slice(n - steps_per_cycle, n + 1)
    return {
        'x0': x0, 'freq': freq, 'current': current,
        'x': x[last].T, 'v': v[last].T, 'z': zs[last].T,
        'z_abs_max': np.abs(zs).max(axis=0),
    }


@pytest.fixture(scope='module')
def loops_mm():
    return integrate_loops(TABLE1_MM)


@pytest.fixture(scope='module')
def loops_si():
    return integrate_loops(TABLE1_LITERAL_SI)


# ------------------------------------------------------------- the rate (2) by hand

@pytest.mark.parametrize('v, z, current, expected', [
    (1.0, 0.0, 0.0, 2.0),                                   # A_a v
    (1.0, 1e-4, 0.0, 2.0 - 3800.0 * 1e-4 + 1000.0 * 1e-4),  # A - beta z - gamma z
    (-1.0, 1e-4, 0.0, -2.0 - 3800.0 * 1e-4 - 1000.0 * 1e-4),
    (1.0, -1e-4, 0.0, 2.0 + 3800.0 * 1e-4 + 1000.0 * 1e-4),
    (0.5, 2e-4, 4.0, 0.5 * 2.8 - 5120.0 * 0.5 * 2e-4 - 200.0 * 0.5 * 2e-4),
    (0.0, 5e-4, 2.0, 0.0),
])
def test_z_rate_hand_values(v, z, current, expected):
    np.testing.assert_allclose(z_rate(v, z, current, TABLE1_MM), expected, rtol=1e-12)


def test_z_rate_is_zero_on_the_bound_while_loading():
    """dz/dt = v (A - (beta + gamma) z) for v, z > 0: zero at z = A / (beta + gamma)."""
    for current in CURRENTS:
        zb = TABLE1_MM.z_bound(current)
        np.testing.assert_allclose(z_rate(0.3, zb, current, TABLE1_MM), 0.0, atol=1e-12)
        np.testing.assert_allclose(z_rate(-0.3, -zb, current, TABLE1_MM), 0.0, atol=1e-12)


# ------------------------------------------------------------- (a) bounded z

def test_z_stays_within_its_ultimate_bound(loops_mm, loops_si):
    for loops, p in ((loops_mm, TABLE1_MM), (loops_si, TABLE1_LITERAL_SI)):
        bound = np.array([p.z_bound(i) for i in loops['current']])
        # z0 = 0, so the bound is A/(beta+gamma) itself; RK4 may overshoot by rounding
        assert np.all(loops['z_abs_max'] <= bound * (1.0 + 1e-9))


@pytest.mark.parametrize('z0_factor', [1.5, -2.0])
def test_z_starting_outside_the_bound_never_grows(z0_factor):
    """From |z0| > A/(beta+gamma) the state decays toward the bound: max(|z0|, bound)."""
    zb = max(TABLE1_MM.z_bound(i) for i in CURRENTS)
    z0 = z0_factor * zb
    loops = integrate_loops(TABLE1_MM, steps_per_cycle=1000, cycles=1, z0=z0)
    bound = np.maximum(abs(z0), [TABLE1_MM.z_bound(i) for i in loops['current']])
    assert np.all(loops['z_abs_max'] <= bound * (1.0 + 1e-9))


def test_integrator_converged(loops_mm):
    """A coarser step changes the loop by far less than the effects tested below."""
    coarse = integrate_loops(TABLE1_MM, steps_per_cycle=STEPS_PER_CYCLE // 4)
    np.testing.assert_allclose(coarse['z'], loops_mm['z'][:, ::4], rtol=0,
                               atol=1e-6 * TABLE1_MM.z_bound(0.0))


def test_z_is_rate_independent(loops_mm):
    """n = 1: dz/dt = v g(z, sign v), so z along the path of x does not depend on f."""
    for x0 in AMPLITUDES:
        for current in CURRENTS:
            sel = (loops_mm['x0'] == x0) & (loops_mm['current'] == current)
            z1, z15 = loops_mm['z'][sel & (loops_mm['freq'] == 1.0)][0], \
                loops_mm['z'][sel & (loops_mm['freq'] == 15.0)][0]
            np.testing.assert_allclose(z1, z15, rtol=0, atol=1e-9 * TABLE1_MM.z_bound(0))


# ------------------------------------------------------------- (b) dissipation

def loop_integral(force, x):
    """Closed-cycle integral of F dx by the trapezoid rule."""
    return np.sum(0.5 * (force[:, 1:] + force[:, :-1]) * np.diff(x, axis=1), axis=1)


@pytest.mark.parametrize('which', ['mm', 'si'])
def test_loop_dissipates_energy(which, loops_mm, loops_si):
    loops, p = (loops_mm, TABLE1_MM) if which == 'mm' else (loops_si, TABLE1_LITERAL_SI)
    cur = loops['current'][:, None]
    force = absorber_force(loops['x'], loops['v'], loops['z'], cur, p)
    energy = loop_integral(force, loops['x'])
    assert np.all(energy > 0.0)
    # split: the elastic part alpha k0 x integrates to 0, the viscous part to
    # pi c0 omega X0², and the hysteretic part (1-alpha) k0 ∮ z dx must be > 0 too
    c0 = p.c0a + p.c0b * loops['current']
    viscous = math.pi * c0 * 2.0 * math.pi * loops['freq'] * loops['x0'] ** 2
    hysteretic = loop_integral(hysteretic_force(loops['z'], cur, p), loops['x'])
    assert np.all(hysteretic > 0.0)
    np.testing.assert_allclose(energy, viscous + hysteretic, rtol=1e-5)


# ------------------------------------------------------------- (c) current raises force

def test_peak_force_rises_with_current(loops_mm):
    cur = loops_mm['current'][:, None]
    force = absorber_force(loops_mm['x'], loops_mm['v'], loops_mm['z'], cur, TABLE1_MM)
    peak = np.abs(force).max(axis=1)
    for x0 in AMPLITUDES:
        for f in FREQUENCIES:
            sel = (loops_mm['x0'] == x0) & (loops_mm['freq'] == f)
            order = np.argsort(loops_mm['current'][sel])
            assert np.all(np.diff(loops_mm['current'][sel][order]) > 0)
            assert np.all(np.diff(peak[sel][order]) > 0.0), (x0, f, peak[sel][order])


# ------------------------------------------------------------- (d) units check

def test_table1_mm_reading_saturates_z(loops_mm):
    """Read in N, mm, s, z reaches its bound A/(beta+gamma) ~ 0.5-0.7 mm at 0.8 mm."""
    big = loops_mm['x0'] == 0.8e-3
    bound = np.array([TABLE1_MM.z_bound(i) for i in loops_mm['current']])
    z_peak = np.abs(loops_mm['z']).max(axis=1)
    assert np.all(z_peak[big] > 0.8 * bound[big])
    # and the loop is far from linear: z departs from A x by a large fraction
    a = TABLE1_MM.A_a + TABLE1_MM.A_b * loops_mm['current'][:, None]
    dev = np.abs(loops_mm['z'] - a * loops_mm['x']).max(axis=1)
    assert np.all(dev / (a[:, 0] * loops_mm['x0']) > 0.3)


def test_table1_literal_si_reading_stays_linear(loops_si):
    """Read literally in SI, beta X0 ~ 3e-3: z ~ A x to within about (beta+|gamma|) X0."""
    a = TABLE1_LITERAL_SI.A_a + TABLE1_LITERAL_SI.A_b * loops_si['current'][:, None]
    dev = np.abs(loops_si['z'] - a * loops_si['x']).max(axis=1)
    rel = dev / (a[:, 0] * loops_si['x0'])
    assert np.all(rel < 0.01)
    bound = np.array([TABLE1_LITERAL_SI.z_bound(i) for i in loops_si['current']])
    assert np.all(np.abs(loops_si['z']).max(axis=1) < 0.01 * bound)


# ------------------------------------------------------------- (e) decomposition (4)

def test_force_decomposition_eq4():
    rng = np.random.default_rng(4)
    n = 5000
    x = rng.uniform(-2e-3, 2e-3, n)
    v = rng.uniform(-1.0, 1.0, n)
    z = rng.uniform(-7e-4, 7e-4, n)
    current = rng.uniform(0.0, 4.0, n)
    for p in (TABLE1_MM, TABLE1_LITERAL_SI):
        total = absorber_force(x, v, z, current, p)
        parts = (passive_force(x, v, p), active_force(current, x, v, p),
                 hysteretic_force(z, current, p))
        scale = sum(np.abs(q) for q in parts)
        assert np.all(np.abs(total - sum(parts)) <= 1e-13 * scale)
        # and (1) term by term from (3a)-(3c), via PlantParams.coefficients
        k0, c0, alpha, _, _, _ = p.coefficients(current)
        np.testing.assert_allclose(total, alpha * k0 * x + c0 * v + (1 - alpha) * k0 * z,
                                   rtol=0, atol=1e-13 * scale.max())
        np.testing.assert_allclose(hysteretic_stiffness(current, p), (1 - alpha) * k0,
                                   rtol=1e-13)


def test_force_functions_scalar_equals_array():
    rng = np.random.default_rng(8)
    x, v, z, cur = (rng.uniform(-1e-3, 1e-3, 50), rng.uniform(-1, 1, 50),
                    rng.uniform(-5e-4, 5e-4, 50), rng.uniform(0, 4, 50))
    arr = absorber_force(x, v, z, cur, TABLE1_MM)
    rate = z_rate(v, z, cur, TABLE1_MM)
    for k in range(50):
        args = (float(x[k]), float(v[k]), float(z[k]), float(cur[k]))
        assert absorber_force(*args, TABLE1_MM) == pytest.approx(arr[k], rel=1e-15)
        assert z_rate(args[1], args[2], args[3], TABLE1_MM) == pytest.approx(rate[k],
                                                                             rel=1e-15,
                                                                             abs=1e-18)
