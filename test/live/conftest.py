"""Live view tests: an rclpy Context and executor per test (the ``Ros`` helper of
test/conftest.py, as test/nodes), a free TCP port for each WebSocket server, and a pump
that spins the executor while a Foxglove client reads (one thread: the server runs on the
SDK's own threads)."""
from __future__ import annotations

import socket
from typing import Any

import pytest


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return int(s.getsockname()[1])


@pytest.fixture
def free_port():
    """A function returning a TCP port that is free now."""
    return _free_port


@pytest.fixture
def ros(ros_env, make_ros):
    """The test's :class:`Ros` (test/conftest.py), closed at teardown; its short spin
    period lets ``spin_for(..., also=pump)`` pump a WebSocket client often."""
    return make_ros(spin_period=0.005)


@pytest.fixture
def bridge(ros):
    """A live_bridge node on a free port in the test's context."""
    from rclpy.parameter import Parameter

    from mre_control.nodes.live_bridge import LiveBridgeNode

    def make(**params: Any) -> Any:
        overrides = [Parameter('port', value=_free_port())]
        overrides += [Parameter(k, value=v) for k, v in params.items()]
        return ros.add(LiveBridgeNode(context=ros.context, parameter_overrides=overrides))
    return make

