"""Ride and effort metrics of a run, from its time series (SI units)."""
from __future__ import annotations

import math
from typing import Mapping

import numpy as np

METRIC_UNITS = {
    'rms_acc_s': 'm/s^2', 'peak_acc_s': 'm/s^2', 'rms_xs': 'm', 'peak_xs': 'm',
    'peak_deflection': 'm', 'rms_force': 'N', 'peak_force': 'N', 'rms_current': 'A',
    'settling_time': 's',
}


def rms(x: np.ndarray) -> float:
    """Root mean square."""
    x = np.asarray(x, float)
    return float(np.sqrt(np.mean(x * x))) if x.size else math.nan


def settling_time(t: np.ndarray, xs: np.ndarray, band: float = 0.05,
                  floor: float = 1e-4) -> float:
    """Time [s] after which |xs| stays within ``max(band * peak|xs|, floor)`` for good.

    NaN when the response never settles before the end of the record.
    """
    a = np.abs(np.asarray(xs, float))
    if a.size == 0:
        return math.nan
    limit = max(band * float(a.max()), floor)
    outside = np.nonzero(a > limit)[0]
    if outside.size == 0:
        return float(t[0])
    last = int(outside[-1])
    return float(t[last + 1]) if last + 1 < a.size else math.nan


def run_metrics(columns: Mapping[str, np.ndarray]) -> dict[str, float]:
    """Metrics of one run: RMS/peak sprung acceleration and displacement, peak absorber
    deflection, RMS/peak force command, RMS current, settling time of xs."""
    xs = columns['xs']
    defl = np.asarray(xs) - np.asarray(columns['xu'])
    return {
        'rms_acc_s': rms(columns['acc_s']),
        'peak_acc_s': float(np.max(np.abs(columns['acc_s']))),
        'rms_xs': rms(xs),
        'peak_xs': float(np.max(np.abs(xs))),
        'peak_deflection': float(np.max(np.abs(defl))),
        'rms_force': rms(columns['force_cmd']),
        'peak_force': float(np.max(np.abs(columns['force_cmd']))),
        'rms_current': rms(columns['current']),
        'settling_time': settling_time(columns['t'], xs),
    }
