"""The kinematic process model: the hand-written update against the matrix form, and the
noise of what the trapezoid neglects against direct integration."""
import math

import numpy as np
import pytest

from mre_control.core import kinematic as kin
from mre_control.core.kalman import kf_predict, kf_update

DT = 1e-3


def _transition(dt: float) -> np.ndarray:
    """F of the documented model: x += dt v - dt²/2 b, v -= dt b per mass; bd constant."""
    f = np.eye(7)
    for ix, iv, ib in kin.MASSES:
        f[ix, iv], f[ix, ib], f[iv, ib] = dt, -0.5 * dt * dt, -dt
    return f


def _random_case(rng, scale):
    a = rng.standard_normal((7, 7)) * scale
    p = a @ a.T + np.diag(scale ** 2)
    b = rng.standard_normal((4, 4)) * scale[:4]
    q = b @ b.T
    return rng.standard_normal(7) * scale, p, q


SCALES = np.array([1e-3, 1e-2, 1e-3, 1e-2, 0.1, 0.1, 1e-5])   # m, m/s, m/s², m


@pytest.mark.parametrize('seed', range(5))
def test_scalar_predict_equals_the_matrix_form(seed):
    rng = np.random.default_rng(seed)
    x, p, q4 = _random_case(rng, SCALES)
    inputs = [tuple(rng.standard_normal(2) * (1e-6, 1e-3)) for _ in range(2)]
    drift = tuple(rng.uniform(0, 1e-6, 3))
    u = np.zeros(7)
    for (ix, iv, _), (dx, dv) in zip(kin.MASSES, inputs):
        u[ix], u[iv] = dx, dv
    q = np.zeros((7, 7))
    q[:4, :4] = q4
    q[4, 4], q[5, 5], q[6, 6] = drift
    want_x, want_p = kf_predict(x, p, _transition(DT), q, u)
    xs, ps = x.tolist(), p.tolist()
    kin.predict(xs, ps, inputs, q4.tolist(), drift, DT)
    np.testing.assert_allclose(xs, want_x, rtol=1e-13, atol=1e-15 * np.max(np.abs(want_x)))
    np.testing.assert_allclose(ps, want_p, rtol=1e-12, atol=1e-14 * np.max(np.abs(want_p)))
    assert ps == np.array(ps).T.tolist()               # exactly symmetric


@pytest.mark.parametrize('row', [kin.DEFLECTION_ROW, ((0, 1.0),), ((2, 1.0),)])
def test_scalar_update_equals_the_joseph_form(row):
    rng = np.random.default_rng(7)
    x, p, _ = _random_case(rng, SCALES)
    h = np.zeros((1, 7))
    for i, c in row:
        h[0, i] = c
    z, r = float((h @ x)[0]) + 3e-4, 2.5e-7
    want_x, want_p, want_nis = kf_update(x, p, np.array([z]), h, np.array([[r]]))
    xs, ps = x.tolist(), p.tolist()
    nu, s = kin.update(xs, ps, row, z, r)
    assert nu * nu / s == pytest.approx(want_nis, rel=1e-12)
    np.testing.assert_allclose(xs, want_x, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(ps, want_p, rtol=1e-9, atol=1e-12 * np.max(np.abs(p)))
    assert ps == np.array(ps).T.tolist()


def test_a_long_run_of_scalar_steps_stays_on_the_matrix_form():
    # 3000 periods of the filter's own sequence (predict, deflection, two washout rows)
    # at realistic magnitudes: rounding differences must not grow.
    rng = np.random.default_rng(3)
    p0 = np.diag([1e-6, 1e-6, 1e-6, 1e-6, 1.0, 1.0, 1e-4]) ** 2
    x, p = np.zeros(7), p0.copy()
    xs, ps = x.tolist(), p.tolist()
    f = _transition(DT)
    rows = [(kin.DEFLECTION_ROW, 2.7e-13), (((0, 1.0),), 2.5e-3), (((2, 1.0),), 2.5e-3)]
    for _ in range(3000):
        inputs = [tuple(rng.standard_normal(2) * (1e-7, 1e-4)) for _ in range(2)]
        qxx, qxv, qvv = kin.white_noise(2.4e-5, DT)
        q4 = np.kron(np.eye(2), [[qxx, qxv], [qxv, qvv]])
        u = np.zeros(7)
        u[[0, 1, 2, 3]] = [inputs[0][0], inputs[0][1], inputs[1][0], inputs[1][1]]
        q = np.zeros((7, 7))
        q[:4, :4] = q4
        q[4, 4] = q[5, 5] = 1e-11
        x, p = kf_predict(x, p, f, q, u)
        kin.predict(xs, ps, inputs, q4.tolist(), (1e-11, 1e-11, 0.0), DT)
        z = float(x[0] - x[2] + x[6]) + 5e-7 * rng.standard_normal()
        for k, (row, r) in enumerate(rows):
            h = np.zeros((1, 7))
            for i, c in row:
                h[0, i] = c
            zz = z if k == 0 else 0.0
            x, p, _ = kf_update(x, p, np.array([zz]), h, np.array([[r]]))
            p = 0.5 * (p + p.T)
            kin.update(xs, ps, row, zz, r)
    np.testing.assert_allclose(xs, x, rtol=1e-8, atol=1e-14)
    np.testing.assert_allclose(np.diag(ps), np.diag(p), rtol=1e-7)


def _exact_increments(accel, dt, n=200001):
    """Velocity and position increments of a(t) over [0, dt] by quadrature (v(0) = 0)."""
    t = np.linspace(0.0, dt, n)
    a = accel(t)
    v = np.concatenate([[0.0], np.cumsum(0.5 * (a[1:] + a[:-1]) * np.diff(t))])
    x = np.sum(0.5 * (v[1:] + v[:-1]) * np.diff(t))
    return x, v[-1]


def test_step_noise_is_the_spread_of_a_step_at_a_uniform_time():
    # The trapezoid's error for a step c at time tau, integrated directly, over tau
    # uniform on the period: its mean is zero and its covariance step_timing * c².
    a0, c = 0.7, -2.0
    errs = []
    for tau in (np.arange(200) + 0.5) * DT / 200:      # midpoints: uniform on the period
        dx, dv = _exact_increments(lambda t: np.where(t < tau, a0, a0 + c), DT)
        tx, tv = kin.increments(a0, a0 + c, DT)
        errs.append((dx - tx, dv - tv))
    errs = np.array(errs)
    for i in (0, 1):
        assert abs(errs[:, i].mean()) < 1e-3 * np.abs(errs[:, i]).max()
    cov = np.cov(errs.T, bias=True)
    txx, txv, tvv = kin.step_timing(DT)
    np.testing.assert_allclose([cov[0, 0], cov[0, 1], cov[1, 1]],
                               [c * c * txx, c * c * txv, c * c * tvv], rtol=0.02)


def test_curvature_noise_is_the_trapezoid_error_on_a_parabola():
    # a(t) = a0 + s t + k t²: the trapezoid of a(0), a(dt) misses -a'' dt³/12 in
    # velocity and -a'' dt⁴/24 in position; three samples' second difference is a'' dt².
    a0, s, k = 1.0, 300.0, 4e5
    dx, dv = _exact_increments(lambda t: a0 + s * t + k * t * t, DT)
    tx, tv = kin.increments(a0, a0 + s * DT + k * DT * DT, DT)
    d2 = 2.0 * k * DT * DT
    qxx, qxv, qvv = kin.curvature_noise(d2, DT)
    assert math.sqrt(qvv) == pytest.approx(abs(dv - tv), rel=1e-4)
    assert math.sqrt(qxx) == pytest.approx(abs(dx - tx), rel=1e-4)
    assert qxv == pytest.approx(math.sqrt(qxx * qvv), rel=1e-12)


def test_trapezoid_is_exact_for_a_linear_acceleration():
    dx, dv = _exact_increments(lambda t: 2.0 - 900.0 * t, DT)
    tx, tv = kin.increments(2.0, 2.0 - 900.0 * DT, DT)
    assert (tx, tv) == (pytest.approx(dx, rel=1e-9), pytest.approx(dv, rel=1e-9))
