"""Fixtures shared by the test directories.

``make_ros`` builds :class:`Ros` helpers for the in-process ROS tests (test/ros,
test/nodes, test/native, test/live): each owns a private rclpy Context and the suite's
executor, and is closed at the test's teardown; ``ros`` is one of them, in the run's
private DDS domain, and ``msgs`` builds the suite's input messages. ``ros_env`` is
the environment of the tests that start processes (test/e2e, test/live). This lives in a
conftest because test modules are not importable across directories under
``--import-mode=importlib``. Nothing here imports rclpy until a test asks for it, so the
core tests stay free of it.
"""
from __future__ import annotations

from importlib import metadata
import os
import subprocess
import time
from types import SimpleNamespace
from typing import Any, Callable, Iterator

import pytest

from mre_control.runtime.domain import local_dds_env

# The mre_replay fixture (mre_control.testing). An installed package registers it by
# its pytest11 entry point; a checkout whose install predates the entry point loads it
# here (registering it twice would be an error).
if not any(ep.value == 'mre_control.testing'
           for ep in metadata.entry_points(group='pytest11')):
    pytest_plugins = ['mre_control.testing']

# Every process of the test run, this one included, shares the suite's DDS settings,
# set before any rclpy.init: localhost discovery and the suite's Fast DDS profile, whose
# 5 s participant lease lets a node a test SIGKILLs leave the graph before later tests
# count subscribers (Fast DDS's default keeps it there for 20 s).
local_dds_env(os.environ)
# Normal scheduling for every process the tests start (MRE_RT_PRIORITY=0), unless the
# caller sets it: under the real-time default, a loaded 2-core machine has almost no CPU
# left for the tests' own normal-priority clients (an `mre param get` took 159 s beside
# a run at load 12-17, against 21 s with normal scheduling). The default itself is tested
# where it is the subject (test/ros/test_process.py, test/e2e/test_mre_run.py).
os.environ.setdefault('MRE_RT_PRIORITY', '0')


class Ros:
    """A private Context, its executor (the suite's) and the nodes added to it.

    Parameters
    ----------
    spin_period : float
        Longest wait of one ``spin_once`` when there is no work [s]: how often
        :meth:`spin_until` checks its predicate and calls ``also`` on an idle graph.
    """

    def __init__(self, spin_period: float = 0.01) -> None:
        import rclpy
        from rclpy.context import Context

        from mre_control.ros.process import make_executor
        self.spin_period = spin_period
        self.context = Context()
        rclpy.init(context=self.context)
        self.executor = make_executor(self.context)
        self.nodes: list[Any] = []

    def add(self, node: Any) -> Any:
        """Add ``node`` to the executor; it is destroyed at :meth:`close`."""
        self.executor.add_node(node)
        self.nodes.append(node)
        return node

    def node(self, name: str) -> Any:
        """A plain helper node (publishers/subscribers of the test)."""
        import rclpy
        return self.add(rclpy.create_node(name, context=self.context))

    @property
    def helper(self) -> Any:
        """The test's own node, created on first use."""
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

    def spin_until(self, predicate: Callable[[], bool], timeout: float = 10.0,
                   also: Callable[[], None] | None = None) -> bool:
        """Spin until ``predicate()`` holds or ``timeout`` [s] passes; return whether it
        holds. ``also`` is called after every ``spin_once`` (e.g. to pump a client)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            self.executor.spin_once(timeout_sec=self.spin_period)
            if also is not None:
                also()
        return bool(predicate())

    def spin_for(self, seconds: float, also: Callable[[], None] | None = None) -> None:
        """Spin for ``seconds`` [s], calling ``also`` after every ``spin_once``."""
        self.spin_until(lambda: False, seconds, also)

    def close(self) -> None:
        import rclpy
        for node in self.nodes:          # leave the executor first (see ros.process.run_nodes)
            self.executor.remove_node(node)
        self.executor.shutdown()
        for node in self.nodes:
            node.destroy_node()
        rclpy.try_shutdown(context=self.context)


@pytest.fixture
def make_ros() -> Iterator[Callable[..., Ros]]:
    """``make_ros(spin_period=0.01)`` returns a new :class:`Ros` (skips without rclpy);
    every one made is closed at teardown, the last first."""
    made: list[Ros] = []

    def make(spin_period: float = 0.01) -> Ros:
        pytest.importorskip('rclpy')
        made.append(Ros(spin_period))
        return made[-1]

    yield make
    while made:
        made.pop().close()


@pytest.fixture
def ros(ros_env, make_ros) -> Ros:
    """The test's :class:`Ros` in the run's private domain (``ros_env``), closed at
    teardown."""
    return make_ros()


def state_msg(stamp_ns: int, xs: float, vs: float, xu: float, vu: float, zr: float = 0.0,
              current: float = 0.0) -> Any:
    """A /mre/state JointState as the plant publishes it."""
    from sensor_msgs.msg import JointState

    from mre_control.ros.stamps import set_stamp
    from mre_control.ros.topics import STATE_NAMES
    m = JointState(name=list(STATE_NAMES), position=[xs, xu, zr, 0.0],
                   velocity=[vs, vu, 0.0, 0.0], effort=[0.0, 0.0, 0.0, current])
    set_stamp(m.header.stamp, stamp_ns)
    return m


def wrench_msg(stamp_ns: int, fz: float) -> Any:
    """A stamped force (/mre/hysteresis, /mre/force_cmd) of ``fz`` [N]."""
    from geometry_msgs.msg import WrenchStamped

    from mre_control.ros.stamps import set_stamp
    m = WrenchStamped()
    m.wrench.force.z = fz
    set_stamp(m.header.stamp, stamp_ns)
    return m


@pytest.fixture
def msgs() -> SimpleNamespace:
    """Message builders: ``msgs.state(...)``, ``msgs.wrench(...)``."""
    return SimpleNamespace(state=state_msg, wrench=wrench_msg)


@pytest.fixture(scope='session')
def ros_env(tmp_path_factory) -> dict[str, str]:
    """The environment for the processes a test starts: the run's private ROS_DOMAIN_ID,
    localhost discovery and a ROS log dir (``make test`` sets all three; if unset, set
    here), applied to this process too, whose own rclpy must share them."""
    env = dict(os.environ)
    env.setdefault('ROS_DOMAIN_ID', str(100 + os.getpid() % 101))
    env.setdefault('ROS_LOG_DIR', str(tmp_path_factory.mktemp('ros_log')))
    env['PYTHONUNBUFFERED'] = '1'
    for key in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_LOG_DIR'):
        os.environ[key] = env[key]
    return env


def end_process(proc: subprocess.Popen, timeout: float = 10.0) -> int:
    """End a process a test started, as its signal handlers expect: SIGTERM, a wait of
    up to ``timeout`` [s] for its clean shutdown, and only then SIGKILL. A node's clean
    shutdown takes its DDS participant out of the graph; a SIGKILLed one stays there
    until its lease runs out (5 s), and later tests in the domain count its readers."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
    return proc.wait()


@pytest.fixture
def stop_process() -> Callable[..., int]:
    """:func:`end_process`, for test modules (conftest is not importable under
    ``--import-mode=importlib``)."""
    return end_process
