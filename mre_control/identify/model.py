"""The current-dependent Bouc–Wen model (1)-(3), evaluated for many parameter vectors and
many records at once.

Parameter vectors hold the 12 fields of Table 1 in :data:`NAMES` order, SI (the units of
:class:`~mre_control.core.params.PlantParams`). A population is an array ``(P, 12)``;
records are packed into ``(R, T)`` arrays (:class:`Packed`), padded with zero
increments, so one pass over the T samples advances every (candidate, record) pair.

Integration of z (``scheme='exact'``, the default). For n = 1 the evolution (2) is rate
independent: ``dz = A dx - beta |dx| z - gamma dx |z|``. Over a monotone deflection
increment ``dx = s d`` (s = +-1, d >= 0) the mirrored state ``w = s z`` obeys the linear
ODE ``dw/dd = A - k w`` with ``k = beta + gamma`` while ``w >= 0`` and
``k = beta - gamma`` while ``w < 0``, which has the closed form
``w(d) = w0 + (w0 - A/k) expm1(-k d)``. A negative w grows through zero after
``d0 = log1p(-w0 k / A) / k``, where the branch switches. So each monotone piece is
integrated exactly; the only approximation is where the deflection reverses between two
samples: the increment is split at the turning point of the cubic Hermite interpolant
(:func:`mre_control.core.observer.turning_split`, as the observer does). ``scheme='rk2'``
is the observer's RK2 step in deflection (kept for comparison; it is less accurate for
coarse sampling, docs/identification.md).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mre_control.core.backend import ARRAY
from mre_control.core.observer import turning_split

NAMES = ('k0a', 'k0b', 'c0a', 'c0b', 'alpha_a', 'alpha_b', 'A_a', 'A_b', 'beta_a', 'beta_b',
         'gamma_a', 'gamma_b')
"""The 12 parameters of Table 1, in the order of a parameter vector."""

UNITS = {'k0a': 'N/m', 'k0b': 'N/(m A)', 'c0a': 'N s/m', 'c0b': 'N s/(m A)',
         'alpha_a': '-', 'alpha_b': '1/A', 'A_a': '-', 'A_b': '1/A', 'beta_a': '1/m',
         'beta_b': '1/(m A)', 'gamma_a': '1/m', 'gamma_b': '1/(m A)'}
"""SI unit of each parameter."""

_TINY_K = 1e-9   # [1/m]: smallest |beta +- gamma| used as a divisor


@dataclass
class Packed:
    """Records packed for vectorised evaluation; arrays are ``(R, T)``, padded.

    Attributes
    ----------
    x, v, force, current : ndarray
        Deflection [m], deflection rate [m/s], measured force [N], coil current [A].
    s1, d1, s2, d2 : ndarray
        Sign (+-1) and length [m] of the two monotone pieces of the increment from
        sample k-1 to k (column 0 is zero). ``d2`` is non-zero only at a reversal.
    weight : ndarray
        Cost weight per sample: ``1 / (R N_r mean_r(F^2))`` on the samples the cost uses
        (after the warm-up), 0 elsewhere, so the cost is the mean over records of
        NRMS^2.
    lengths : ndarray of int
        Samples per record.
    current_const : ndarray or None
        ``(R,)`` currents if every record holds its current constant, else None.
    """

    x: np.ndarray
    v: np.ndarray
    force: np.ndarray
    current: np.ndarray
    s1: np.ndarray
    d1: np.ndarray
    s2: np.ndarray
    d2: np.ndarray
    weight: np.ndarray
    lengths: np.ndarray
    current_const: np.ndarray | None
    reversal_steps: np.ndarray

    @property
    def records(self) -> int:
        return int(self.x.shape[0])

    @property
    def steps(self) -> int:
        return int(self.x.shape[1])

    def subset(self, index) -> 'Packed':
        """The packed arrays of some records only (weights renormalised)."""
        idx = np.atleast_1d(np.asarray(index))
        weight = self.weight[idx] * self.records / idx.size
        return pack_arrays(self.x[idx], self.v[idx], self.force[idx], self.current[idx],
                           self.lengths[idx], weight=weight)


def pack_arrays(x, v, force, current, lengths, dt=None, warmup_mask=None,
                weight=None) -> Packed:
    """Build a :class:`Packed` from padded ``(R, T)`` arrays (see :func:`pack`)."""
    x = np.asarray(x, float)
    v = np.asarray(v, float)
    force = np.asarray(force, float)
    current = np.asarray(current, float)
    lengths = np.asarray(lengths, int)
    r, t = x.shape
    valid = np.arange(t)[None, :] < lengths[:, None]
    if dt is None:
        dt = np.ones((r, t))
    d_a = np.zeros((r, t))
    d_b = np.zeros((r, t))
    da, db = turning_split(x[:, :-1], v[:, :-1], x[:, 1:], v[:, 1:], dt[:, 1:], ARRAY)
    d_a[:, 1:] = np.where(valid[:, 1:], da, 0.0)
    d_b[:, 1:] = np.where(valid[:, 1:], db, 0.0)
    if weight is None:
        use = valid if warmup_mask is None else valid & warmup_mask
        n = use.sum(axis=1)
        mean_f2 = (np.where(use, force, 0.0) ** 2).sum(axis=1) / np.maximum(n, 1)
        scale = 1.0 / (r * np.maximum(n, 1) * np.maximum(mean_f2, 1e-300))
        weight = np.where(use, scale[:, None], 0.0)
    const = None
    if all(np.ptp(current[i, :lengths[i]]) == 0.0 for i in range(r)):
        const = current[:, 0].copy()
    reversal = np.flatnonzero(np.any(d_b != 0.0, axis=0))
    return Packed(x, v, force, current, np.where(d_a >= 0.0, 1.0, -1.0), np.abs(d_a),
                  np.where(d_b >= 0.0, 1.0, -1.0), np.abs(d_b), np.asarray(weight, float),
                  lengths, const, reversal)


def pack(records, warmup: float = 1.0) -> Packed:
    """Pack :class:`~mre_control.identify.data.Record` objects for evaluation.

    Parameters
    ----------
    records : sequence of Record
    warmup : float
        The cost ignores each record's first samples until the deflection has travelled
        ``warmup`` times its peak-to-peak range (z starts at 0, an unknown state for
        measured data; 1.0 is half a cycle of a sine). 0 uses every sample.
    """
    n = max(len(r.t) for r in records)
    r = len(records)
    x = np.zeros((r, n))
    v = np.zeros((r, n))
    force = np.zeros((r, n))
    current = np.zeros((r, n))
    dt = np.ones((r, n))
    warm = np.zeros((r, n), bool)
    lengths = np.array([len(rec.t) for rec in records])
    for i, rec in enumerate(records):
        m = len(rec.t)
        x[i, :m], v[i, :m], force[i, :m] = rec.x, rec.velocity, rec.force
        current[i, :m] = rec.current
        x[i, m:], current[i, m:] = rec.x[-1], rec.current[-1]
        dt[i, 1:m] = np.diff(rec.t)
        travel = np.concatenate([[0.0], np.cumsum(np.abs(np.diff(rec.x)))])
        warm[i, :m] = travel >= warmup * np.ptp(rec.x)
    return pack_arrays(x, v, force, current, lengths, dt, warm)


def coefficients(theta: np.ndarray, current):
    """``(k0, c0, alpha, A, beta, gamma)`` (3a)-(3f) for parameter rows ``theta`` (P, 12)
    at coil current(s) ``current`` [A], broadcast as ``theta[:, j, None] * current``."""
    th = np.asarray(theta, float)
    cur = np.asarray(current, float)
    out = []
    for j in range(0, 12, 2):
        a = th[:, j].reshape((-1,) + (1,) * cur.ndim)
        b = th[:, j + 1].reshape((-1,) + (1,) * cur.ndim)
        out.append(a + b * cur)
    return tuple(out)


def _exact_piece(w0, d, a, kp, km, zinf_p, zinf_m, inv_km):
    """Exact solution of dw/dd = A - beta w - gamma |w| over a length d >= 0 (module doc)."""
    neg = np.maximum(-w0, 0.0)
    d0 = np.log1p(neg * km / a) * inv_km
    da = np.minimum(d, d0)
    w = w0 + (w0 - zinf_m) * np.expm1(-km * da)
    return w + (w - zinf_p) * np.expm1(-kp * (d - da))


def _rk2_piece(w0, d, a, beta, gamma):
    def rate(w):
        return a - beta * w - gamma * np.abs(w)
    mid = w0 + 0.5 * d * rate(w0)
    return w0 + d * rate(mid)


def _safe(k):
    return np.where(np.abs(k) < _TINY_K, np.where(k < 0.0, -_TINY_K, _TINY_K), k)


def _integrate(th: np.ndarray, packed: Packed, scheme: str, accumulate: bool):
    """The sample loop. ``accumulate=False``: z history ``(T, P, R)``; True: the cost
    ``(P,)`` summed on the fly (no history kept)."""
    if scheme not in ('exact', 'rk2'):
        raise ValueError(f"scheme={scheme!r}: must be 'exact' or 'rk2'")
    p, r, t = th.shape[0], packed.records, packed.steps
    z = np.zeros((p, r))
    s1, d1, s2, d2 = (np.ascontiguousarray(a.T) for a in
                      (packed.s1, packed.d1, packed.s2, packed.d2))
    cur_t = np.ascontiguousarray(packed.current.T)
    const = packed.current_const is not None

    def coeffs(cur):     # of the z evolution over a period, at its mean current
        _, _, _, a, beta, gamma = coefficients(th, cur)
        kp, km = _safe(beta + gamma), _safe(beta - gamma)
        a = np.where(a > 0.0, a, 1e-300)
        return a, beta, gamma, kp, km, a / kp, a / km, 1.0 / km

    def force_coeffs(cur):     # of the force (1) at a sample, at its current
        k0, c0, alpha, _, _, _ = coefficients(th, cur)
        return alpha * k0, c0, (1.0 - alpha) * k0

    if accumulate:
        total = np.zeros((p, r))
        xt, vt, ft, wt = (np.ascontiguousarray(a.T) for a in
                          (packed.x, packed.v, packed.force, packed.weight))
        use = np.flatnonzero(np.any(wt > 0.0, axis=1))
        used = np.zeros(t, bool)
        used[use] = True
    else:
        out = np.empty((t, p, r))
        out[0] = z
    cached = coeffs(packed.current_const) if const else None
    cached_f = force_coeffs(packed.current_const) if const else None
    reversal = np.zeros(t, bool)
    reversal[packed.reversal_steps] = True
    with np.errstate(over='ignore', invalid='ignore', divide='ignore'):
        for k in range(t):
            if cached is None:
                c = coeffs(cur_t[k] if k == 0 else 0.5 * (cur_t[k - 1] + cur_t[k]))
            else:
                c = cached
            a, beta, gamma, kp, km, zp, zm, ikm = c
            if k:
                s = s1[k]
                if scheme == 'exact':
                    z = s * _exact_piece(s * z, d1[k], a, kp, km, zp, zm, ikm)
                    if reversal[k]:
                        s = s2[k]
                        z = s * _exact_piece(s * z, d2[k], a, kp, km, zp, zm, ikm)
                else:
                    z = s * _rk2_piece(s * z, d1[k], a, beta, gamma)
                    if reversal[k]:
                        s = s2[k]
                        z = s * _rk2_piece(s * z, d2[k], a, beta, gamma)
            if accumulate:
                if used[k]:
                    kx, kv, kz = cached_f if cached_f is not None else force_coeffs(cur_t[k])
                    res = kz * z
                    res += kx * xt[k]
                    res += kv * vt[k]
                    res -= ft[k]
                    res *= res
                    res *= wt[k]
                    total += res
            else:
                out[k] = z
    if accumulate:
        tot = total.sum(axis=1)
        return np.where(np.isfinite(tot), tot, np.inf)
    return out


def simulate_z(theta: np.ndarray, packed: Packed, scheme: str = 'exact') -> np.ndarray:
    """Bouc–Wen state z [m] for every candidate and record: array ``(T, P, R)``.

    z starts at 0 on every record's first sample.
    """
    return _integrate(np.atleast_2d(np.asarray(theta, float)), packed, scheme, False)


def _force_blocks(th: np.ndarray, packed: Packed, z: np.ndarray, block: int):
    """Yield ``(slice, F_model)`` with F_model ``(t, P, R)`` over blocks of samples."""
    xt, vt = packed.x.T, packed.v.T
    if packed.current_const is not None:
        k0, c0, alpha, _, _, _ = coefficients(th, packed.current_const)   # (P, R)
        kx, kz = alpha * k0, (1.0 - alpha) * k0
    for lo in range(0, packed.steps, block):
        sl = slice(lo, lo + block)
        if packed.current_const is None:
            k0, c0, alpha, _, _, _ = coefficients(th, packed.current[:, sl])  # (P, R, t)
            kx, c0, kz = (np.moveaxis(c, -1, 0) for c in (alpha * k0, c0, (1.0 - alpha) * k0))
        yield sl, kx * xt[sl, None, :] + c0 * vt[sl, None, :] + kz * z[sl]


def model_force(theta: np.ndarray, packed: Packed, scheme: str = 'exact') -> np.ndarray:
    """Modelled absorber force (1) [N] for every candidate and record: ``(P, R, T)``."""
    th = np.atleast_2d(np.asarray(theta, float))
    z = simulate_z(th, packed, scheme)                          # (T, P, R)
    out = np.empty_like(z)
    with np.errstate(invalid='ignore', over='ignore'):
        for sl, f in _force_blocks(th, packed, z, packed.steps):
            out[sl] = f
    return np.moveaxis(out, 0, -1)


def cost(theta: np.ndarray, packed: Packed, scheme: str = 'exact') -> np.ndarray:
    """Mean over records of NRMS^2 of the force, for each row of ``theta``: ``(P,)``
    (inf where the model is not finite)."""
    return _integrate(np.atleast_2d(np.asarray(theta, float)), packed, scheme, True)


def residuals(theta: np.ndarray, packed: Packed, scheme: str = 'exact') -> np.ndarray:
    """Weighted residuals ``sqrt(w) (F_model - F)`` on the samples the cost uses, one row
    per candidate: ``(P, M)``; the row's sum of squares is :func:`cost`."""
    th = np.atleast_2d(np.asarray(theta, float))
    use = packed.weight.T > 0.0                                  # (T, R)
    f = np.moveaxis(model_force(th, packed, scheme), -1, 0)     # (T, P, R)
    with np.errstate(invalid='ignore', over='ignore'):
        res = (f - packed.force.T[:, None, :]) * np.sqrt(packed.weight.T)[:, None, :]
    return np.moveaxis(res, 1, 0)[:, use]


def nrms(theta: np.ndarray, packed: Packed, scheme: str = 'exact') -> np.ndarray:
    """Normalised RMS of the force residual per record, ``rms(F_model - F) / rms(F)`` over
    the samples the cost uses: array ``(P, R)``."""
    th = np.atleast_2d(np.asarray(theta, float))
    f = model_force(th, packed, scheme)
    use = packed.weight > 0.0
    with np.errstate(invalid='ignore', over='ignore'):
        num = np.where(use, (f - packed.force) ** 2, 0.0).sum(axis=-1)
    den = np.where(use, packed.force ** 2, 0.0).sum(axis=-1)
    return np.sqrt(num / np.maximum(den, 1e-300))


def violation(theta: np.ndarray, i_max: float) -> np.ndarray:
    """How far each row of ``theta`` is from what PlantParams accepts: ``(P,)``, 0 when
    admissible. Checked at I = 0 and I = i_max (every coefficient is affine):
    k0 > 0, c0 >= 0, 0 < alpha < 1, A > 0, beta + gamma >= 0, beta >= |gamma|."""
    th = np.atleast_2d(np.asarray(theta, float))
    total = np.zeros(th.shape[0])
    for cur in (0.0, i_max):
        k0, c0, alpha, a, beta, gamma = (c[:, 0] for c in coefficients(th, np.array([cur])))
        scale_k = np.maximum(np.abs(th[:, 0]), 1.0)
        scale_b = np.maximum(np.abs(th[:, 8]), 1.0)
        total += np.maximum(1e-9 * scale_k - k0, 0.0) / scale_k
        total += np.maximum(-c0, 0.0) / np.maximum(np.abs(th[:, 2]), 1.0)
        total += np.maximum(1e-6 - alpha, 0.0) + np.maximum(alpha - (1.0 - 1e-6), 0.0)
        total += np.maximum(1e-9 - a, 0.0)
        total += np.maximum(np.abs(gamma) - beta, 0.0) / scale_b
    return total
