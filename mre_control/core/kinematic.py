"""The kinematic process model of the state estimator, with a hand-written scalar update.

State ``(xs, vs, xu, vu, bs, bu, bd)``: positions [m] and velocities [m/s] of the two
masses, the two accelerometer offsets [m/s²] and the deflection sensor's zero error [m].
The measured accelerations drive the masses (inputs, the offset removed); the deflection
reads ``xs - xu + bd``.

What the model neglects, and the process noise that stands for it (per mass, per period
``dt`` between the samples ``a0`` and ``a1``):

- **sensor noise**: white acceleration noise of the channel's variance held over the
  period, ``var * [[dt⁴/4, dt³/2], [dt³/2, dt²]]`` (position, velocity);
- **a force step** in a period where the applied coil current changed: the absorber's
  force, and so the acceleration, steps between the two samples at a time the samples do
  not show. With the step time uniform over the period the mean of the increments is the
  trapezoid of ``a0`` and ``a1`` and their covariance, for a step of ``c = a1 - a0``,
  ``c² * [[dt⁴/45, dt³/24], [dt³/24, dt²/12]]`` (:func:`step_timing`); the same step
  moves both masses, so their errors are correlated;
- **curvature** in the other periods: the trapezoid is exact for an acceleration linear
  over the period; its error for a smooth one is ``-a'' dt³/12`` in velocity and
  ``-a'' dt⁴/24`` in position, with ``a'' dt²`` the second difference of the samples
  (:func:`curvature_noise` takes it as the sd).

:func:`predict` and :func:`update` are the Kalman prediction and scalar measurement
update written out for this structure (the transition only couples each mass to its own
offset); a test checks them against the matrix form ``F P F^T + Q`` and the Joseph update.
The covariance is a list of seven rows of seven floats, kept symmetric.
"""
from __future__ import annotations

from typing import Sequence

STATE = ('xs', 'vs', 'xu', 'vu', 'bs', 'bu', 'bd')
"""State layout of the kinematic model (indices 0-6)."""
MASSES = ((0, 1, 4), (2, 3, 5))
"""(position, velocity, offset) indices of the sprung and the unsprung mass."""
DEFLECTION_ROW = ((0, 1.0), (2, -1.0), (6, 1.0))
"""The deflection reading ``xs - xu + bd`` as (index, coefficient) pairs."""

Block = tuple[float, float, float]
"""A mass's process noise: (position variance [m²], position-velocity covariance
[m²/s], velocity variance [m²/s²])."""


def increments(a0: float, a1: float, dt: float) -> tuple[float, float]:
    """Position and velocity increments [m, m/s] over one period of an acceleration
    linear from ``a0`` to ``a1`` [m/s²] (the trapezoid)."""
    return dt * dt * (2.0 * a0 + a1) / 6.0, 0.5 * dt * (a0 + a1)


def white_noise(variance: float, dt: float) -> Block:
    """Noise block of a white acceleration of ``variance`` [(m/s²)²] held over ``dt`` [s]."""
    return (variance * dt ** 4 / 4.0, variance * dt ** 3 / 2.0, variance * dt * dt)


def step_timing(dt: float) -> Block:
    """Noise block, per unit squared step, of an acceleration step at a time uniform over
    the period ``dt`` [s], about the trapezoid's increments.

    With ``u`` the time from the step to the period's end, uniform on [0, dt], a step of
    ``c`` [m/s²] leaves a velocity error ``c (u - dt/2)`` and a position error
    ``c (u²/2 - dt²/6)``; their variances and covariance are ``dt²/12``, ``dt⁴/45`` and
    ``dt³/24`` times ``c²``. One step moves both masses at the same time, so for the
    changes ``(c_s, c_u)`` of the two masses the block of masses m, n is ``c_m c_n``
    times this one.
    """
    return (dt ** 4 / 45.0, dt ** 3 / 24.0, dt * dt / 12.0)


def curvature_noise(second_difference: float, dt: float) -> Block:
    """Noise block of the trapezoid's error on a smooth acceleration whose second
    difference over three samples is ``second_difference`` [m/s²]: the errors
    ``-d2 dt / 12`` [m/s] and ``-d2 dt² / 24`` [m], taken as sd (fully correlated)."""
    ev, ex = second_difference * dt / 12.0, second_difference * dt * dt / 24.0
    return (ex * ex, ex * ev, ev * ev)


def predict(x: list[float], p: list[list[float]], inputs: Sequence[tuple[float, float]],
            noise: Sequence[Sequence[float]], drift_var: Sequence[float], dt: float) -> None:
    """Kalman prediction over one period, in place.

    Parameters
    ----------
    x : list of 7 float
        State (:data:`STATE`).
    p : list of 7 lists of 7 float
        Its covariance.
    inputs : ((dx, dv), (dx, dv))
        Each mass's position [m] and velocity [m/s] increment from its measured
        acceleration (:func:`increments`).
    noise : 4 lists of 4 float
        Process noise covariance of (xs, vs, xu, vu).
    drift_var : (float, float, float)
        Variance added to bs, bu [(m/s²)²] and bd [m²] over the period (random walks).
    dt : float
        Period [s].
    """
    h = 0.5 * dt * dt
    for (ix, iv, ib), (dx, dv) in zip(MASSES, inputs):
        b = x[ib]
        x[ix] += dt * x[iv] - h * b + dx
        x[iv] += dv - dt * b
        # rows of F P: position row += dt * velocity row - h * offset row, ...
        rx, rv, rb = p[ix], p[iv], p[ib]
        p[ix] = [rx[c] + dt * rv[c] - h * rb[c] for c in range(7)]
        p[iv] = [rv[c] - dt * rb[c] for c in range(7)]
    for ix, iv, ib in MASSES:        # ... then the same on the columns: (F P) F^T
        for row in p:
            v, b = row[iv], row[ib]
            row[ix] += dt * v - h * b
            row[iv] = v - dt * b
    for i in range(4):
        pi, qi = p[i], noise[i]
        for j in range(4):
            pi[j] += qi[j]
    for i, q in zip((4, 5, 6), drift_var):
        p[i][i] += q
    for i in range(7):               # rounding leaves F P F^T a few ulp from symmetric
        for j in range(i):
            p[i][j] = p[j][i] = 0.5 * (p[i][j] + p[j][i])


def update(x: list[float], p: list[list[float]], row: Sequence[tuple[int, float]], z: float,
           r: float) -> tuple[float, float]:
    """Scalar measurement update, in place, for a reading ``z = sum(c * x[i]) + v``,
    ``v ~ N(0, r)``, with ``row`` the (index, c) pairs; returns the innovation and its
    variance ``(nu, s)``. ``P - P h h^T P / s`` equals the Joseph form for the optimal
    gain; written as ``(Ph_i Ph_j) / s`` it stays exactly symmetric."""
    if len(row) == 1:
        (j, c), = row
        ph = [c * pi[j] for pi in p]
        s = c * ph[j] + r
        nu = z - c * x[j]
    else:
        ph = [sum(c * pi[j] for j, c in row) for pi in p]
        s = sum(c * ph[j] for j, c in row) + r
        nu = z - sum(c * x[j] for j, c in row)
    gain = nu / s
    inv = 1.0 / s
    for i, phi in enumerate(ph):
        x[i] += phi * gain
        p[i] = [pij - phi * phj * inv for pij, phj in zip(p[i], ph)]
    return nu, s
