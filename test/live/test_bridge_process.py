"""The ``live_bridge`` executable as a process: it serves the suite's channels, forwards
its own /diagnostics, and stops promptly on SIGINT even with a viewer that stopped
reading."""
from __future__ import annotations

from array import array
import signal
import subprocess
import time

import pytest

pytestmark = pytest.mark.ros


def test_bridge_process_serves_and_stops_with_a_stalled_viewer(ros_env, ros, free_port):
    from sensor_msgs.msg import JointState

    from mre_control.bag import suite
    from mre_control.live import live_bridge_command
    from mre_control.live.wsclient import FoxgloveClient, Message
    from mre_control.nodes.common import sensor_qos

    port = free_port()
    proc = subprocess.Popen(live_bridge_command(port, max_rate_hz=200.0), env=ros_env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        client = None
        deadline = time.monotonic() + 15.0
        while client is None and time.monotonic() < deadline:
            try:
                client = FoxgloveClient('127.0.0.1', port, rcvbuf=8192)
            except OSError:
                assert proc.poll() is None, proc.stdout.read()
                time.sleep(0.1)
        assert client is not None, 'the bridge never listened'
        assert client.wait_for_channels(suite.TOPICS, timeout=5.0)
        assert {c['topic'] for c in client.channels.values()} == set(suite.TOPICS)
        client.subscribe(suite.DIAGNOSTICS)
        client.subscribe(suite.STATE)
        dec = client.decoder(suite.DIAGNOSTICS)
        own, seen = None, []
        deadline = time.monotonic() + 10.0
        while own is None and time.monotonic() < deadline:   # its own status, relayed
            m = client.recv(timeout=0.5)
            if isinstance(m, Message) and m.topic == suite.DIAGNOSTICS:
                for st in dec(m.data).status:
                    values = {kv.key: kv.value for kv in st.values}
                    seen.append((st.name, values.get('subscriptions')))
                    if st.name == '/live_bridge' and values.get('subscriptions') == '2':
                        own = values
        assert own is not None, ('no /diagnostics of the bridge itself reached the client',
                                 seen, client.status)
        assert own['url'] == f'ws://127.0.0.1:{port}' and own['clients'] == '1'
        assert own['max_rate_hz'] == '200'

        # The viewer stops reading while ~5 MB/s flow to it.
        pub = ros.node('big').create_publisher(JointState, suite.STATE, sensor_qos())
        assert ros.spin_until(lambda: pub.get_subscription_count() > 0)
        big = array('d', [0.25] * 3000)
        t_end = time.monotonic() + 2.0
        while time.monotonic() < t_end:
            pub.publish(JointState(name=['sprung'], position=big))
            ros.spin_for(0.002)
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(timeout=10.0)
        took = time.monotonic() - t0
        out = proc.stdout.read()
        assert rc == 0, out
        assert took < 4.0, (took, out)
        client.close()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
