"""Gaussian RBF network on the sliding variable S, (15)-(18)."""
from __future__ import annotations

import numpy as np

from .backend import SCALAR


def rbf_centres(count: int, span: float) -> np.ndarray:
    """``count`` centres evenly spread over [-span, span] [m/s]."""
    return np.linspace(-span, span, count) if count > 1 else np.zeros(1)


def rbf_features(s, centres: np.ndarray, width: float, xp=SCALAR):
    """Z(S) of (17): ``exp(-(S - c_i)² / width²)`` for every centre c_i.

    ``s`` is a float (result shape ``(N,)``) or an array of runs (result ``(runs, N)``).
    """
    d = (xp.col(s) - centres) / width
    return np.exp(-(d * d))


def rbf_output(weights, features):
    """``W^T Z(S)``: the network's output, per run."""
    return (weights * features).sum(axis=-1)
