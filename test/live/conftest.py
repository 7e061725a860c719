"""Live view tests: an rclpy Context and executor per test (as test/nodes), a free TCP
port for each WebSocket server, and a pump that spins the executor while a Foxglove
client reads (one thread: the server runs on the SDK's own threads)."""
from __future__ import annotations

import os
import socket
import time
from typing import Any, Callable

import pytest


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return int(s.getsockname()[1])


@pytest.fixture
def free_port():
    """A function returning a TCP port that is free now."""
    return _free_port


class Ros:
    """A private Context, its executor (the suite's) and the nodes added to it."""

    def __init__(self) -> None:
        import rclpy
        from rclpy.context import Context

        from mre_control.nodes.common import make_executor
        self.context = Context()
        rclpy.init(context=self.context)
        self.executor = make_executor(self.context)
        self.nodes: list[Any] = []

    def add(self, node: Any) -> Any:
        self.executor.add_node(node)
        self.nodes.append(node)
        return node

    def node(self, name: str) -> Any:
        import rclpy
        return self.add(rclpy.create_node(name, context=self.context))

    def spin_until(self, predicate: Callable[[], bool], timeout: float = 10.0,
                   also: Callable[[], None] | None = None) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            self.executor.spin_once(timeout_sec=0.005)
            if also is not None:
                also()
        return bool(predicate())

    def spin_for(self, seconds: float, also: Callable[[], None] | None = None) -> None:
        self.spin_until(lambda: False, seconds, also)

    def close(self) -> None:
        import rclpy
        for node in self.nodes:
            self.executor.remove_node(node)
        self.executor.shutdown()
        for node in self.nodes:
            node.destroy_node()
        rclpy.try_shutdown(context=self.context)


@pytest.fixture
def ros(ros_env):
    pytest.importorskip('rclpy')
    r = Ros()
    try:
        yield r
    finally:
        r.close()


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


@pytest.fixture(scope='session')
def ros_env(tmp_path_factory) -> dict[str, str]:
    env = dict(os.environ)
    env.setdefault('ROS_DOMAIN_ID', str(100 + os.getpid() % 101))
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    env.setdefault('ROS_LOG_DIR', str(tmp_path_factory.mktemp('ros_log')))
    env['PYTHONUNBUFFERED'] = '1'
    for key in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_LOG_DIR'):
        os.environ[key] = env[key]       # this process's rclpy uses them too
    return env
