"""In-process node tests: every test owns an rclpy Context and an executor.

The suite's executor (EventsExecutor) is what the tests spin; they publish inputs and
``spin_once`` in a bounded loop until the expected output arrives.
"""
from __future__ import annotations

import time
from typing import Any, Callable

import pytest

pytest.importorskip('rclpy')


class Ros:
    """A private Context, its executor and the nodes added to it."""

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
        """A plain helper node (publishers/subscribers of the test)."""
        import rclpy
        return self.add(rclpy.create_node(name, context=self.context))

    @property
    def helper(self) -> Any:
        if not hasattr(self, '_helper'):
            self._helper = self.node('test_helper')
        return self._helper

    def collect(self, msg_type: Any, topic: str, qos: Any) -> list:
        """Subscribe; return the list the messages are appended to."""
        got: list = []
        self.helper.create_subscription(msg_type, topic, got.append, qos)
        return got

    def publisher(self, msg_type: Any, topic: str, qos: Any, matched: int = 1) -> Any:
        """A publisher, once ``matched`` subscriptions have matched it."""
        pub = self.helper.create_publisher(msg_type, topic, qos)
        assert self.spin_until(lambda: pub.get_subscription_count() >= matched), topic
        return pub

    def spin_until(self, predicate: Callable[[], bool], timeout: float = 10.0) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            self.executor.spin_once(timeout_sec=0.01)
        return bool(predicate())

    def spin_for(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.01)

    def close(self) -> None:
        import rclpy
        for node in self.nodes:          # leave the executor first (see common.run_nodes)
            self.executor.remove_node(node)
        self.executor.shutdown()
        for node in self.nodes:
            node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def state_msg(stamp_ns: int, xs: float, vs: float, xu: float, vu: float, zr: float = 0.0,
              current: float = 0.0) -> Any:
    """A /mre/state JointState as the plant publishes it."""
    from sensor_msgs.msg import JointState

    from mre_control.nodes.common import STATE_NAMES, set_stamp
    m = JointState(name=list(STATE_NAMES), position=[xs, xu, zr, 0.0],
                   velocity=[vs, vu, 0.0, 0.0], effort=[0.0, 0.0, 0.0, current])
    set_stamp(m.header.stamp, stamp_ns)
    return m


def wrench_msg(stamp_ns: int, fz: float) -> Any:
    from geometry_msgs.msg import WrenchStamped

    from mre_control.nodes.common import set_stamp
    m = WrenchStamped()
    m.wrench.force.z = fz
    set_stamp(m.header.stamp, stamp_ns)
    return m


@pytest.fixture
def msgs():
    """Message builders: ``msgs.state(...)``, ``msgs.wrench(...)``."""
    import types
    return types.SimpleNamespace(state=state_msg, wrench=wrench_msg)


@pytest.fixture
def ros():
    r = Ros()
    try:
        yield r
    finally:
        r.close()
