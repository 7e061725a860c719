"""The four node executables on PATH: they start, answer on their parameter services,
stop cleanly on SIGTERM and SIGINT, and refuse an invalid params file with the reason."""
from __future__ import annotations

from pathlib import Path
import signal
import subprocess
import sys

import pytest

pytestmark = [pytest.mark.ros]

REPO = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
EXECUTABLES = ('plant_simulator', 'hysteresis_observer', 'switching_controller',
               'current_driver')
PARAMS = str(REPO / 'config' / 'mre_control.yaml')


def test_executables_answer_and_stop_on_signals(ros_env, ros_client):
    from rclpy.parameter_client import AsyncParameterClient
    procs = {}
    try:
        for name in EXECUTABLES:
            procs[name] = subprocess.Popen(
                [str(BIN / name), '--ros-args', '--params-file', PARAMS], env=ros_env,
                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        clients = {n: AsyncParameterClient(ros_client.node, f'/{n}') for n in EXECUTABLES}
        assert ros_client.spin_until(
            lambda: all(c.services_are_ready() for c in clients.values()), 30.0), \
            {n: c.services_are_ready() for n, c in clients.items()}
        # services_are_ready() sees the server's request reader; its response writer may
        # match our reader later on a loaded machine, and a response sent before that is
        # lost (it timed out once in CI): ask again, as ros2 param would be re-run.
        futures = []
        for _ in range(3):
            futures.append(clients['switching_controller'].get_parameters(['strategy']))
            if ros_client.spin_until(lambda: any(f.done() for f in futures), 10.0):
                break
        got = next(f for f in futures if f.done()).result()
        assert got.values[0].string_value == 'proposed'
        for i, name in enumerate(EXECUTABLES):
            procs[name].send_signal(signal.SIGTERM if i % 2 == 0 else signal.SIGINT)
        for name, proc in procs.items():
            out, _ = proc.communicate(timeout=10)
            assert proc.returncode == 0, f'{name}: {proc.returncode}\n{out}'
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait()


@pytest.mark.parametrize('name, override, reason', [
    ('switching_controller', 'passive_current: 9.0', 'passive_current=9.0 is invalid'),
    ('plant_simulator', 'road: "height=oops"', None),
    ('current_driver', 'failsafe_current: 5.0', 'failsafe_current=5.0 is invalid'),
    ('hysteresis_observer', 'c6: -3.0', 'out of range'),
])
def test_invalid_parameters_refuse_to_start(ros_env, tmp_path, name, override, reason):
    bad = tmp_path / 'bad.yaml'
    bad.write_text(f'{name}:\n  ros__parameters:\n    {override}\n')
    done = subprocess.run([str(BIN / name), '--ros-args', '--params-file', PARAMS,
                           '--params-file', str(bad)], env=ros_env, capture_output=True,
                          text=True, timeout=30)
    if reason is None:      # a road option of the wrong type: the road refuses it
        assert done.returncode == 2 and 'error:' in done.stderr, done.stderr
    else:
        assert done.returncode == 2 and reason in done.stderr, done.stderr
