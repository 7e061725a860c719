"""Math backends, so one kernel serves a single run and a batch of runs.

The control and plant kernels are written once against a tiny namespace ``xp``:

* :data:`SCALAR` runs them on Python floats (one run; lowest per-call latency, what the
  nodes use at 1 kHz),
* :data:`ARRAY` runs them on numpy arrays of shape ``(runs,)`` (batch studies).

Kernels must stay total on both: a ``where`` evaluates both branches, so every branch
uses guarded denominators and arguments (no division by zero, no sqrt of a negative).
"""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

TINY = 1e-12
"""Smallest magnitude used to guard divisions [same unit as the guarded quantity]."""


def _where(cond, a, b):
    return a if cond else b


def _clip(x, lo, hi):
    return lo if x < lo else (hi if x > hi else x)


def _sign(x):
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


def _not(b):
    return not b


def _col(x):
    return x


def _array_col(x):
    return np.asarray(x)[..., None]


SCALAR = SimpleNamespace(
    name='scalar', exp=math.exp, expm1=math.expm1, tanh=math.tanh, sqrt=math.sqrt, where=_where,
    minimum=min, maximum=max, clip=_clip, sign=_sign, col=_col, isfinite=math.isfinite,
    logical_not=_not,
)
ARRAY = SimpleNamespace(
    name='array', exp=np.exp, expm1=np.expm1, tanh=np.tanh, sqrt=np.sqrt, where=np.where,
    minimum=np.minimum, maximum=np.maximum, clip=np.clip, sign=np.sign, col=_array_col,
    isfinite=np.isfinite, logical_not=np.logical_not,
)


def safe_denominator(x, xp=SCALAR):
    """Return ``x`` pushed away from zero to at least :data:`TINY`, keeping its sign
    (NaN stays NaN)."""
    if xp is SCALAR:  # hot path of a single run: one comparison instead of two calls
        return x if not abs(x) < TINY else (-TINY if x < 0.0 else TINY)
    return xp.where(abs(x) < TINY, xp.where(x < 0.0, -TINY, TINY), x)
