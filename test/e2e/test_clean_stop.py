"""SIGINT or SIGTERM at any moment, to the four node processes and a recorder that joins
late, all at once as ``ros2 launch`` sends them: every process exits 0, and a driver
that had commanded the coil commands the fail-safe current before it exits.

The moments are drawn at random (seeded, printed) over the first 3.5 s: importing,
discovery, the plant waiting for its readers, steady state, the recorder joining.
``MRE_STOP_TRIALS=N`` runs N of them (the stress variant; default 8, about 50 s)."""
from __future__ import annotations

import os
from pathlib import Path
import random
import signal
import subprocess
import sys
import time

import pytest

pytestmark = pytest.mark.ros

REPO = Path(__file__).resolve().parents[2]
NODES = ('mre_sim.nodes.plant_simulator', 'mre_control.nodes.hysteresis_observer',
         'mre_control.nodes.switching_controller', 'mre_control.nodes.current_driver')
FAILSAFE = 0.123
"""A fail-safe current the inverse model never computes [A]."""


def _trials() -> int:
    text = os.environ.get('MRE_STOP_TRIALS', '8')
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1:
        raise pytest.UsageError(f'MRE_STOP_TRIALS={text!r}: an integer >= 1')
    return n


def _start(argv: list[str], env: dict[str, str], log: Path) -> subprocess.Popen:
    """A node process as ``mre run`` starts one: its own session, the stop signals
    blocked until its package takes them (ros.early; without that, a signal in the
    interpreter's first tens of milliseconds kills it, as under ``ros2 launch``)."""
    from mre_control.ros.early import block_stop_signals
    with open(log, 'wb') as fh:
        return subprocess.Popen(argv, env=env, stdout=fh, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, start_new_session=True,
                                preexec_fn=block_stop_signals)


def test_a_signal_at_any_moment_is_a_clean_stop(ros_env, ros_client, tmp_path):
    from sensor_msgs.msg import JointState

    from mre_control.ros.topics import TOPICS, command_qos
    from mre_control.runtime.suite import default_params_file
    currents: list[tuple[float, float]] = []
    ros_client.node.create_subscription(
        JointState, TOPICS['current'],
        lambda m: currents.append((time.monotonic(), m.effort[0] if m.effort else -1.0)),
        command_qos(1000))
    overrides = tmp_path / 'overrides.yaml'          # node sections: they beat the base's
    overrides.write_text(f'current_driver:\n  ros__parameters:\n    failsafe_current: '
                         f'{FAILSAFE}\nplant_simulator:\n  ros__parameters:\n'
                         '    duration: 0.0\n')
    params = ['--ros-args', '--params-file', str(default_params_file()),
              '--params-file', str(overrides)]
    seed = int(os.environ.get('MRE_STOP_SEED', '0')) or random.randrange(1 << 30)
    rng = random.Random(seed)
    print(f'seed {seed} (MRE_STOP_SEED={seed} repeats these moments)')
    failures = []
    for trial in range(_trials()):
        at = rng.uniform(0.0, 3.5)
        recorder_at = rng.uniform(0.5, 3.0)
        sig = rng.choice((signal.SIGINT, signal.SIGTERM))
        logs = tmp_path / f't{trial}'
        logs.mkdir()
        currents.clear()
        recorder_t = None
        t0 = time.monotonic()
        procs = {m.rsplit('.', 1)[1]: _start([sys.executable, '-m', m, *params], ros_env,
                                             logs / f'{m.rsplit(".", 1)[1]}.log')
                 for m in NODES}
        while time.monotonic() - t0 < at:
            if 'bag_recorder' not in procs and time.monotonic() - t0 >= recorder_at:
                procs['bag_recorder'] = _start(
                    [sys.executable, '-m', 'mre_control.nodes.bag_recorder', '--ros-args',
                     '-p', f'bag_path:={logs / "bag"}'], ros_env, logs / 'bag_recorder.log')
                recorder_t = time.monotonic() - t0
            ros_client.spin_until(lambda: False, 0.01)
        before = [c for _, c in currents]
        t_sig = time.monotonic()
        for proc in procs.values():               # all at once, as launch does
            proc.send_signal(sig)
        codes = {}
        deadline = time.monotonic() + 15.0
        while len(codes) < len(procs) and time.monotonic() < deadline:
            ros_client.spin_until(lambda: False, 0.02)
            for name, proc in procs.items():
                if name not in codes and proc.poll() is not None:
                    codes[name] = proc.returncode
        for name, proc in procs.items():
            if name not in codes:
                proc.kill()
                codes[name] = 'hung'
        ros_client.spin_until(lambda: False, 0.2)
        after = [c for t, c in currents if t >= t_sig]
        what = (f'trial {trial}: {signal.Signals(sig).name} at {at:.2f} s (recorder '
                f'{"not yet" if recorder_t is None else f"started at {recorder_t:.2f} s"})')
        print(f'{what}: exit codes {codes}; currents {len(before)} before, after {after[-3:]}')
        bad = {n: c for n, c in codes.items() if c != 0}
        if bad:
            tails = {n: (logs / f'{n}.log').read_text(errors='replace')[-600:] for n in bad}
            failures.append(f'{what}: exit codes {bad}\n{tails}')
        elif before and FAILSAFE not in after:
            failures.append(f'{what}: the driver had commanded {len(before)} currents and '
                            f'did not command {FAILSAFE} A on stopping (got {after})')
    assert not failures, '\n'.join(failures)
