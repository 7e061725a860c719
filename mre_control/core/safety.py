"""Guards that keep bad input and numerical trouble out of the control state.

* :class:`SampleGate`: accepts a stamped sample only if it is finite, of the right shape,
  newer than the last accepted one and not far in the future; counts every rejection by
  reason (the nodes report the counts on /diagnostics).
* :func:`state_is_healthy`: the controller memory is finite and within bounds.
* :class:`CurrentGuard`: the driver's last line of defence: clamp to [0, i_max], an
  optional slew-rate limit, and a watchdog that commands the fail-safe current when
  valid force commands stop arriving.
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
import math
from typing import Sequence

from .errors import require, require_finite

REJECT_REASONS = ('non_finite', 'shape', 'stale', 'duplicate', 'future')


class SampleGate:
    """Admission control for a stream of stamped samples.

    Parameters
    ----------
    length : int
        Expected number of values.
    max_future : float
        Largest allowed lead of a stamp over the receiver's clock [s].
    """

    def __init__(self, length: int, max_future: float = 1.0):
        self.length = length
        self.max_future_ns = round(max_future * 1e9)
        self.last_ns: int | None = None
        self.rejected: Counter[str] = Counter()
        self.accepted = 0

    def check(self, stamp_ns: int, values: Sequence[float], now_ns: int | None = None) -> str:
        """Return '' if the sample is admissible (and remember its stamp), else the reason."""
        reason = ''
        if len(values) != self.length:
            reason = 'shape'
        elif not all(math.isfinite(v) for v in values):
            reason = 'non_finite'
        elif self.last_ns is not None and stamp_ns == self.last_ns:
            reason = 'duplicate'
        elif self.last_ns is not None and stamp_ns < self.last_ns:
            reason = 'stale'
        elif now_ns is not None and stamp_ns - now_ns > self.max_future_ns:
            reason = 'future'
        if reason:
            self.rejected[reason] += 1
        else:
            self.last_ns = stamp_ns
            self.accepted += 1
        return reason

    def reset(self) -> None:
        """Forget the last stamp (e.g. when the source restarts)."""
        self.last_ns = None


def state_is_healthy(values: Sequence[float], limit: float) -> bool:
    """True if every value is finite and within ``±limit``."""
    return all(math.isfinite(v) and abs(v) <= limit for v in values)


@dataclass(frozen=True)
class CurrentGuardParams:
    """Driver safety settings.

    Attributes
    ----------
    i_max : float
        Physical current limit [A].
    slew_rate : float
        Largest current change per second [A/s]; 0 disables the limit.
    watchdog_timeout : float
        Time without a valid command after which the fail-safe current is commanded [s].
    failsafe_current : float
        Current commanded by the watchdog and on shutdown [A]. 0 A (coil off) is the
        default: the MRE then has its softest passive characteristic, which is stable
        (passive), needs no power, and is what the absorber does if the supply fails.
    """

    i_max: float = 4.0
    slew_rate: float = 0.0
    watchdog_timeout: float = 0.005
    failsafe_current: float = 0.0

    def __post_init__(self) -> None:
        for name in ('i_max', 'slew_rate', 'watchdog_timeout', 'failsafe_current'):
            require_finite(name, getattr(self, name))
        require(self.i_max > 0.0, 'i_max', self.i_max, '> 0 A')
        require(self.slew_rate >= 0.0, 'slew_rate', self.slew_rate, '>= 0 A/s (0: off)')
        require(self.watchdog_timeout > 0.0, 'watchdog_timeout', self.watchdog_timeout,
                '> 0 s')
        require(0.0 <= self.failsafe_current <= self.i_max, 'failsafe_current',
                self.failsafe_current, f'in [0, i_max={self.i_max}] A')


class CurrentGuard:
    """Clamp, slew-limit and watchdog for the coil current (pure logic, no clock of its own).

    Times are in seconds on any monotonic clock the caller uses consistently. ``now`` is
    the time the guard starts at; without it, a slew-limited guard holds its initial
    current on the first command (it cannot know how much time has passed). A non-finite
    initial ``current`` is taken as the fail-safe current, as a non-finite request is.
    """

    def __init__(self, params: CurrentGuardParams, current: float = 0.0,
                 now: float | None = None):
        self.params = params
        self.current = (min(max(current, 0.0), params.i_max) if math.isfinite(current)
                        else params.failsafe_current)
        self.last_valid_time: float | None = None
        self.last_time: float | None = now
        self.tripped = False
        self.trips = 0

    def _limit(self, target: float, now: float) -> float:
        p = self.params
        target = min(max(target, 0.0), p.i_max) if math.isfinite(target) else p.failsafe_current
        if p.slew_rate > 0.0:
            elapsed = 0.0 if self.last_time is None else max(now - self.last_time, 0.0)
            step = p.slew_rate * elapsed
            target = min(max(target, self.current - step), self.current + step)
        self.last_time = now
        self.current = target
        return target

    def command(self, requested: float, now: float) -> float:
        """A valid command arrived at ``now``: return the current to apply [A]."""
        self.last_valid_time = now
        self.tripped = False
        return self._limit(requested, now)

    def poll(self, now: float) -> float | None:
        """Watchdog check at ``now``: the fail-safe current if it (re)trips, else None."""
        last = self.last_valid_time
        if last is None or now - last < self.params.watchdog_timeout:
            return None
        if not self.tripped:
            self.tripped = True
            self.trips += 1
        return self._limit(self.params.failsafe_current, now)

    def failsafe(self, now: float) -> float:
        """Command the fail-safe current immediately (shutdown), ignoring the slew limit."""
        self.current = self.params.failsafe_current
        self.last_time = now
        return self.current
