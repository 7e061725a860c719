"""Test helper (not a test): publish N JointState samples at RATE Hz on each of the
given topics, after every topic has a subscriber; print a JSON line with the counts.

    python load_publisher.py N RATE reliable|best_effort TOPIC [TOPIC ...]
"""
import json
import sys
import time

import rclpy
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState


def main() -> int:
    n, rate, mode, topics = int(sys.argv[1]), float(sys.argv[2]), sys.argv[3], sys.argv[4:]
    rclpy.init()
    node = Node('load_publisher')
    # deep enough to hold the whole run: a slow reader never makes a reliable writer
    # overwrite an unacknowledged sample
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=max(n, 10),
                     reliability=(ReliabilityPolicy.RELIABLE if mode == 'reliable'
                                  else ReliabilityPolicy.BEST_EFFORT))
    pubs = [node.create_publisher(JointState, t, qos) for t in topics]
    deadline = time.monotonic() + 20.0
    while any(p.get_subscription_count() < 1 for p in pubs) and time.monotonic() < deadline:
        time.sleep(0.02)
    time.sleep(0.5)      # let reliable endpoints finish matching
    msg = JointState(name=['sprung', 'unsprung', 'road', 'mre_coil'], position=[0.0] * 4,
                     velocity=[0.0] * 4, effort=[0.0] * 4)
    period = 1.0 / rate
    start = time.perf_counter()
    for k in range(n):
        target = start + k * period
        while True:
            left = target - time.perf_counter()
            if left <= 0:
                break
            time.sleep(left if left > 2e-4 else 0)
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(time.time_ns(), 1_000_000_000)
        msg.position[0] = float(k)
        for p in pubs:
            p.publish(msg)
    elapsed = time.perf_counter() - start
    time.sleep(0.5)      # let the last reliable samples be acknowledged
    print(json.dumps({'published': n, 'topics': topics, 'elapsed': elapsed,
                      'rate': n / elapsed}), flush=True)
    node.destroy_node()
    rclpy.shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
