"""The Imu covariance convention of sensor_msgs/msg/Imu.msg, as the estimator reads it."""
import math

import pytest

from mre_control.ros.imu import BAD, GIVEN, NOT_PROVIDED, UNKNOWN, z_variance


def _cov(**entries):
    cov = [0.0] * 9
    for index, value in entries.items():
        cov[int(index[1:])] = value
    return cov


@pytest.mark.parametrize('cov, want', [
    (_cov(e8=2.5e-5), (2.5e-5, GIVEN)),                    # the z variance, row-major [2][2]
    (_cov(e0=1e-3, e4=1e-3, e8=4e-4), (4e-4, GIVEN)),       # a full diagonal: z is [8]
    (_cov(e0=1e-3), (0.0, GIVEN)),                          # z exact, x not: given, 0
    ([0.0] * 9, (None, UNKNOWN)),                            # all zeros: "covariance unknown"
    (_cov(e0=-1.0), (None, NOT_PROVIDED)),                   # -1 in [0]: no such estimate
    (_cov(e0=-1.0, e8=3e-4), (None, NOT_PROVIDED)),          # the flag wins
    (_cov(e8=-3e-4), (None, BAD)),
    (_cov(e0=-2.0, e8=3e-4), (None, BAD)),                   # negative, not the flag
    (_cov(e8=math.nan), (None, BAD)),
    (_cov(e3=math.inf, e8=3e-4), (None, BAD)),
    ([1e-4] * 8, (None, BAD)),                               # not a 3x3 matrix
    (None, (None, BAD)),
])
def test_z_variance_reads_the_message_convention(cov, want):
    assert z_variance(cov) == want
