"""Which transport a node's control path takes (``$MRE_TRANSPORT``: rclpy or native),
and the message types the native one carries."""
from __future__ import annotations

import os
from typing import Mapping

from geometry_msgs.msg import WrenchStamped
from sensor_msgs.msg import Imu, JointState

TRANSPORT_ENV = 'MRE_TRANSPORT'
TRANSPORTS = ('rclpy', 'native')
KINDS = {JointState: 'joint_state', WrenchStamped: 'wrench', Imu: 'imu'}
"""The message types the native transport takes, by its name for them (of an Imu: the
stamp, the linear acceleration and its covariance)."""
OUTLET_KINDS = dict(KINDS)
"""... and the ones it publishes."""


def transport_from_env(environ: Mapping[str, str] = os.environ) -> str:
    """``$MRE_TRANSPORT``: ``rclpy`` or ``native``; unset or empty: ``native`` where
    the extension is built, else ``rclpy``. ValueError if invalid, or for ``native``
    when the extension is not built here (with the reason)."""
    from mre_control.native import NativeUnavailable, available, load
    kind = environ.get(TRANSPORT_ENV, '').strip()
    if not kind:
        return 'native' if available('fastpath') else 'rclpy'
    if kind not in TRANSPORTS:
        raise ValueError(f'{TRANSPORT_ENV}={kind!r} is invalid: must be one of '
                         f'{", ".join(TRANSPORTS)} (unset: native where built)')
    if kind == 'native':
        try:
            load('fastpath')
        except NativeUnavailable as exc:
            raise ValueError(f'{TRANSPORT_ENV}=native: {exc}') from None
    return kind
