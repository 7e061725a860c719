"""Smooth switching (19) between the adaptive and the RBF law, and Lemma 1's bound (10)."""
from __future__ import annotations

from .backend import SCALAR, TINY

KAPPA = 0.2785
"""Lemma 1's constant: ``0 <= |a| - a tanh(a / eps) <= KAPPA * eps`` for all a, eps > 0."""


def singularity_distance(b1_hat, b2_hat, b3_hat, xp=SCALAR):
    """``b = min(|b1^|, 1/|b2^|, 1/|b3^|)`` of (19): small when the adaptive law is near
    its singularity (b1^ -> 0 or b2^, b3^ -> infinity). Total for zero arguments."""
    inv2 = 1.0 / xp.maximum(abs(b2_hat), TINY)
    inv3 = 1.0 / xp.maximum(abs(b3_hat), TINY)
    return xp.minimum(abs(b1_hat), xp.minimum(inv2, inv3))


def switching_weight(b1_hat, b2_hat, b3_hat, width: float, xp=SCALAR):
    """eta(b) = 1 - exp(-(b/width)²) (19): the adaptive law's share of authority in [0, 1].

    Satisfies C1-C4 (20a)-(20d): eta in [0, 1]; eta -> 0 as b -> 0; eta -> 1 as
    b -> infinity; eta / b1^ -> 0 as b1^ -> 0 (eta vanishes quadratically).
    """
    b = singularity_distance(b1_hat, b2_hat, b3_hat, xp)
    r = b / width
    return -xp.expm1(-(r * r))   # = 1 - exp(-r²) without cancellation at small r


def trust_distance(b1_hat, b2_hat, b3_hat, nominal_b: tuple, xp=SCALAR):
    """Scale-free distance of the estimates from trouble, in (0, 1].

    For each estimate the ratio ``r_i = |b_i^| / b_i,nom`` to the nominal model's value;
    ``min(r_i, 1/r_i)`` is 1 when they agree and falls to 0 as the estimate goes to 0 or
    to infinity, whatever the parameter's unit. ``b1^ <= 0`` counts as 0 (the sign of
    ``b1 = 1/ms`` is known). The distance is the smallest over the three.
    """
    n1, n2, n3 = nominal_b
    r1, r2, r3 = abs(b1_hat) / n1, abs(b2_hat) / n2, abs(b3_hat) / n3
    # written out, not a loop over zip: it runs every sample in the controller node
    d = xp.minimum(xp.minimum(xp.minimum(r1, 1.0 / xp.maximum(r1, TINY)),
                              xp.minimum(r2, 1.0 / xp.maximum(r2, TINY))),
                   xp.minimum(r3, 1.0 / xp.maximum(r3, TINY)))
    return xp.where(b1_hat > 0.0, d, 0.0)


def normalized_switching_weight(b1_hat, b2_hat, b3_hat, nominal_b: tuple, width: float,
                                xp=SCALAR):
    """eta = 1 - exp(-(d/width)²) with d = :func:`trust_distance`: (19) made scale-aware.

    C1, C2 and C4 of (20) hold as for (19) (d ~ b1^ as b1^ -> 0, so eta/b1^ -> 0); C3
    becomes: eta -> 1 - exp(-1/width²) (1 to double precision for width <= 0.15) as the
    estimates approach the nominal model. ``width`` is a relative tolerance: an estimate a
    factor 1/width away from its nominal value gives eta = 1 - 1/e = 0.63.
    """
    r = trust_distance(b1_hat, b2_hat, b3_hat, nominal_b, xp) / width
    return -xp.expm1(-(r * r))


def lemma1_gap(a, eps: float, xp=SCALAR):
    """``|a| - a tanh(a / eps)``, which Lemma 1 bounds by ``KAPPA * eps``."""
    return abs(a) - a * xp.tanh(a / eps)
