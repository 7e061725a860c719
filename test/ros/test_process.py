"""mre_control.ros.process: scheduling policy, priority and CPU affinity of the suite's
processes (each case in a fresh interpreter, whose threads it inspects)."""
from __future__ import annotations

import os
import subprocess
import sys

import pytest


def test_rt_priority_is_applied_or_refused_with_a_warning():
    """MRE_RT_PRIORITY puts a control-path process under SCHED_FIFO where the privilege
    allows it, and otherwise warns and runs normally; a bad value is an error."""

    from mre_control.ros.process import apply_rt_priority
    assert apply_rt_priority({'MRE_RT_PRIORITY': '0'}) == 0
    for bad in ('abc', '100', '-1'):
        with pytest.raises(ValueError, match='MRE_RT_PRIORITY'):
            apply_rt_priority({'MRE_RT_PRIORITY': bad})
    code = ('import os; from mre_control.ros.process import apply_rt_priority; '
            'p = apply_rt_priority(); print(p, os.sched_getscheduler(0) == os.SCHED_FIFO)')
    done = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          env={**os.environ, 'MRE_RT_PRIORITY': '5'}, timeout=60)
    assert done.returncode == 0, done.stderr
    prio, fifo = done.stdout.split()
    if prio == '5':
        assert fifo == 'True'
    else:                              # no privilege: normal scheduling, and a warning
        assert (prio, fifo) == ('0', 'False') and 'SCHED_FIFO refused' in done.stderr


@pytest.mark.parametrize('var, value, reason', [('MRE_RT_PRIORITY', 'high', 'MRE_RT_PRIORITY'),
                                               ('MRE_CPUS', 'loop/side', 'CPU number')])
def test_a_node_refuses_a_bad_scheduling_setting(var, value, reason):
    done = subprocess.run([sys.executable, '-m', 'mre_control.nodes.current_driver'],
                          capture_output=True, text=True, timeout=60,
                          env={**os.environ, var: value})
    assert done.returncode == 2 and reason in done.stderr, done.stderr


def test_processes_off_the_control_path_take_a_higher_nice_priority():
    code = ('import os; from mre_control.ros.process import apply_rt_priority; '
            'print(apply_rt_priority(control_path=False))')
    done = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          env={**os.environ, 'MRE_RT_PRIORITY': '50'}, timeout=60)
    # FIFO 1 (below the loop), else nice -10, else 0 (no privilege)
    assert done.stdout.split()[0] in ('1', '-10', '0'), done.stdout + done.stderr


def test_with_rt_priority_0_the_background_runs_batch_and_the_loop_normal():
    """SCHED_BATCH off the loop (observer, recorder, bridge, monitor); the loop's
    processes go back to SCHED_OTHER even when they inherited SCHED_BATCH (``mre run``,
    their parent, is a background process)."""
    code = ('import os, sys; from mre_control.ros.process import apply_rt_priority; '
            'os.sched_setscheduler(0, int(sys.argv[1]), os.sched_param(0)); '
            'apply_rt_priority(control_path=sys.argv[2] == "loop", '
            'background=sys.argv[2] == "background"); print(os.sched_getscheduler(0))')
    env = {**os.environ, 'MRE_RT_PRIORITY': '0'}
    for start in (os.SCHED_OTHER, os.SCHED_BATCH):
        for role, want in (('background', os.SCHED_BATCH), ('loop', os.SCHED_OTHER)):
            done = subprocess.run([sys.executable, '-c', code, str(start), role], env=env,
                                  capture_output=True, text=True, timeout=60)
            assert done.returncode == 0, done.stderr
            assert int(done.stdout) == want, (start, role, done.stdout)


_THREADS_AFTER = (
    'import os, sys, threading, time; from mre_control.ros import process; '
    'stop = threading.Event(); early = threading.Thread(target=stop.wait); early.start(); '
    '{apply}; '
    'late = threading.Thread(target=stop.wait); late.start(); time.sleep(0.05); '
    'print(sorted({{(frozenset(os.sched_getaffinity(int(t))), os.sched_getscheduler(int(t))) '
    'for t in os.listdir("/proc/self/task")}}, key=str)); stop.set()')
"""A process that has a thread before the call and one after, and prints the (CPU set,
policy) pairs of all its threads: one pair if every thread was changed."""


def _threads_after(apply: str, env: dict[str, str]) -> tuple[str, str]:
    done = subprocess.run([sys.executable, '-c', _THREADS_AFTER.format(apply=apply)],
                          capture_output=True, text=True, timeout=60,
                          env={k: v for k, v in {**os.environ, **env}.items() if v is not None})
    assert done.returncode == 0, done.stderr
    return done.stdout.strip(), done.stderr


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason='needs 2 CPUs')
def test_cpu_affinity_pins_every_thread_to_the_loop_or_the_side():
    """MRE_CPUS: the loop's processes on the loop's CPUs, the others on the side's, every
    thread (one started before the call included) and those started after."""
    a, b = sorted(os.sched_getaffinity(0))[:2]
    for control_path, want in ((True, b), (False, a)):
        out, _ = _threads_after(f'process.apply_cpu_affinity(control_path={control_path})',
                                {'MRE_CPUS': f'{b}/{a}'})
        assert out.count('frozenset') == 1 and f'frozenset({{{want}}})' in out, out


def test_cpu_affinity_none_or_an_empty_side_leaves_the_process_where_it_was():

    from mre_control.ros.process import apply_cpu_affinity
    before = os.sched_getaffinity(0)
    assert apply_cpu_affinity({}) == frozenset()
    assert apply_cpu_affinity({'MRE_CPUS': 'none'}) == frozenset()
    assert apply_cpu_affinity({'MRE_CPUS': '0'}, control_path=False) == frozenset()
    assert os.sched_getaffinity(0) == before
    for bad in ('auto', 'x/0', '/0'):
        with pytest.raises(ValueError):
            apply_cpu_affinity({'MRE_CPUS': bad})


def test_a_cpu_that_cannot_be_used_is_a_warning_and_the_process_stays_unpinned():
    out, err = _threads_after('print(sorted(process.apply_cpu_affinity()))',
                              {'MRE_CPUS': '4095/0'})
    assert out.startswith('[]') and 'refused' in err and 'MRE_CPUS=4095/0' in err, (out, err)


def test_the_scheduling_policy_reaches_threads_started_before_the_call():
    """numpy starts threads at import, before a node's main() runs: they must not keep
    the policy inherited from ``mre run`` (SCHED_BATCH) on the loop."""
    out, _ = _threads_after('[os.sched_setscheduler(int(t), os.SCHED_BATCH, os.sched_param(0)) '
                            'for t in os.listdir("/proc/self/task")]; '
                            'process.apply_rt_priority(control_path=True)',
                            {'MRE_RT_PRIORITY': '0'})
    assert out.count('frozenset') == 1 and f', {os.SCHED_OTHER})' in out, out
    out, err = _threads_after('process.apply_rt_priority(control_path=True)',
                              {'MRE_RT_PRIORITY': None})         # the default: FIFO 50
    want = os.SCHED_OTHER if 'SCHED_FIFO refused' in err else os.SCHED_FIFO
    assert out.count('frozenset') == 1 and f', {want})' in out, (out, err)


def test_unset_rt_priority_is_fifo_50_and_mlockall_where_permitted():
    """As ros2_control's controller_manager: SCHED_FIFO 50 and locked memory by default."""
    import os
    import subprocess
    import sys
    code = ('import os; from mre_control.ros.process import apply_rt_priority; '
            'p = apply_rt_priority(); print(p, os.sched_getscheduler(0) == os.SCHED_FIFO, '
            '[l for l in open("/proc/self/status") if l.startswith("VmLck")][0].split()[1])')
    env = {k: v for k, v in os.environ.items() if k != 'MRE_RT_PRIORITY'}
    done = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          env=env, timeout=60)
    assert done.returncode == 0, done.stderr
    prio, fifo, locked_kb = done.stdout.split()
    if prio == '50':
        assert fifo == 'True'
        assert int(locked_kb) > 10_000 or 'mlockall refused' in done.stderr
    else:
        assert (prio, fifo) == ('0', 'False') and 'SCHED_FIFO refused' in done.stderr


def test_without_the_privilege_one_warning_and_normal_scheduling(monkeypatch, capsys):
    """EPERM from sched_setscheduler (simulated: this sandbox runs as root): the
    documented fallback, SCHED_OTHER for the loop, and one line that says how."""
    import os

    from mre_control.ros import process

    def refuse(tid, policy, param):
        if policy == os.SCHED_FIFO:
            raise PermissionError(1, 'Operation not permitted')
        calls.append(policy)
    calls = []
    monkeypatch.setattr(os, 'sched_setscheduler', refuse)
    assert process.apply_rt_priority({}, control_path=True) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'SCHED_FIFO refused' in err[0] and 'MRE_RT_PRIORITY=0' in err[0]
    assert calls and set(calls) == {os.SCHED_OTHER}
    assert process.rt_permitted(50) is not None


@pytest.mark.parametrize('mode', ['onfault', 'all', 'none'])
def test_memory_is_locked_as_it_is_touched_by_default(mode):
    """``onfault`` (the default) locks pages when first touched: a 64 MB mapping nobody
    touched stays out of RAM. ``all`` (ros2_control's flags) makes it resident at once,
    which is how every thread's stack and malloc arena took a loop process to 313 MB."""
    import os
    import subprocess
    import sys
    code = ('import mmap\nfrom mre_control.ros.process import lock_memory\n'
            'def kb(key): return int([l for l in open("/proc/self/status") '
            'if l.startswith(key)][0].split()[1])\n'
            f'ok = lock_memory({mode!r}); rss = kb("VmRSS"); m = mmap.mmap(-1, 64 << 20)\n'
            'print(ok, kb("VmLck"), kb("VmRSS") - rss)')
    done = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          env=dict(os.environ), timeout=60)
    assert done.returncode == 0, done.stderr
    ok, locked_kb, grown_kb = done.stdout.split()
    if mode == 'none':
        assert (ok, locked_kb) == ('False', '0') and int(grown_kb) < 1024
    elif ok == 'True':
        assert int(locked_kb) >= 64 << 10            # the new mapping is locked too
        if mode == 'onfault':
            assert int(grown_kb) < 1024
        else:
            assert int(grown_kb) >= 64 << 10
    else:
        assert 'mlockall refused' in done.stderr


def test_a_malformed_lock_mode_is_one_warning_and_no_lock(capsys):
    from mre_control.ros.process import lock_memory
    assert lock_memory('sometimes') is False
    assert 'MRE_MLOCK=' in capsys.readouterr().err
