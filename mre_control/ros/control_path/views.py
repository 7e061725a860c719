"""What the handlers read from the native transport: the fields of the message, from
its tuples (the attributes of the rclpy message they stand for)."""
from __future__ import annotations

from typing import Any, Callable


class _Time:
    __slots__ = ('sec', 'nanosec')

    def __init__(self, ns: int) -> None:
        self.sec, self.nanosec = divmod(ns, 1_000_000_000)


class _Header:
    __slots__ = ('stamp',)

    def __init__(self, ns: int) -> None:
        self.stamp = _Time(ns)


class JointStateView:
    """A taken JointState: ``header.stamp``, ``name`` (list), ``position``, ``velocity``,
    ``effort`` (tuples)."""
    __slots__ = ('header', 'name', 'position', 'velocity', 'effort')

    def __init__(self, t: tuple) -> None:
        self.header = _Header(t[0])
        self.name = list(t[1])
        self.position, self.velocity, self.effort = t[2], t[3], t[4]


class _Vector3:
    __slots__ = ('x', 'y', 'z')

    def __init__(self, x: float, y: float, z: float) -> None:
        self.x, self.y, self.z = x, y, z


class _Wrench:
    __slots__ = ('force', 'torque')

    def __init__(self, t: tuple) -> None:
        self.force = _Vector3(t[1], t[2], t[3])
        self.torque = _Vector3(t[4], t[5], t[6])


class WrenchStampedView:
    """A taken WrenchStamped: ``header.stamp``, ``wrench.force``, ``wrench.torque``."""
    __slots__ = ('header', 'wrench')

    def __init__(self, t: tuple) -> None:
        self.header = _Header(t[0])
        self.wrench = _Wrench(t)


class ImuView:
    """A taken Imu: ``header.stamp``, ``linear_acceleration`` and its covariance (what
    the native reader takes of it; orientation and angular velocity are not read)."""
    __slots__ = ('header', 'linear_acceleration', 'linear_acceleration_covariance')

    def __init__(self, t: tuple) -> None:
        self.header = _Header(t[0])
        self.linear_acceleration = _Vector3(t[1], t[2], t[3])
        self.linear_acceleration_covariance = t[4]


def _as_is(data: Any) -> Any:
    return data


VIEWS: dict[str, Callable[[Any], Any]] = {'joint_state': JointStateView,
                                          'wrench': WrenchStampedView, 'imu': ImuView,
                                          'serialized': _as_is}
"""What a handler gets for each kind of reader (serialized: the CDR bytes, as from
rclpy's ``raw=True``)."""
