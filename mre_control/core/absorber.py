"""Current-dependent Bouc–Wen model of the MRE absorber, equations (1)-(5).

Sign convention: ``x = xs - xu`` is the absorber deflection [m] and ``v = vs - vu`` its
rate [m/s]; the absorber force ``F_MRE`` pushes the masses apart, so it enters the
sprung mass with a minus sign and the unsprung mass with a plus sign, as in (8a)-(8b).

The functions accept Python floats or numpy arrays (see :mod:`.backend`).
"""
from __future__ import annotations

from .params import PlantParams


def z_rate(v, z, current, p: PlantParams):
    """Bouc–Wen evolution (2) with n = 1: ``dz/dt = A v - beta |v| z - gamma v |z|`` [m/s].

    Parameters
    ----------
    v : float or ndarray
        Deflection rate [m/s].
    z : float or ndarray
        Hysteretic state [m].
    current : float or ndarray
        Coil current [A].
    """
    a = p.A_a + p.A_b * current
    beta = p.beta_a + p.beta_b * current
    gamma = p.gamma_a + p.gamma_b * current
    return a * v - beta * abs(v) * z - gamma * v * abs(z)


def hysteretic_force(z, current, p: PlantParams):
    """Hysteretic force (5b): ``Phi = (1 - alpha) k0 z`` [N] at coil current [A]."""
    return hysteretic_stiffness(current, p) * z


def hysteretic_stiffness(current, p: PlantParams):
    """``(1 - alpha(I)) k0(I)`` [N/m]: the factor mapping z [m] to Phi [N]."""
    return (1.0 - p.alpha_a - p.alpha_b * current) * (p.k0a + p.k0b * current)


def active_force_coefficients(x, v, p: PlantParams):
    """Return ``(a2, a1)`` with ``F_a(I) = a2 I² + a1 I`` at deflection x [m], rate v [m/s].

    From (5a): ``a2 = alpha_b k0b x`` [N/A²] and
    ``a1 = (alpha_a k0b + alpha_b k0a) x + c0b v`` [N/A]. (The printed (6)-(7) drop the
    ``x`` on the first term; this is built from (5a), see docs/derivation.md.)
    """
    a2 = p.alpha_b * p.k0b * x
    a1 = (p.alpha_a * p.k0b + p.alpha_b * p.k0a) * x + p.c0b * v
    return a2, a1


def active_force(current, x, v, p: PlantParams):
    """Current-controlled force F_a (5a) [N] at coil current [A], deflection [m], rate [m/s]."""
    a2, a1 = active_force_coefficients(x, v, p)
    return (a2 * current + a1) * current


def passive_force(x, v, p: PlantParams):
    """Current-independent part ``alpha_a k0a x + c0a v`` of (4) [N]."""
    return p.alpha_a * p.k0a * x + p.c0a * v


def absorber_force(x, v, z, current, p: PlantParams):
    """Total absorber force (1) ``alpha k0 x + c0 v + (1-alpha) k0 z`` [N]."""
    k0 = p.k0a + p.k0b * current
    alpha = p.alpha_a + p.alpha_b * current
    c0 = p.c0a + p.c0b * current
    return alpha * k0 * x + c0 * v + (1.0 - alpha) * k0 * z
