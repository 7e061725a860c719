"""The ``quarter_car`` process model of :class:`mre_control.core.estimator.StateEstimator`.

State ``(xs, vs, xu, vu, zr, bs, bu)``: the quarter car (8a)-(8b) with the nominal
absorber at the applied current, its hysteretic force Phi from the Bouc–Wen observer
(:func:`mre_control.core.observer.observer_step`, without correction) driven by the
estimated deflection; the road zr is a random walk (a disturbance). Accelerations and
deflection are all measurements. Kept for study (docs/estimation.md, "Why kinematic");
channel delays and the deflection zero error are not modelled.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from .absorber import hysteretic_stiffness
from .kalman import kf_predict, kf_update
from .observer import observer_init, observer_step


def _white_acc_q(sd: float, dt: float) -> np.ndarray:
    """Position/velocity covariance [m², m²/s, m²/s²] of a white acceleration of sd
    ``sd`` [m/s²] held over one period ``dt`` [s]."""
    return sd * sd * np.array([[dt ** 4 / 4.0, dt ** 3 / 2.0], [dt ** 3 / 2.0, dt * dt]])


class QuarterCarModel:
    """The quarter-car steps, mixed into StateEstimator (its settings, nominal plant,
    observer memory and washout variances are the estimator's)."""

    nominal: Any        # the estimator's attributes these steps use (PlantParams)

    def _measure(self, x, p, h, z, r):
        """Update with the sensor rows (their NIS is returned, NaN if none), then with
        the washout pseudo-measurements xs = 0, xu = 0 (not part of the NIS: they are a
        prior on the motion, not a sensor)."""
        n = x.shape[0]
        nis = math.nan
        if z:
            x, p, nis = kf_update(x, p, np.array(z), np.array(h, dtype=float), np.diag(r))
        pseudo = np.zeros((2, n))
        pseudo[0, 0] = pseudo[1, 2] = 1.0
        x, p, _ = kf_update(x, p, np.zeros(2), pseudo, np.diag(self._r_pos))
        return x, p, nis, len(z)

    def _quarter_car_matrices(self, current: float):
        """Continuous ``A`` of (xs, vs, xu, vu, zr, bs, bu) and the rows of the two
        accelerations, at coil current [A]; Phi enters through ``g``."""
        nm = self.nominal
        k0, c0, alpha, *_ = nm.coefficients(current)
        k = nm.ks + alpha * k0
        c = nm.cs + c0
        acc_s = np.array([-k, -c, k, c, 0.0, 0.0, 0.0]) / nm.ms
        acc_u = np.array([k, c, -k - nm.kt, -c, nm.kt, 0.0, 0.0]) / nm.mu
        a = np.zeros((7, 7))
        a[0, 1] = a[2, 3] = 1.0
        a[1], a[3] = acc_s, acc_u
        g = np.array([0.0, -1.0 / nm.ms, 0.0, 1.0 / nm.mu, 0.0, 0.0, 0.0])
        return a, g, acc_s, acc_u

    def _step_quarter_car(self, good, raw, dt, current):
        op, x, p = self.params, self.x, self.p
        a, g, row_s, row_u = self._quarter_car_matrices(current)
        ah = a * dt
        # exp(A dt) and its integral to 4th order (the fastest mode: |lambda dt| < 0.2
        # at 1 kHz with Table 1, where the truncation error is < 1e-4).
        ah2 = ah @ ah
        f = np.eye(7) + ah + ah2 / 2.0 + ah2 @ ah / 6.0 + ah2 @ ah2 / 24.0
        gamma = dt * (np.eye(7) + ah / 2.0 + ah2 / 6.0 + ah2 @ ah / 24.0)
        q = np.zeros((7, 7))
        white = _white_acc_q(op.model_acc_sd, dt)
        q[0:2, 0:2] = white
        q[2:4, 2:4] = white
        q[4, 4] = (op.road_rate_sd * dt) ** 2
        q[5, 5] = self.suite.acc_s.bias_drift ** 2 * dt
        q[6, 6] = self.suite.acc_u.bias_drift ** 2 * dt
        if not self._first:
            x, p = kf_predict(x, p, f, q, gamma @ g * self._phi)
        h, z, r = [], [], []
        for ok, row, col, bias_col, var in ((good[0], row_s, 1, 5, self._var_s),
                                            (good[1], row_u, 3, 6, self._var_u)):
            if ok:
                hr = row.copy()
                hr[bias_col] = 1.0
                h.append(hr)
                z.append(raw[col // 2] - g[col] * self._phi)
                r.append(var)
        if good[2]:
            h.append([1.0, 0, -1.0, 0, 0, 0, 0])
            z.append(raw[2])
            r.append(self._r_defl)
        x, p, nis, dof = self._measure(x, p, h, z, r)
        # Phi for the next period: Bouc–Wen over the estimated deflection path.
        xd, vd = x[0] - x[2], x[1] - x[3]
        if self._first:
            self._obs = observer_init(self._obs_params, xd, vd, 0.0)
        else:
            self._obs, _ = observer_step(self._obs, xd, vd, 0.0, current, dt,
                                         self._obs_params, self.nominal)
        self._phi = hysteretic_stiffness(current, self.nominal) * self._obs.estimate
        return x, p, nis, dof
