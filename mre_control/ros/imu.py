"""What an incoming sensor_msgs/Imu says about the noise of its vertical acceleration.

The message's own documentation (sensor_msgs/msg/Imu.msg, the convention REP 145 refers
to): a covariance of all zeros means "covariance unknown" (assume one); ``-1`` in
element 0 means the message has no estimate of that quantity at all ("disregard the
associated estimate"). The suite reads ``linear_acceleration.z``, whose variance is
element 8 of the row-major ``linear_acceleration_covariance``.
"""
from __future__ import annotations

import math
from typing import Sequence

GIVEN, UNKNOWN, NOT_PROVIDED, BAD = 'given', 'unknown', 'not_provided', 'bad'
"""How :func:`z_variance` read a covariance."""


def z_variance(covariance: Sequence[float]) -> tuple[float | None, str]:
    """The variance [(m/s²)²] of ``linear_acceleration.z`` from an Imu's
    ``linear_acceleration_covariance`` and how it was read.

    Returns ``(variance, GIVEN)`` for a usable element 8 (finite, not negative);
    ``(None, UNKNOWN)`` for all nine zero (the caller assumes its own);
    ``(None, NOT_PROVIDED)`` for ``-1`` in element 0 (the message holds no linear
    acceleration: its reading must not be used); ``(None, BAD)`` for element 0 or 8
    negative (other than that flag), any element not finite, or not nine numbers.
    """
    try:
        cov = [float(c) for c in covariance]
    except (TypeError, ValueError):
        return None, BAD
    if len(cov) != 9:
        return None, BAD
    if cov[0] == -1.0:
        return None, NOT_PROVIDED
    if not all(math.isfinite(c) for c in cov) or cov[0] < 0.0 or cov[8] < 0.0:
        return None, BAD
    if not any(cov):
        return None, UNKNOWN
    return cov[8], GIVEN
