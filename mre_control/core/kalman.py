"""The Kalman filter's prediction and measurement update in matrix form."""
from __future__ import annotations

import numpy as np


def kf_predict(x: np.ndarray, p: np.ndarray, f: np.ndarray, q: np.ndarray,
               u: np.ndarray | float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Prediction ``x <- F x + u``, ``P <- F P F^T + Q``."""
    return f @ x + u, f @ p @ f.T + q


def kf_update(x: np.ndarray, p: np.ndarray, z: np.ndarray, h: np.ndarray,
              r: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Measurement update (Joseph form, so P stays symmetric positive); returns
    ``(x, P, nis)`` for measurement ``z = H x + v``, ``v ~ N(0, R)``."""
    nu = z - h @ x
    s = h @ p @ h.T + r
    ph_t = p @ h.T
    k = np.linalg.solve(s, ph_t.T).T
    nis = float(nu @ np.linalg.solve(s, nu))
    a = np.eye(x.shape[0]) - k @ h
    return x + k @ nu, a @ p @ a.T + k @ r @ k.T, nis
