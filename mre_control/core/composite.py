"""Composite adaptation of b1..b3 (13): prediction error plus saturation-aware tracking error.

The printed update laws (31a)-(31c) adapt on the tracking error S as if the commanded
force had been applied. The semiactive absorber delivers only a few newtons of it, so S
does not fall and those laws read a weak actuator: b1^ is driven to its singularity
(adaptation windup under saturation). This module adapts on two errors that only the
parameter error causes (docs/derivation.md, "The composite design"):

* the **prediction error** of the sprung dynamics written with the force actually applied,
  ``acc_s = -b1 (u + Phi) - b2 x - b3 v``: recursive least squares with exponential
  forgetting, the covariance bounded (forgetting stops at ``trace P = p_max``);
* the **modified tracking error** ``S_d = S - chi``: ``chi`` is the part of S that the
  difference between the adaptive law's force and the applied force produced,
  ``chi' = -k chi + b1^ ((u_a - Phi^) - u)``, so ``S_d' = -k S_d - psi^T b~ - b1 Phi~``
  holds whatever the saturation and the switching did (Karason & Annaswamy, 1994;
  Farrell et al., command-filtered adaptive control, 2009).

The estimates are adapted in coordinates normalised by the nominal model
(``theta_i = b_i / b_i,nom``), so one covariance scale fits parameters that differ by four
orders of magnitude. ``V = S_d²/2 + theta~^T P^-1 theta~ / (2 c_track)`` is the Lyapunov
function of the continuous-time law (Slotine & Li, Applied Nonlinear Control, §8.8).
After each update the estimates are projected in the metric of ``P^-1`` onto
``b1 in [b1_min, b1_max]``, ``b2, b3 in [0, bound_ratio * nominal]``: a projection onto a
convex set that contains the true b never increases that distance, so it keeps V̇ <= 0
and makes b1^ = 0 unreachable.

Every kernel works on Python floats (:data:`SCALAR`) and on arrays of runs (:data:`ARRAY`);
the 3x3 symmetric covariance is carried as its six upper entries, so both backends and the
C loop (native/loop.c) run the same operations in the same order.
"""
from __future__ import annotations

from typing import Any, NamedTuple

from .backend import SCALAR, TINY


class Covariance(NamedTuple):
    """Upper triangle of the symmetric 3x3 covariance of the normalised estimates [-]."""

    p11: Any
    p12: Any
    p13: Any
    p22: Any
    p23: Any
    p33: Any


def initial_covariance(p0: float, zero: Any = 0.0) -> Covariance:
    """``p0 * I``: each normalised estimate starts with a standard deviation sqrt(p0)."""
    return Covariance(zero + p0, zero, zero, zero + p0, zero, zero + p0)


def covariance_times(p: Covariance, a1, a2, a3):
    """``P a`` for a 3-vector ``a``."""
    return (p.p11 * a1 + p.p12 * a2 + p.p13 * a3,
            p.p12 * a1 + p.p22 * a2 + p.p23 * a3,
            p.p13 * a1 + p.p23 * a2 + p.p33 * a3)


def rls_step(theta: tuple, p: Covariance, psi: tuple, y, forget: float, p_max: float,
             dead_zone: float, xp=SCALAR):
    """One recursive-least-squares step on ``y = -psi^T theta`` (normalised coordinates).

    Parameters
    ----------
    theta : tuple of 3
        Normalised estimates before the step [-].
    p : Covariance
        Their covariance [-].
    psi : tuple of 3
        Normalised regressor [m/s²]: ``(b1n (u + Phi^), b2n x, b3n v)``.
    y : float or ndarray
        Measured sprung acceleration over the period [m/s²].
    forget : float
        Forgetting factor per sample, ``exp(-dt / forget_time)`` [-].
    p_max : float
        Bound on ``trace P``: at or above it the step does not forget (no covariance windup).
    dead_zone : float
        Prediction errors of at most this magnitude do not update [m/s²].

    Returns
    -------
    theta, p, e
        Updated estimates and covariance, and the a-priori prediction error
        ``e = y + psi^T theta`` [m/s²].
    """
    t1, t2, t3 = theta
    a1, a2, a3 = psi
    e = y + (a1 * t1 + a2 * t2 + a3 * t3)
    trace = p.p11 + p.p22 + p.p33
    lam = xp.where(trace < p_max, forget, 1.0)
    active = abs(e) > dead_zone
    lam = xp.where(active, lam, 1.0)
    g1, g2, g3 = covariance_times(p, a1, a2, a3)
    den = lam + (a1 * g1 + a2 * g2 + a3 * g3)
    inv = xp.where(active, 1.0 / den, 0.0)
    k1, k2, k3 = g1 * inv, g2 * inv, g3 * inv
    theta_new = (t1 - k1 * e, t2 - k2 * e, t3 - k3 * e)
    inv_lam = 1.0 / lam
    p_new = Covariance((p.p11 - k1 * g1) * inv_lam, (p.p12 - k1 * g2) * inv_lam,
                       (p.p13 - k1 * g3) * inv_lam, (p.p22 - k2 * g2) * inv_lam,
                       (p.p23 - k2 * g3) * inv_lam, (p.p33 - k3 * g3) * inv_lam)
    return theta_new, p_new, e


def tracking_step(theta: tuple, p: Covariance, psi: tuple, s_mod, gain: float):
    """``theta - gain P psi S_d``: the tracking part of the composite law, one sample.

    ``gain = dt * c_track`` [s/s²]; ``s_mod`` is the modified tracking error S_d [m/s].
    """
    g1, g2, g3 = covariance_times(p, psi[0], psi[1], psi[2])
    c = gain * s_mod
    return (theta[0] - c * g1, theta[1] - c * g2, theta[2] - c * g3)


def project_coordinate(theta: tuple, p: Covariance, index: int, lo: float, hi: float,
                       xp=SCALAR):
    """Project ``theta`` onto ``lo <= theta[index] <= hi`` in the metric of ``P^-1``.

    The move is ``P e_i (target - theta_i) / P_ii``: coordinate ``index`` lands exactly on
    the bound, the others move along their correlation with it. Inside the bounds nothing
    changes.
    """
    value = theta[index]
    target = xp.minimum(xp.maximum(value, lo), hi)
    column = ((p.p11, p.p12, p.p13), (p.p12, p.p22, p.p23), (p.p13, p.p23, p.p33))[index]
    step = (target - value) / xp.maximum(column[index], TINY)
    moved = [theta[j] + column[j] * step for j in range(3)]
    moved[index] = target   # exact, whatever the rounding of the move
    return tuple(moved)


def project(theta: tuple, p: Covariance, bounds: tuple, xp=SCALAR):
    """Project onto every ``(lo, hi)`` of ``bounds`` in turn, b1 last so its bound is exact."""
    for index in (1, 2, 0):
        lo, hi = bounds[index]
        theta = project_coordinate(theta, p, index, lo, hi, xp)
    return theta


def composite_update(theta: tuple, p: Covariance, psi: tuple, y, psi_now: tuple, s_mod,
                     forget: float, p_max: float, dead_zone: float, gain: float,
                     bounds: tuple, xp=SCALAR):
    """One sample of the composite law: :func:`rls_step` on ``(psi, y)``, then
    :func:`tracking_step` on ``(psi_now, s_mod)`` with the updated covariance, then
    :func:`project` onto ``bounds`` in its metric.

    Returns the new normalised estimates and covariance. On Python floats
    :func:`composite_update_scalar` gives the same bits faster.
    """
    theta_rls, p_rls, _ = rls_step(theta, p, psi, y, forget, p_max, dead_zone, xp)
    theta_new = tracking_step(theta_rls, p_rls, psi_now, s_mod, gain)
    return project(theta_new, p_rls, bounds, xp), p_rls


def composite_update_scalar(theta: tuple, p: tuple, psi: tuple, y: float, psi_now: tuple,
                            s_mod: float, forget: float, p_max: float, dead_zone: float,
                            gain: float, bounds: tuple) -> tuple[tuple, tuple]:
    """:func:`composite_update` on Python floats, written out: the same operations on the
    same operands in the same order (so the same bits, as native/loop.c), without the
    calls, ``where``s and intermediate tuples, which made the update 17 of the 32 µs of
    a composite control step in the controller node. ``p`` is any 6-sequence in
    :class:`Covariance` order; the covariance returned is a plain tuple in that order.
    """
    t1, t2, t3 = theta
    p11, p12, p13, p22, p23, p33 = p
    a1, a2, a3 = psi
    # rls_step
    e = y + (a1 * t1 + a2 * t2 + a3 * t3)
    lam = forget if p11 + p22 + p33 < p_max else 1.0
    active = abs(e) > dead_zone
    if not active:
        lam = 1.0
    g1 = p11 * a1 + p12 * a2 + p13 * a3
    g2 = p12 * a1 + p22 * a2 + p23 * a3
    g3 = p13 * a1 + p23 * a2 + p33 * a3
    inv = 1.0 / (lam + (a1 * g1 + a2 * g2 + a3 * g3))   # evaluated either way, as a where
    if not active:
        inv = 0.0
    k1, k2, k3 = g1 * inv, g2 * inv, g3 * inv
    t1, t2, t3 = t1 - k1 * e, t2 - k2 * e, t3 - k3 * e
    inv_lam = 1.0 / lam
    p11, p12, p13, p22, p23, p33 = (
        (p11 - k1 * g1) * inv_lam, (p12 - k1 * g2) * inv_lam, (p13 - k1 * g3) * inv_lam,
        (p22 - k2 * g2) * inv_lam, (p23 - k2 * g3) * inv_lam, (p33 - k3 * g3) * inv_lam)
    # tracking_step
    a1, a2, a3 = psi_now
    c = gain * s_mod
    t1, t2, t3 = (t1 - c * (p11 * a1 + p12 * a2 + p13 * a3),
                  t2 - c * (p12 * a1 + p22 * a2 + p23 * a3),
                  t3 - c * (p13 * a1 + p23 * a2 + p33 * a3))
    # project: b2, b3, then b1; max(a, b) and min(a, b) written as the builtins decide
    (lo1, hi1), (lo2, hi2), (lo3, hi3) = bounds
    target = lo2 if lo2 > t2 else t2
    target = hi2 if hi2 < target else target
    step = (target - t2) / (TINY if TINY > p22 else p22)
    t1, t2, t3 = t1 + p12 * step, target, t3 + p23 * step
    target = lo3 if lo3 > t3 else t3
    target = hi3 if hi3 < target else target
    step = (target - t3) / (TINY if TINY > p33 else p33)
    t1, t2, t3 = t1 + p13 * step, t2 + p23 * step, target
    target = lo1 if lo1 > t1 else t1
    target = hi1 if hi1 < target else target
    step = (target - t1) / (TINY if TINY > p11 else p11)
    t1, t2, t3 = target, t2 + p12 * step, t3 + p13 * step
    return (t1, t2, t3), (p11, p12, p13, p22, p23, p33)
