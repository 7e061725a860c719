"""Ride comfort after ISO 2631-1:1997: the W_k frequency weighting of vertical
acceleration, the weighted rms, the vibration dose value, the MTVV and the crest factor.

The weighting is the product of the standard's analog transfer functions (ISO 2631-1
Annex A; the parameters are those of ISO 8041), with ``s = j 2 pi f``:

- band limiting, 2nd-order Butterworth high pass at f1 and low pass at f2
  (Q1 = Q2 = 1/sqrt 2): ``s^2 / (s^2 + s w1/Q1 + w1^2)`` and ``w2^2 / (s^2 + s w2/Q2 + w2^2)``;
- acceleration-velocity transition: ``(1 + s/w3) / (1 + s/(Q4 w4) + s^2/w4^2)``;
- upward step: ``(w5/w6)^2 (1 + s/(Q5 w5) + s^2/w5^2) / (1 + s/(Q6 w6) + s^2/w6^2)``
  ``= (s^2 + s w5/Q5 + w5^2) / (s^2 + s w6/Q6 + w6^2)``.

W_k: f1 = 0.4 Hz, f2 = 100 Hz, f3 = f4 = 12.5 Hz, Q4 = 0.63, f5 = 2.37 Hz, Q5 = 0.91,
f6 = 3.35 Hz, Q6 = 0.91, gain K = 1. The upward step needs f6 > f5: with f5 = f6 and
Q5 = Q6 it would be the identity and W_k would be about 2 (+6 dB) too high below 2 Hz
(the tabulated 0.482 at 1 Hz is ``(2.37/3.35)^2 = 0.50`` times the other factors).

Discretisation. Two ways are offered and compared (:func:`weight`'s ``method``):

``'fft'`` (the default)
    The record, zero-padded long enough for the slowest pole to decay by 10^6 (7.8 s
    for W_k's 0.4 Hz high pass), is multiplied in the frequency domain by the exact
    analog response at every FFT bin. The result is the causal analog filter started at
    rest acting on the samples: no frequency warping at any sample rate, one FFT per run
    (the same bits whatever batch the run is in), cost O(n log n). Its gain at a
    one-third-octave centre frequency is the analog gain to rounding, so it meets the
    tabulated values whatever the rate.
``'bilinear'``
    Each second-order section is discretised by the bilinear transform with every corner
    frequency prewarped, ``w -> (2/dt) tan(w dt/2)``, and run as a recursive filter
    (:func:`weighting_sos`): what a streaming (live) meter must use. Between the
    corners the gain is warped: its largest deviation from the analog gain over the
    one-third octaves 0.5-80 Hz is 1.4 % at a 1 kHz rate, 5.7 % at 500 Hz and 26 % at
    250 Hz, always at 80 Hz, where the 100 Hz low pass is compressed towards Nyquist.
    It needs f2 < fs/2 (a rate above 200 Hz for W_k).

The project's runs are recorded offline at 1 kHz or less, so ``'fft'`` is the default:
it is exact at every rate, including rates at which the bilinear filter cannot be
built, and no slower on a batch.

Series are ``(samples,)`` or ``(samples, runs)`` (time along axis 0), see
:mod:`mre_control.core.series`.
"""
from __future__ import annotations

from dataclasses import dataclass, fields
import functools
import math
from types import ModuleType

import numpy as np

from .errors import ParameterError, require, require_finite
from .series import per_run, series, time_step

WEIGHTING_METHODS = ('fft', 'bilinear')


@dataclass(frozen=True)
class Weighting:
    """Parameters of an ISO 2631-1 / ISO 8041 frequency weighting (finite corners).

    Attributes
    ----------
    f1, f2 : float
        High-pass and low-pass band-limiting corners [Hz].
    q1, q2 : float
        Their quality factors [-] (1/sqrt 2: Butterworth).
    f3, f4 : float
        Acceleration-velocity transition: zero [Hz] and pole pair [Hz].
    q4 : float
        Quality factor of the transition's pole pair [-].
    f5, f6 : float
        Upward step: zero pair [Hz] and pole pair [Hz].
    q5, q6 : float
        Quality factors of the upward step's zero and pole pairs [-].
    gain : float
        Overall gain K [-].
    """

    f1: float = 0.4
    f2: float = 100.0
    q1: float = 1.0 / math.sqrt(2.0)
    q2: float = 1.0 / math.sqrt(2.0)
    f3: float = 12.5
    f4: float = 12.5
    q4: float = 0.63
    f5: float = 2.37
    f6: float = 3.35
    q5: float = 0.91
    q6: float = 0.91
    gain: float = 1.0

    def __post_init__(self) -> None:
        for f in fields(self):
            require_finite(f.name, getattr(self, f.name))
            require(getattr(self, f.name) > 0.0, f.name, getattr(self, f.name), '> 0')
        require(self.f1 < self.f2, 'f1', self.f1, f'< f2 = {self.f2} Hz')

    def sections(self) -> list[tuple[tuple[float, ...], tuple[float, ...]]]:
        """The four analog sections ``(b, a)`` in descending powers of s, [rad/s] units."""
        w1, w2, w3, w4, w5, w6 = (2.0 * math.pi * f for f in
                                  (self.f1, self.f2, self.f3, self.f4, self.f5, self.f6))
        return [
            ((1.0, 0.0, 0.0), (1.0, w1 / self.q1, w1 * w1)),
            ((0.0, 0.0, w2 * w2), (1.0, w2 / self.q2, w2 * w2)),
            ((0.0, w4 * w4 / w3, w4 * w4), (1.0, w4 / self.q4, w4 * w4)),
            ((1.0, w5 / self.q5, w5 * w5), (1.0, w6 / self.q6, w6 * w6)),
        ]

    def settle_time(self, decay: float = 1e-6) -> float:
        """Time [s] in which the slowest pole pair of the weighting decays by ``decay``."""
        slowest = min(2.0 * math.pi * f / (2.0 * q) for f, q in
                      ((self.f1, self.q1), (self.f2, self.q2), (self.f4, self.q4),
                       (self.f6, self.q6)))
        return math.log(1.0 / decay) / slowest


WK = Weighting()
"""W_k, vertical whole-body vibration (ISO 2631-1 Table A.2 / ISO 8041)."""


def weighting_response(frequency: np.ndarray | float, weighting: Weighting = WK) -> np.ndarray:
    """Complex analog response of the weighting at ``frequency`` [Hz] (any shape)."""
    s = 2j * math.pi * np.asarray(frequency, dtype=float)
    h = np.full(s.shape, weighting.gain, dtype=complex)
    for b, a in weighting.sections():
        h = h * np.polyval(b, s) / np.polyval(a, s)
    return h


def weighting_sos(dt: float, weighting: Weighting = WK) -> np.ndarray:
    """Second-order sections ``(4, 6)`` of the bilinear-transformed weighting at sample
    period ``dt`` [s], every corner prewarped (for ``scipy.signal.sosfilt``)."""
    dt = time_step(dt)
    nyquist = 0.5 / dt
    top = max(weighting.f1, weighting.f2, weighting.f3, weighting.f4, weighting.f5,
              weighting.f6)
    require(top < nyquist, 'dt', dt, f'a sample rate above {2.0 * top:g} Hz (2 x the highest '
            f'corner of the weighting) for the bilinear method')
    warped = Weighting(**{f.name: getattr(weighting, f.name) for f in fields(weighting)
                          if not f.name.startswith('f')},
                       **{f.name: math.tan(math.pi * getattr(weighting, f.name) * dt)
                          / (math.pi * dt) for f in fields(weighting) if f.name.startswith('f')})
    from scipy import signal  # imported where used: see _scipy_fft
    rows = []
    for b, a in warped.sections():
        bz, az = signal.bilinear(b, a, fs=1.0 / dt)
        rows.append(np.concatenate([np.pad(bz, (3 - len(bz), 0)), az]))
    sos = np.array(rows)
    sos[0, :3] *= weighting.gain
    return sos


def _scipy_fft() -> ModuleType:
    """scipy.fft, imported on first use: importing scipy takes about a second, and the
    plant node and every ``mre`` command import this module (through mre_sim.simulation)
    without weighting anything."""
    from scipy import fft
    return fft


@functools.lru_cache(maxsize=16)
def _bin_response(length: int, dt: float, weighting: Weighting) -> np.ndarray:
    """The weighting at the bins of a real FFT of ``length`` samples every ``dt`` [s]
    (kept: a batch study asks for the same bins for every run of a configuration)."""
    h = weighting_response(_scipy_fft().rfftfreq(length, dt), weighting)
    h.setflags(write=False)
    return h


def weight(acc: np.ndarray, dt: float, weighting: Weighting = WK,
           method: str = 'fft') -> np.ndarray:
    """Frequency-weighted acceleration a_w [m/s^2] of ``acc`` [m/s^2], filter at rest at
    the first sample; ``method`` 'fft' or 'bilinear' (see the module doc)."""
    a = series('acc', acc)
    dt = time_step(dt)
    if method == 'bilinear':
        from scipy import signal
        return signal.sosfilt(weighting_sos(dt, weighting), a, axis=0)
    if method != 'fft':
        raise ParameterError('method', method, f'one of {WEIGHTING_METHODS}')
    sp_fft = _scipy_fft()
    n = a.shape[0]
    length = sp_fft.next_fast_len(n + math.ceil(weighting.settle_time() / dt), real=True)
    h = _bin_response(length, dt, weighting)
    if a.ndim == 1:
        return sp_fft.irfft(sp_fft.rfft(a, length) * h, length)[:n]
    # One transform per run: a batched FFT groups runs into SIMD lanes and rounds
    # differently, so a run's metrics would depend on the batch it landed in.
    out = np.empty_like(a)
    for j in range(a.shape[1]):
        out[:, j] = sp_fft.irfft(sp_fft.rfft(a[:, j], length) * h, length)[:n]
    return out


def weighted_rms(a_w: np.ndarray) -> float | np.ndarray:
    """rms [m/s^2] of an already weighted acceleration ``a_w`` [m/s^2] over the record."""
    a = series('a_w', a_w)
    return per_run(np.sqrt(np.mean(a * a, axis=0)))


def vdv(a_w: np.ndarray, dt: float) -> float | np.ndarray:
    """Vibration dose value ``(integral a_w^4 dt)^(1/4)`` [m/s^1.75] (ISO 2631-1 6.3.2).

    The integral is the sum over samples times ``dt``: exact for samples held over
    their period, and the rectangle rule otherwise.
    """
    a = series('a_w', a_w)
    square = a * a                  # a * a twice: a float power a ** 4 is ~10x slower
    return per_run((np.sum(square * square, axis=0) * time_step(dt)) ** 0.25)


def crest_factor(a_w: np.ndarray) -> float | np.ndarray:
    """Peak over rms of the weighted acceleration [-] (ISO 2631-1 6.2.1); NaN when
    ``a_w`` is zero throughout (no vibration has no crest)."""
    a = series('a_w', a_w)
    r = np.sqrt(np.mean(a * a, axis=0))
    peak = np.max(np.abs(a), axis=0)
    with np.errstate(invalid='ignore', divide='ignore'):
        return per_run(np.where(r > 0.0, peak / np.where(r > 0.0, r, 1.0), math.nan))


def mtvv(a_w: np.ndarray, dt: float, tau: float = 1.0) -> float | np.ndarray:
    """Maximum transient vibration value [m/s^2]: the largest running rms over windows
    of ``tau`` [s] (linear integration, ISO 2631-1 6.3.1); the whole-record rms when the
    record is shorter than ``tau``."""
    a = series('a_w', a_w)
    dt = time_step(dt)
    require(math.isfinite(tau) and tau > 0.0, 'tau', tau, 'a finite window > 0 s')
    width = max(1, int(round(tau / dt)))
    if width >= a.shape[0]:
        return weighted_rms(a)
    energy = np.concatenate([np.zeros((1,) + a.shape[1:]), np.cumsum(a * a, axis=0)])
    running = (energy[width:] - energy[:-width]) / width
    return per_run(np.sqrt(np.max(np.maximum(running, 0.0), axis=0)))


def comfort_metrics(acc: np.ndarray, dt: float, method: str = 'fft') -> dict[str, object]:
    """W_k-weighted rms, peak, VDV, MTVV and crest factor of a sprung-mass acceleration
    ``acc`` [m/s^2] sampled every ``dt`` [s] (keys as in :data:`field.METRIC_UNITS`)."""
    a_w = weight(acc, dt, WK, method)
    return {
        'rms_acc_w': weighted_rms(a_w),
        'peak_acc_w': per_run(np.max(np.abs(a_w), axis=0)),
        'vdv': vdv(a_w, dt),
        'mtvv': mtvv(a_w, dt),
        'crest_factor': crest_factor(a_w),
    }
