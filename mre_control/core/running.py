"""The metrics of :func:`mre_control.core.metrics.run_metrics`, kept as running figures
over a run that arrives a block of samples at a time: memory does not grow with the
run's length.

RMS values come from running sums of squares, peaks from running maxima. The settling
time needs the whole run (the band is a fraction of the final peak), so it is kept as
the staircase of suffix maxima of ``|xs|``: the samples larger than every later one.
The last sample outside any band is the newest step above that band, whatever the
band turns out to be. Samples at or below the band's ``floor`` can never be outside it
and are not kept; for a response that settles or a stationary road the staircase holds
a handful of steps (its expected length grows with the logarithm of the run).
"""
from __future__ import annotations

import math
from typing import Mapping

import numpy as np

from mre_control.core.metrics import SETTLE_BAND, SETTLE_FLOOR, SETTLE_HOLD

RMS_COLUMNS = {'rms_acc_s': 'acc_s', 'rms_xs': 'xs', 'rms_force': 'force_cmd',
               'rms_current': 'current'}
"""Metric -> the column whose RMS it is."""
PEAK_COLUMNS = {'peak_acc_s': 'acc_s', 'peak_xs': 'xs', 'peak_deflection': 'deflection',
                'peak_force': 'force_cmd'}
"""Metric -> the column whose peak |value| it is (deflection = xs - xu)."""
METRIC_ORDER = ('rms_acc_s', 'peak_acc_s', 'rms_xs', 'peak_xs', 'peak_deflection',
                'rms_force', 'peak_force', 'rms_current', 'settling_time')
"""The keys of :func:`~mre_control.core.metrics.run_metrics`, in its order."""


class RunningMetrics:
    """``run_metrics`` of every block given to :meth:`add` so far, in time order.

    Parameters
    ----------
    band : float
        Settling band as a fraction of the peak ``|xs|`` [-] (as ``settling_time``).
    floor : float
        Smallest settling band [m].
    hold : float
        Time |xs| must stay inside the band up to the end to count as settled [s].
    """

    def __init__(self, band: float = SETTLE_BAND, floor: float = SETTLE_FLOOR,
                 hold: float = SETTLE_HOLD):
        self.band, self.floor, self.hold = float(band), float(floor), float(hold)
        self.samples = 0
        self._sq = {c: 0.0 for c in set(RMS_COLUMNS.values())}
        self._peak = {c: 0.0 for c in set(PEAK_COLUMNS.values())}
        self._steps_a: list[float] = []     # suffix maxima of |xs| [m], decreasing
        self._steps_next: list[float] = []  # the time of the sample after each [s]
        self._first_t = math.nan
        self._last_t = math.nan

    def add(self, columns: Mapping[str, np.ndarray]) -> None:
        """Take the next samples: arrays ``t`` [s], ``xs``, ``xu`` [m], ``acc_s``
        [m/s^2], ``force_cmd`` [N], ``current`` [A] of equal length."""
        t = np.asarray(columns['t'], float)
        n = t.shape[0]
        if n == 0:
            return
        xs = np.asarray(columns['xs'], float)
        values = {'deflection': xs - np.asarray(columns['xu'], float)}
        for c in self._sq.keys() | self._peak.keys():
            if c != 'deflection':
                values[c] = np.asarray(columns[c], float)
        for c in self._sq:
            v = values[c]
            self._sq[c] += float(np.dot(v, v))
        for c in self._peak:
            self._peak[c] = max(self._peak[c], float(np.max(np.abs(values[c]))))
        if self.samples == 0:
            self._first_t = float(t[0])
        self.samples += n
        self._last_t = float(t[-1])
        self._settling(t, np.abs(xs))

    def _settling(self, t: np.ndarray, a: np.ndarray) -> None:
        steps_a, steps_next = self._steps_a, self._steps_next
        if steps_next and math.isnan(steps_next[-1]):
            steps_next[-1] = float(t[0])      # the previous block's last sample's next
        # Only the block's own suffix maxima can be steps: a sample with a larger one
        # after it in the block is beaten by that one.
        suffix = np.maximum.accumulate(a[::-1])[::-1]
        later = np.append(suffix[1:], -math.inf)
        keep = np.nonzero((a > later) & (a > self.floor))[0]
        if keep.size == 0:
            return
        top = float(a[keep[0]])
        while steps_a and steps_a[-1] <= top:     # beaten by a later sample
            steps_a.pop()
            steps_next.pop()
        nxt = np.append(t[1:], math.nan)
        steps_a.extend(a[keep].tolist())
        steps_next.extend(nxt[keep].tolist())

    @property
    def peak_abs_xs(self) -> float:
        """The largest ``|xs|`` so far [m]."""
        return self._peak['xs']

    def result(self) -> dict[str, float]:
        """The metrics so far (NaN without samples), keyed as ``run_metrics``."""
        n = self.samples
        if n == 0:
            return {k: math.nan for k in METRIC_ORDER}
        out = {k: math.sqrt(self._sq[c] / n) for k, c in RMS_COLUMNS.items()}
        out.update({k: self._peak[c] for k, c in PEAK_COLUMNS.items()})
        limit = max(self.band * self._peak['xs'], self.floor)
        settled = self._first_t          # no sample ever outside the band
        for a, nxt in zip(reversed(self._steps_a), reversed(self._steps_next)):
            if a > limit:                # the newest sample outside the band
                settled = nxt
                break
        # (a last sample outside the band has no next: NaN, not settled)
        out['settling_time'] = (settled if self._last_t - settled >= self.hold
                                else math.nan)
        return {k: out[k] for k in METRIC_ORDER}
