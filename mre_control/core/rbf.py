"""Gaussian RBF network on the sliding variable S, (15)-(18).

The weights are a tuple of floats on the scalar backend (one run: a Python loop over a
handful of neurons beats numpy's per-call overhead) and a ``(runs, N)`` array on the
array backend.
"""
from __future__ import annotations

import math

import numpy as np

from .backend import SCALAR


def rbf_centres(count: int, span: float) -> np.ndarray:
    """``count`` centres evenly spread over [-span, span] [m/s]."""
    return np.linspace(-span, span, count) if count > 1 else np.zeros(1)


def rbf_zero_weights(count: int, runs: int | None = None):
    """Initial weights W^(0) = 0 for one run (tuple) or a batch (array)."""
    return (0.0,) * count if runs is None else np.zeros((runs, count))


def rbf_features(s, centres, width: float, xp=SCALAR):
    """Z(S) of (17): ``exp(-(S - c_i)² / width²)`` for every centre c_i.

    ``s`` is a float (result: tuple of N floats; ``centres`` a tuple) or an array of runs
    (result ``(runs, N)``; ``centres`` an array).
    """
    if xp is SCALAR:
        inv = 1.0 / width
        return tuple([math.exp(-((s - c) * inv) ** 2) for c in centres])
    d = (xp.col(s) - np.asarray(centres)) / width
    return np.exp(-(d * d))


def rbf_output(weights, features, xp=SCALAR):
    """``W^T Z(S)``: the network's output, per run."""
    if xp is SCALAR:   # left to right from 0.0 (not sum(): compensated from Python 3.12)
        total = 0.0
        for w, z in zip(weights, features):
            total += w * z
        return total
    return (weights * features).sum(axis=-1)


def rbf_update(weights, gain, features, xp=SCALAR):
    """``W^ + gain Z(S)``: one Euler step of (31d) with ``gain = dt c4 (1 - eta) S``."""
    if xp is SCALAR:
        return tuple([w + gain * z for w, z in zip(weights, features)])
    return weights + xp.col(gain) * features
