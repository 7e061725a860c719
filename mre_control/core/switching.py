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


def lemma1_gap(a, eps: float, xp=SCALAR):
    """``|a| - a tanh(a / eps)``, which Lemma 1 bounds by ``KAPPA * eps``."""
    return abs(a) - a * xp.tanh(a / eps)
