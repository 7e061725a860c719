"""Inverse model of section 2.3: commanded force -> coil current in [0, i_max].

At a given deflection ``x`` and rate ``v`` the controllable force (5a) is the quadratic
``F_a(I) = a2 I² + a1 I`` with ``F_a(0) = 0``. The feasible forces are its range over
``[0, i_max]`` — an interval that always contains 0, because a semiactive device cannot
choose the sign of its force. A request outside that interval is clamped to its nearer
end; inside, the current is the root of ``F_a(I) = u`` in ``[0, i_max]`` nearest to a
preferred current (the one applied last), which keeps the coil current continuous and
makes a constant-current command round-trip exactly.

Every degenerate case is total: ``x -> 0`` (the quadratic becomes linear), ``x = v = 0``
(every current gives zero force: keep the preferred current), a double root, and
requests no current can reach.
"""
from __future__ import annotations

from .absorber import active_force_coefficients
from .backend import SCALAR, TINY, safe_denominator
from .params import PlantParams


def _range_of_quadratic(a2, a1, i_max, xp):
    f_top = (a2 * i_max + a1) * i_max
    lo = xp.minimum(0.0, f_top)
    hi = xp.maximum(0.0, f_top)
    # An interior vertex at I* = -a1 / (2 a2) extends the range to F(I*) = -a1² / (4 a2).
    a2_safe = safe_denominator(a2, xp)
    i_vertex = -a1 / (2.0 * a2_safe)
    interior = (abs(a2) > TINY) & (i_vertex > 0.0) & (i_vertex < i_max)
    f_vertex = xp.where(interior, -a1 * a1 / (4.0 * a2_safe), 0.0)
    return xp.minimum(lo, f_vertex), xp.maximum(hi, f_vertex)


def feasible_force_range(x, v, p: PlantParams, i_max: float | None = None, xp=SCALAR):
    """Return ``(u_min, u_max)`` [N]: the forces F_a (5a) reachable with I in [0, i_max].

    This is the input constraint of (26)-(27) at deflection x [m] and rate v [m/s];
    ``u_min <= 0 <= u_max`` always holds.
    """
    i_max = p.i_max if i_max is None else i_max
    a2, a1 = active_force_coefficients(x, v, p)
    return _range_of_quadratic(a2, a1, i_max, xp)


def inverse_current(force, x, v, p: PlantParams, i_max: float | None = None,
                    i_prefer=0.0, xp=SCALAR):
    """Coil current [A] in [0, i_max] whose force F_a (5a) is nearest to ``force`` [N].

    Parameters
    ----------
    force : float or ndarray
        Requested controllable force u [N].
    x, v : float or ndarray
        Absorber deflection [m] and rate [m/s] at which the force is to be produced.
    p : PlantParams
        The (nominal) model to invert.
    i_max : float, optional
        Current limit [A]; defaults to ``p.i_max``.
    i_prefer : float or ndarray
        Preferred current [A] (normally the one applied last): chosen between two valid
        roots by proximity, and returned when every current gives the same force.
    """
    i_max = p.i_max if i_max is None else i_max
    a2, a1 = active_force_coefficients(x, v, p)
    lo, hi = _range_of_quadratic(a2, a1, i_max, xp)
    u = xp.clip(force, lo, hi)
    i_pref = xp.clip(i_prefer, 0.0, i_max)
    # Roots of a2 I² + a1 I - u = 0 by the cancellation-free formula:
    # q = -(a1 + sign(a1) sqrt(a1² + 4 a2 u)) / 2, roots q / a2 and -u / q.
    disc = xp.maximum(a1 * a1 + 4.0 * a2 * u, 0.0)
    s = xp.where(a1 < 0.0, -1.0, 1.0)
    q = -0.5 * (a1 + s * xp.sqrt(disc))
    q_safe = safe_denominator(q, xp)
    root_small = xp.where(abs(q) > TINY, -u / q_safe, 0.0)
    root_big = xp.where(abs(a2) > TINY, q / safe_denominator(a2, xp), -1.0)
    ok_small = (root_small >= -1e-9) & (root_small <= i_max * (1.0 + 1e-9))
    ok_big = (root_big >= -1e-9) & (root_big <= i_max * (1.0 + 1e-9))
    nearer_big = abs(root_big - i_pref) < abs(root_small - i_pref)
    pick_big = ok_big & (xp.logical_not(ok_small) | nearer_big)
    current = xp.where(pick_big, root_big, root_small)
    # Both coefficients ~0: the force does not depend on the current at all.
    flat = (abs(a1) <= TINY) & (abs(a2) <= TINY)
    current = xp.where(flat, i_pref, current)
    return xp.clip(current, 0.0, i_max)
