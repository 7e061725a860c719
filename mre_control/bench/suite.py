"""``mre bench --suite`` and ``mre bench --soak``: the node suite measured from outside.

Every run is a real ``mre run`` started as a subprocess (``python -m mre_control.cli run
... --quiet``, its own ``--out``). What a run reports about itself comes from its
``run.json`` (the plant's /diagnostics: latency sample -> current applied, missed
periods, late currents; the run monitor's summary: samples, messages missing per
column). What it costs comes from outside, with psutil: the bench samples the process
tree of ``mre run`` every :data:`SAMPLE_PERIOD` s and keeps each child's last CPU times
and its peak resident memory. Children are named by their command line
(``-m mre_control.nodes.X`` -> ``X``, ``suite_process`` -> ``suite``), the ``mre run``
process itself is ``monitor`` (the measuring side: it is not counted in the totals).

Nothing here is pass/fail: figures are printed next to the suite's real-time goals
(:data:`GOALS`: what a 1 kHz loop needs to hold its period).
"""
from __future__ import annotations

from dataclasses import dataclass, field
import math
import os
from pathlib import Path
import re
import resource
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from typing import Any, Callable, Iterable, Mapping, Sequence, TypeVar

from mre_control.ros.cpus import AUTO, CPUS_ENV, DEFAULT_RT_PRIORITY, each_thread, resolve_plan
from mre_control.runtime.domain import local_dds_env
from mre_control.runtime.suite import (
    LAYOUT_LABELS,
    SIDE_PROCESS,
    SINGLE_PROCESS_MODULE,
    SINGLE_PROCESS_NODES,
)

RATES = (500.0, 1000.0, 2000.0)
"""Control rates of the matrix [Hz]."""
EXECUTORS = ('events', 'single')
"""``MRE_EXECUTOR`` values the nodes accept (mre_control.ros.process.EXECUTORS)."""
GOAL_RATE = 1000.0
"""The rate the real-time goals are stated at [Hz]."""
RT_PRIORITY = DEFAULT_RT_PRIORITY
"""SCHED_FIFO priority of the matrix's rows: ``mre run``'s default (as ros2_control's
controller_manager). The rows marked ``normal`` run with ``MRE_RT_PRIORITY=0``."""
SAMPLE_PERIOD = 0.2
"""Seconds between psutil samples of a run's process tree."""
MONITOR = 'monitor'
"""Name of the ``mre run`` process itself (it hosts the run monitor node)."""
RUN_TIMEOUT_EXTRA = 120.0
"""Seconds a run may take beyond its duration (start-up, discovery, writing) [s]."""
RSS_FLAT_MB_PER_HOUR = 1.0
"""Soak: an RSS slope after the warm-up at most this [MB/hour] is reported as flat."""
SOAK_WARMUP_S = 60.0
"""Soak: seconds of the loop left out of the RSS slope (imports settle, pools and
queues fill), at most half of the loop."""
MB = 1024.0 * 1024.0


# --- configurations ---------------------------------------------------------------------
@dataclass(frozen=True)
class SuiteConfig:
    """One configuration of the matrix: rate, process layout, executor, recording."""

    rate_hz: float = GOAL_RATE
    single_process: bool = False
    executor: str = 'events'
    record: bool = True
    rt_priority: int = DEFAULT_RT_PRIORITY
    """``MRE_RT_PRIORITY`` of the run (SCHED_FIFO for the control path): the default of
    ``mre run`` unless named; 0: normal scheduling (the key says ``normal``)."""
    transport: str = ''
    """``MRE_TRANSPORT`` of the run (rclpy or native); empty: the default (native
    where built)."""
    split: bool = False
    """``mre run --layout split``: the plant, and the controller side in one process
    (multi-process, two processes on the loop instead of three)."""
    cpus: str = ''
    """``mre run --cpus`` of the run; empty: its default, ``auto`` (the loop on one CPU
    where that pays, :mod:`mre_control.ros.cpus`)."""
    sensors: str = ''
    """``mre run --sensors`` of the run (a rig grade: the plant publishes raw sensor
    signals and ``state_estimator`` joins the loop); empty: the default, ideal."""

    @property
    def layout(self) -> str:
        """``mre run --layout`` of the run (a key of :data:`mre_control.runtime.suite.LAYOUTS`)."""
        return 'single' if self.single_process else 'split' if self.split else 'nodes'

    @property
    def key(self) -> str:
        """A readable, unique name: ``1000 Hz multi-process events``."""
        layout = LAYOUT_LABELS[self.layout]
        cpus = ' unpinned' if self.cpus == 'none' else f' cpus {self.cpus}' if self.cpus else ''
        return (f'{self.rate_hz:g} Hz {layout} {self.executor}'
                f'{"" if self.record else " no-record"}'
                f'{self._scheduling}'
                f'{f" {self.transport}" if self.transport else ""}'
                f'{cpus}'
                f'{f" sensors {self.sensors}" if self.sensors else ""}')

    @property
    def _scheduling(self) -> str:
        """The key's scheduling part: nothing for the default, ``normal`` or ``rtN``."""
        if self.rt_priority == DEFAULT_RT_PRIORITY:
            return ''
        return ' normal' if self.rt_priority == 0 else f' rt{self.rt_priority}'

    @property
    def slug(self) -> str:
        """The key as a directory name."""
        return re.sub(r'[^0-9A-Za-z]+', '-', self.key).strip('-').lower()

    def run_args(self, out: Path, duration: float) -> list[str]:
        """``mre`` arguments of one run of this configuration."""
        args = ['run', '--rate', f'{self.rate_hz:g}', '--duration', f'{duration:g}',
                '--out', str(out), '--quiet']
        if self.single_process:
            args.append('--single-process')
        elif self.layout != 'nodes':
            args += ['--layout', self.layout]
        if not self.record:
            args.append('--no-record')
        if self.cpus:
            args += ['--cpus', self.cpus]
        if self.sensors:
            args += ['--sensors', self.sensors]
        return args


def matrix(rates: Sequence[float] = RATES, executors: Sequence[str] = EXECUTORS,
           transports: Sequence[str] = (), sensors: Sequence[str] = ()
           ) -> list[SuiteConfig]:
    """Every rate x {multi-process, single-process} x executor, recording on, under the
    default scheduling (SCHED_FIFO where permitted); plus at :data:`GOAL_RATE` (events):
    the recorder's overhead (the same without recording); each of ``transports`` named
    explicitly (recording on and off), to compare with the default; the two-process
    layout (``split``); and normal scheduling (``MRE_RT_PRIORITY=0``) for the three
    layouts, where the CPU plan matters, with the default plan (``auto`` pins the loop
    to one CPU) and without (``--cpus none``); and for each grade of ``sensors``, the
    default and the split layout with the state estimator in the loop."""
    configs = [SuiteConfig(float(r), sp, ex) for r in rates for sp in (False, True)
               for ex in executors]
    if any(float(r) == GOAL_RATE for r in rates):
        configs += [SuiteConfig(GOAL_RATE, sp, 'events', record=rec, transport=t)
                    for t in transports for rec in (True, False)
                    for sp in (False, True)]
        configs += [SuiteConfig(GOAL_RATE, sp, 'events', record=False) for sp in (False, True)]
        # the loop over two processes (mre run --layout split)
        configs += [SuiteConfig(GOAL_RATE, split=True)]
        # normal scheduling (MRE_RT_PRIORITY=0), with the default CPU plan and without
        configs += [SuiteConfig(GOAL_RATE, sp, 'events', rt_priority=0) for sp in (False, True)]
        configs += [SuiteConfig(GOAL_RATE, split=True, rt_priority=0)]
        configs += [SuiteConfig(GOAL_RATE, split=sp, cpus='none', rt_priority=0)
                    for sp in (False, True)]
        configs += [SuiteConfig(GOAL_RATE, split=sp, sensors=g)
                    for g in sensors for sp in (False, True)]
    return configs


def _runs_base(runs_dir: Path | None, prefix: str) -> tuple[Path, str | None]:
    """Where the runs' output goes: ``runs_dir`` (created, kept), or a new temporary
    directory (returned second, for the caller to remove)."""
    if runs_dir is None:
        tmp = tempfile.mkdtemp(prefix=prefix)
        return Path(tmp), tmp
    base = Path(runs_dir)
    base.mkdir(parents=True, exist_ok=True)
    return base, None


C = TypeVar('C')
"""A configuration of a round robin (the suite's, or the floor's)."""


def schedule(configs: Sequence[C], repeats: int) -> list[tuple[int, C]]:
    """Round robin: every configuration once, then again, ``repeats`` times, so a slow
    drift of the machine's load hits every configuration alike."""
    return [(r, c) for r in range(repeats) for c in configs]


def default_transport() -> str:
    """What a run without ``MRE_TRANSPORT`` uses here (native where built)."""
    from mre_control.ros.control_path.transport import transport_from_env
    return transport_from_env({})


def comparison_transports() -> tuple[str, ...]:
    """The transports ``mre bench --suite`` compares with the default when none are
    named: rclpy, when the default here is native."""
    return ('rclpy',) if default_transport() == 'native' else ()


def suite_env(executor: str = 'events', base: Mapping[str, str] | None = None,
              rt_priority: int = DEFAULT_RT_PRIORITY, transport: str = ''
              ) -> dict[str, str]:
    """Environment of a run: ``MRE_EXECUTOR``, ``MRE_RT_PRIORITY``, ``MRE_TRANSPORT``,
    localhost discovery, a private domain id (kept if already set)."""
    env = dict(os.environ if base is None else base)
    env['MRE_RT_PRIORITY'] = str(int(rt_priority))
    env.pop(CPUS_ENV, None)                # mre run's default plan, unless a config names one
    env.setdefault('ROS_DOMAIN_ID', str(100 + os.getpid() % 101))
    local_dds_env(env)
    env['MRE_EXECUTOR'] = executor
    if transport:
        env['MRE_TRANSPORT'] = transport
    else:
        env.pop('MRE_TRANSPORT', None)
    env['PYTHONUNBUFFERED'] = '1'
    return env


# --- statistics -------------------------------------------------------------------------
def stat(values: Iterable[float | None]) -> dict[str, float] | None:
    """Median, min, max and count of the finite values (None if there are none)."""
    vals = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    if not vals:
        return None
    return {'median': statistics.median(vals), 'min': min(vals), 'max': max(vals),
            'n': len(vals)}


def slope(t: Sequence[float], y: Sequence[float]) -> float | None:
    """Least-squares slope dy/dt (None with fewer than two distinct times)."""
    if len(t) < 2 or len(t) != len(y):
        return None
    tm, ym = statistics.fmean(t), statistics.fmean(y)
    den = sum((a - tm) ** 2 for a in t)
    if den <= 0.0:
        return None
    return sum((a - tm) * (b - ym) for a, b in zip(t, y)) / den


def _num(value: Any) -> float | None:
    """A diagnostics value (a string in run.json) as a finite float, else None."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def flatten(doc: Mapping[str, Any], prefix: str = '') -> dict[str, float | None]:
    """``{'a': {'b': 1}}`` -> ``{'a.b': 1}`` for numbers (and None) only."""
    out: dict[str, float | None] = {}
    for k, v in doc.items():
        path = f'{prefix}{k}'
        if isinstance(v, Mapping):
            out.update(flatten(v, path + '.'))
        elif v is None or (isinstance(v, (int, float)) and not isinstance(v, bool)):
            out[path] = v
    return out


def summarize(runs: Sequence[Mapping[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per configuration key: ``{figure path: stat}`` over its successful runs, plus
    ``runs`` and ``failed`` counts."""
    out: dict[str, dict[str, Any]] = {}
    for run in runs:
        entry = out.setdefault(run['config'], {'runs': 0, 'failed': 0, 'values': {}})
        entry['runs'] += 1
        if not run.get('ok'):
            entry['failed'] += 1
            continue
        for path, v in flatten(run.get('figures', {})).items():
            entry['values'].setdefault(path, []).append(v)
    return {key: {'runs': e['runs'], 'failed': e['failed'],
                  'figures': {p: stat(vs) for p, vs in sorted(e['values'].items())}}
            for key, e in out.items()}


# --- processes from outside -------------------------------------------------------------
def node_name(cmdline: Sequence[str]) -> str:
    """Which node a process of a run is, from its command line."""
    argv = list(cmdline)
    if '-m' in argv[:-1]:
        module = argv[argv.index('-m') + 1]
        if module == SINGLE_PROCESS_MODULE:
            return SIDE_PROCESS if SINGLE_PROCESS_NODES in argv else 'suite'
        if module == 'mre_control.cli':
            return MONITOR
        return module.rsplit('.', 1)[-1]
    for arg in argv[:2]:          # an executable on PATH: .venv/bin/plant_simulator
        base = os.path.basename(arg)
        if base and not base.startswith('python'):
            return base
    return os.path.basename(argv[0]) if argv else '?'


@dataclass
class ProcRecord:
    """One process seen in a run's tree: its last CPU time [s], its peak RSS [B] and
    the series ``(time.time(), cpu_s, rss_bytes)``."""

    name: str
    pid: int
    cpu_s: float = 0.0
    rss_peak: int = 0
    series: list[tuple[float, float, int]] = field(default_factory=list)


class TreeSampler:
    """Samples a process and its descendants with psutil (CPU times, RSS)."""

    def __init__(self, root_pid: int, name_of: Callable[[Sequence[str]], str] = node_name):
        import psutil
        self._psutil = psutil
        self.root = psutil.Process(root_pid)
        self.name_of = name_of
        self.records: dict[tuple[int, float], ProcRecord] = {}
        try:
            self._root_cmdline: list[str] = self.root.cmdline()
        except psutil.Error:
            self._root_cmdline = []

    def sample(self) -> None:
        """One sample of every live process of the tree."""
        ps = self._psutil
        try:
            procs = [self.root] + self.root.children(recursive=True)
        except ps.Error:
            procs = []
        now = time.time()
        for p in procs:
            try:
                with p.oneshot():
                    key = (p.pid, p.create_time())
                    rec = self.records.get(key)
                    if rec is None:
                        if p.pid == self.root.pid:
                            name = MONITOR
                            self._root_cmdline = p.cmdline()
                        else:
                            cmdline = p.cmdline()
                            if not cmdline or cmdline == self._root_cmdline:
                                continue          # forked, not yet exec'd (or its argv
                                #                   unreadable for a moment): not named yet
                            name = self.name_of(cmdline)
                        rec = self.records[key] = ProcRecord(name, p.pid)
                    ct = p.cpu_times()
                    rss = p.memory_info().rss
            except ps.Error:          # gone, a zombie, or not ours
                continue
            rec.cpu_s = ct.user + ct.system
            rec.rss_peak = max(rec.rss_peak, rss)
            rec.series.append((now, rec.cpu_s, rss))

    def by_name(self) -> dict[str, dict[str, Any]]:
        """Per node name (several processes of one name, e.g. a respawn, add up):
        ``cpu_s``, ``rss_peak`` [B], ``series`` (one per process) and ``pids``."""
        out: dict[str, dict[str, Any]] = {}
        for rec in self.records.values():
            e = out.setdefault(rec.name, {'cpu_s': 0.0, 'rss_peak': 0, 'series': [],
                                          'pids': []})
            e['cpu_s'] += rec.cpu_s
            e['rss_peak'] = max(e['rss_peak'], rec.rss_peak)
            e['series'].append(rec.series)
            e['pids'].append(rec.pid)
        return out


def cpu_in_window(series: Sequence[tuple[float, float, int]], t0: float, t1: float
                  ) -> float | None:
    """CPU seconds a process spent in [t0, t1], interpolated between samples (clamped
    to the first and last sample)."""
    if len(series) < 2 or t1 <= t0:
        return None

    def at(t: float) -> float:
        if t <= series[0][0]:
            return series[0][1]
        for (ta, ca, _), (tb, cb, _) in zip(series, series[1:]):
            if t <= tb:
                return ca + (cb - ca) * (t - ta) / (tb - ta) if tb > ta else cb
        return series[-1][1]

    return at(t1) - at(t0)


_PLANT_LINE = re.compile(r'\[(\d+(?:\.\d+)?)\] \[plant_simulator\]: '
                         r'(real time at|lockstep at|run complete)(?:: (\d+) samples, (\{.*\}))?')


def _log_lines(logs: Path | Iterable[str]) -> list[str]:
    if not isinstance(logs, Path):
        return list(logs)
    lines: list[str] = []
    for path in sorted(logs.glob('*.log')):
        try:
            lines += path.read_text(errors='replace').splitlines()
        except OSError:
            continue
    return lines


def plant_log(logs: Path | Iterable[str]) -> dict[str, Any]:
    """What the plant logged about its loop (``OUT/logs/*.log``, or lines): ``start`` and
    ``end`` [time.time() s] of the "real time at" and "run complete" lines, and ``final``:
    its counters at the end (``samples`` and ``missed_periods``, ``late_currents``, ...),
    the authoritative totals when the last /diagnostics did not reach the monitor."""
    import ast
    out: dict[str, Any] = {'start': None, 'end': None, 'final': None}
    for line in _log_lines(logs):
        m = _PLANT_LINE.search(line)
        if m is None:
            continue
        if m.group(2) != 'run complete':
            if out['start'] is None:
                out['start'] = float(m.group(1))
            continue
        out['end'] = float(m.group(1))
        if m.group(3) is not None:
            try:
                counters = ast.literal_eval(m.group(4))
            except (ValueError, SyntaxError):
                counters = {}
            if isinstance(counters, dict):
                out['final'] = {'samples': int(m.group(3)),
                                **{k: v for k, v in counters.items() if isinstance(v, int)}}
    return out


def loop_window(logs: Path | Iterable[str]) -> tuple[float, float] | None:
    """The plant's loop [time.time() s]: from its "real time at" line to its "run
    complete" line (see :func:`plant_log`)."""
    info = plant_log(logs)
    start, end = info['start'], info['end']
    if start is None or end is None or end <= start:
        return None
    return start, end


# --- one run's figures ------------------------------------------------------------------
def run_figures(doc: Mapping[str, Any], procs: Mapping[str, Mapping[str, Any]],
                steps: int, window: tuple[float, float] | None = None,
                wall_s: float | None = None,
                final: Mapping[str, int] | None = None) -> dict[str, Any]:
    """The figures of one run from its run.json ``doc`` and the sampled processes.

    ``steps``: the control periods of the run (duration x rate). Latency [ms] is the
    plant's run-long sample -> current applied (p99.9 only if the plant reports
    ``run_latency_p999_ms``). ``missed_late_pct`` = (missed periods + late currents) /
    steps, from the plant's ``final`` counters (its log) if given, else from its last
    /diagnostics in run.json over the samples that covered (``diagnostics_coverage`` < 1:
    the monitor missed the plant's final report). ``lost_pct``: per topic, state samples
    published but not received by the monitor (published = steps - missed periods), and
    for every other topic the state samples the monitor received without that topic's
    message (``monitor_coverage`` < 1: the monitor stopped before the last samples).
    CPU [% of one core]: ``cpu_pct`` over the process's life / the run's wall time,
    ``cpu_loop_pct`` over the plant's loop (``window``); totals leave the monitor out.
    """
    suite = doc.get('suite', {})
    plant = suite.get('diagnostics', {}).get('plant_simulator', {})
    wall = _num(suite.get('wall_time_s')) or wall_s
    latency = {q: _num(plant.get(f'run_latency_{q}_ms')) for q in ('p50', 'p99', 'p999', 'max')}
    seen = _num(plant.get('sample'))
    covered = int(seen) + 1 if seen is not None else None
    coverage = covered / steps if covered is not None and steps else None
    if final is not None and 'missed_periods' in final:
        missed = int(final['missed_periods'])
        late = int(final.get('late_currents', 0))
        base = int(final.get('samples', steps)) or steps
    else:
        missed = int(_num(plant.get('missed_periods')) or 0)
        late = int(_num(plant.get('late_currents')) or 0)
        base = covered or steps
    samples = int(suite.get('samples', 0))
    gaps = int(suite.get('state_gaps', 0))
    published = max(base - missed, 0)
    lost = {'state': 100.0 * max(published - samples, 0) / published if published else None}
    for topic, n in suite.get('missing', {}).items():
        lost[topic] = 100.0 * n / samples if samples else None
    cpu: dict[str, float | None] = {}
    cpu_loop: dict[str, float | None] = {}
    rss: dict[str, float] = {}
    for name, p in sorted(procs.items()):
        cpu[name] = 100.0 * p['cpu_s'] / wall if wall else None
        rss[name] = p['rss_peak'] / MB
        if window is not None:
            spent = [cpu_in_window(s, *window) for s in p.get('series', [])]
            known = [s for s in spent if s is not None]
            cpu_loop[name] = (100.0 * sum(known) / (window[1] - window[0])
                              if known else None)
    nodes = [n for n in procs if n != MONITOR]

    def total(d: Mapping[str, float | None]) -> float | None:
        vals = [v for v in (d.get(n) for n in nodes) if v is not None]
        return sum(vals) if vals else None

    lost_known = [v for v in lost.values() if v is not None]
    # run.json's count: the trip a finished run ends on (the plant stopped) left out
    trips = {name: int(n) for name, n in suite.get('watchdog_trips', {}).items()}
    return {
        'watchdog_trips': sum(trips.values()) if trips else None,
        'watchdog_trips_by_node': trips,
        'latency_ms': latency,
        'steps': steps, 'samples': samples, 'missed_periods': missed, 'late_currents': late,
        'missed_pct': 100.0 * missed / base if base else None,
        'late_pct': 100.0 * late / base if base else None,
        'missed_late_pct': 100.0 * (missed + late) / base if base else None,
        'diagnostics_coverage': coverage,
        'monitor_coverage': (samples + gaps) / steps if steps and samples else None,
        'lost_pct': lost, 'lost_max_pct': max(lost_known) if lost_known else None,
        'cpu_pct': cpu, 'cpu_loop_pct': cpu_loop, 'rss_peak_mb': rss,
        'cpu_total_pct': total(cpu), 'cpu_loop_total_pct': total(cpu_loop) if window else None,
        'rss_total_mb': sum(rss[n] for n in nodes) if nodes else None,
        'wall_s': wall, 'loop_s': window[1] - window[0] if window else None,
    }


def start_run(args: Sequence[str], env: Mapping[str, str]) -> subprocess.Popen:
    """Start ``mre ARGS`` as a subprocess (stdout and stderr on pipes the caller drains)."""
    return subprocess.Popen([sys.executable, '-m', 'mre_control.cli', *args], env=dict(env),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            stdin=subprocess.DEVNULL)


def stop_run(proc: subprocess.Popen, grace: float = 20.0) -> None:
    """Stop a run we started: SIGINT (mre run stops its nodes cleanly), then SIGKILL."""
    if proc.poll() is not None:
        return
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=grace)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


@dataclass
class SampledRun:
    """An ``mre`` subprocess run to its end, its process tree sampled from outside."""

    returncode: int | None
    timed_out: bool
    stdout: str
    stderr: str
    wall_s: float
    rusage_cpu_s: float
    """CPU [s] of the whole reaped tree (``getrusage(RUSAGE_CHILDREN)`` delta), exact."""
    procs: dict[str, dict[str, Any]]
    """:meth:`TreeSampler.by_name`."""


def sampler_cpus(cfg: SuiteConfig) -> frozenset[int]:
    """The CPUs the bench's own sampling runs on during a run of ``cfg``: the side's of
    the run's CPU plan (:mod:`mre_control.ros.cpus`), off the loop's CPU like every process
    off the loop; empty (anywhere) where the run pins nothing."""
    plan = resolve_plan(cfg.cpus or AUTO, os.sched_getaffinity(0), cfg.rate_hz,
                        cfg.layout, cfg.rt_priority)
    return plan.side if plan is not None else frozenset()


def sampled_run(args: Sequence[str], env: Mapping[str, str], timeout: float,
                period: float = SAMPLE_PERIOD,
                on_sample: Callable[[], None] | None = None,
                cpus: frozenset[int] = frozenset()) -> SampledRun:
    """Run ``mre ARGS``, sampling its process tree every ``period`` s (or calling
    ``on_sample`` between samples, which then paces the loop); stopped after
    ``timeout`` s. ``cpus``: where this process's threads run meanwhile
    (:func:`sampler_cpus`; set after the run started, which keeps every CPU, and
    restored at the end)."""
    import threading
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.monotonic()
    proc = start_run(args, env)
    home = os.sched_getaffinity(0)
    if cpus:         # every thread of the bench (a soak's listener has DDS threads)
        each_thread(lambda tid: os.sched_setaffinity(tid, cpus))
    sampler = TreeSampler(proc.pid)
    chunks: dict[str, list[str]] = {'stdout': [], 'stderr': []}
    # Drain the pipes on threads: a full pipe would block mre run.
    readers = [threading.Thread(target=lambda s=s, k=k: chunks[k].append(s.read()),
                                daemon=True)
               for k, s in (('stdout', proc.stdout), ('stderr', proc.stderr))]
    for r in readers:
        r.start()
    timed_out = False
    try:
        while proc.poll() is None:
            sampler.sample()
            if time.monotonic() - t0 > timeout:
                timed_out = True
                break
            if on_sample is not None:
                on_sample()
            else:
                time.sleep(period)
    finally:
        stop_run(proc)
        for r in readers:
            r.join(timeout=5.0)
        if cpus:
            each_thread(lambda tid: os.sched_setaffinity(tid, home))
    wall = time.monotonic() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return SampledRun(proc.returncode, timed_out, ''.join(chunks['stdout']),
                      ''.join(chunks['stderr']), wall,
                      (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime),
                      sampler.by_name())


def run_record(cfg: SuiteConfig, out: Path, duration: float, run: SampledRun
               ) -> dict[str, Any]:
    """The JSON record of one run of ``cfg`` (``figures`` if run.json was written)."""
    import json
    record: dict[str, Any] = {
        'config': cfg.key, 'rate_hz': cfg.rate_hz, 'single_process': cfg.single_process,
        'split': cfg.split,
        'executor': cfg.executor, 'transport': cfg.transport or default_transport(),
        'record': cfg.record,
        'duration_s': duration,
        'out': str(out), 'returncode': run.returncode, 'timed_out': run.timed_out,
        'bench_wall_s': run.wall_s, 'rusage_cpu_s': run.rusage_cpu_s,
        'processes': {n: {'pids': p['pids'], 'cpu_s': p['cpu_s'],
                          'rss_peak_mb': p['rss_peak'] / MB} for n, p in run.procs.items()},
    }
    run_json = out / 'run.json'
    try:
        doc = json.loads(run_json.read_text()) if run_json.exists() else None
    except ValueError:
        doc = None
    end = doc.get('suite', {}).get('end') if doc else None
    record['ok'] = bool(run.returncode == 0 and doc is not None and end == 'finished')
    if not record['ok']:
        tail = ' | '.join(run.stderr.strip().splitlines()[-5:])
        record['error'] = (f'exit code {run.returncode}'
                           f'{", timed out" if run.timed_out else ""}, end={end}: {tail}')
    if doc is not None:
        log = plant_log(out / 'logs')
        window = ((log['start'], log['end']) if log['start'] is not None
                  and log['end'] is not None and log['end'] > log['start'] else None)
        figs = run_figures(doc, run.procs, int(round(duration * cfg.rate_hz)), window,
                           wall_s=run.wall_s, final=log['final'])
        # Everything incl. the monitor and start-up, exact: the reaped tree's rusage.
        figs['cpu_all_rusage_pct'] = (100.0 * run.rusage_cpu_s / figs['wall_s']
                                      if figs['wall_s'] else None)
        record['figures'] = figs
        record['loop_window'] = list(window) if window else None
    return record


def run_once(cfg: SuiteConfig, out: Path, duration: float,
             env: Mapping[str, str] | None = None) -> dict[str, Any]:
    """One ``mre run`` of ``cfg`` into ``out``, sampled from outside; its record."""
    run = sampled_run(cfg.run_args(out, duration),
                      suite_env(cfg.executor, env, cfg.rt_priority, cfg.transport),
                      duration + RUN_TIMEOUT_EXTRA, cpus=sampler_cpus(cfg))
    return run_record(cfg, out, duration, run)


# --- the matrix -------------------------------------------------------------------------
@dataclass(frozen=True)
class Goal:
    """A real-time goal: ``figure`` of configuration ``config`` at most ``limit``."""

    what: str
    config: str
    figure: str
    limit: float
    unit: str


GOALS = (
    Goal('multi-process end-to-end p99', SuiteConfig().key, 'latency_ms.p99', 1.0, 'ms'),
    Goal('multi-process missed or late periods', SuiteConfig().key, 'missed_late_pct', 0.1,
         '%'),
    Goal('multi-process lost messages (worst topic)', SuiteConfig().key, 'lost_max_pct', 0.1,
         '%'),
    Goal('multi-process total CPU (loop)', SuiteConfig().key, 'cpu_loop_total_pct', 100.0,
         '% of one core'),
    Goal('single-process end-to-end p99', SuiteConfig(single_process=True).key,
         'latency_ms.p99', 0.5, 'ms'),
)
"""The real-time goals at 1000 Hz, real time, recording on (the default executor)."""


ALSO_FOR = (SuiteConfig(rt_priority=0), SuiteConfig(split=True),
            SuiteConfig(split=True, rt_priority=0), SuiteConfig(cpus='none', rt_priority=0),
            SuiteConfig(single_process=True, rt_priority=0))
"""Where the goals are evaluated too, beside the default (the goals are stated for the
default layout and scheduling): its layout or process layout's goals (multi-process:
the first four; single-process: the last) for each of these configurations."""


def goals_for(cfg: SuiteConfig) -> tuple[Goal, ...]:
    """:data:`GOALS` for ``cfg`` instead of the default of its layout."""
    default = SuiteConfig(single_process=cfg.single_process).key
    return tuple(Goal(g.what, cfg.key, g.figure, g.limit, g.unit) for g in GOALS
                 if g.config == default)


def evaluate_also(summary: Mapping[str, Mapping[str, Any]]) -> list[dict[str, Any]]:
    """The goals for :data:`ALSO_FOR`'s configurations that were measured."""
    return [g for cfg in ALSO_FOR if cfg.key in summary
            for g in evaluate_goals(summary, goals_for(cfg))]


def evaluate_goals(summary: Mapping[str, Mapping[str, Any]], goals: Sequence[Goal] = GOALS
                   ) -> list[dict[str, Any]]:
    """Each goal with the measured median (and spread) and ``met`` / ``not met`` /
    ``not measured``."""
    out = []
    for g in goals:
        s = summary.get(g.config, {}).get('figures', {}).get(g.figure)
        verdict = 'not measured' if s is None else (
            'met' if s['median'] <= g.limit else 'not met')
        out.append({'goal': g.what, 'config': g.config, 'figure': g.figure,
                    'limit': g.limit, 'unit': g.unit, 'measured': s, 'verdict': verdict})
    return out


def fmt_stat(s: Mapping[str, float] | None, digits: int = 3) -> str:
    """``median (min–max)``, or ``n/a``; a single run shows just its value."""
    if s is None:
        return 'n/a'

    def f(x: float) -> str:
        return f'{x:.{digits}g}'
    if s['n'] == 1 or s['min'] == s['max']:
        return f(s['median'])
    return f'{f(s["median"])} ({f(s["min"])}–{f(s["max"])})'


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A Markdown table (pastes into docs/benchmarks.md)."""
    lines = ['| ' + ' | '.join(header) + ' |', '|' + '---|' * len(header)]
    lines += ['| ' + ' | '.join(r) + ' |' for r in rows]
    return '\n'.join(lines)


MAIN_COLUMNS = (
    ('p50 ms', 'latency_ms.p50'), ('p99 ms', 'latency_ms.p99'),
    ('p99.9 ms', 'latency_ms.p999'), ('max ms', 'latency_ms.max'),
    ('missed+late %', 'missed_late_pct'), ('lost % (worst topic)', 'lost_max_pct'),
    ('CPU % loop', 'cpu_loop_total_pct'), ('CPU % life', 'cpu_total_pct'),
    ('RSS MB', 'rss_total_mb'), ('watchdog trips', 'watchdog_trips'),
)


def format_suite(summary: Mapping[str, Mapping[str, Any]],
                 goals: Sequence[Mapping[str, Any]] | None = None,
                 also: Sequence[Mapping[str, Any]] | None = None) -> str:
    """The suite's tables (Markdown): main figures, CPU and RSS per node, lost messages
    per topic, the recorder's overhead, the goals (``also``: for other configurations,
    :func:`evaluate_also`)."""
    out = []
    rows = []
    for key, e in summary.items():
        figs = e['figures']
        n = f'{e["runs"] - e["failed"]}' + (f' ({e["failed"]} failed)' if e['failed'] else '')
        rows.append([key, n] + [fmt_stat(figs.get(path)) for _, path in MAIN_COLUMNS])
    out.append(markdown_table(['configuration', 'n'] + [c for c, _ in MAIN_COLUMNS], rows))

    def per(prefix: str) -> list[str]:
        names: list[str] = []
        for e in summary.values():
            for path in e['figures']:
                if path.startswith(prefix + '.') and path[len(prefix) + 1:] not in names:
                    names.append(path[len(prefix) + 1:])
        return names

    nodes = per('cpu_loop_pct') or per('cpu_pct')
    if nodes:
        def cell(figs: Mapping[str, Any], n: str) -> str:
            cpu, rss = figs.get(f'cpu_loop_pct.{n}'), figs.get(f'rss_peak_mb.{n}')
            return '—' if cpu is None and rss is None else f'{fmt_stat(cpu)} / {fmt_stat(rss)}'
        rows = [[key] + [cell(e['figures'], n) for n in nodes] for key, e in summary.items()]
        out.append('\nCPU % of one core over the loop / peak RSS MB, per process '
                   '(monitor = the mre run process, not in the totals):\n')
        out.append(markdown_table(['configuration'] + nodes, rows))
    topics = per('lost_pct')
    if topics:
        rows = [[key] + [fmt_stat(e['figures'].get(f'lost_pct.{t}')) for t in topics]
                for key, e in summary.items()]
        out.append('\nMessages lost per topic, % (state: of the samples published; others: '
                   'of the state samples received):\n')
        out.append(markdown_table(['configuration'] + topics, rows))
    overhead = []
    for key, e in summary.items():
        if not key.endswith(' no-record'):
            continue
        rec = summary.get(key[:-len(' no-record')])
        if rec is None:
            continue
        pair = []
        for what, path, unit in (('CPU loop', 'cpu_loop_total_pct', '% of a core'),
                                 ('p99', 'latency_ms.p99', 'ms'),
                                 ('missed+late', 'missed_late_pct', '%')):
            a, b = rec['figures'].get(path), e['figures'].get(path)
            if a is not None and b is not None:
                pair.append(f'{what} {a["median"]:.3g} vs {b["median"]:.3g} {unit} '
                            f'({a["median"] - b["median"]:+.3g})')
        if pair:
            overhead.append(f'* recorder, {key[:-len(" no-record")]}: with vs without: '
                            + '; '.join(pair))
    notes = []
    for key, e in summary.items():
        mon, diag = (e['figures'].get(k) for k in ('monitor_coverage', 'diagnostics_coverage'))
        if mon is not None and mon['min'] < 0.99:
            notes.append(f'* {key}: the run monitor took in only {100 * mon["min"]:.0f} % '
                         'of the steps in its worst run (it fell behind: "lost" counts that '
                         'too)')
        if diag is not None and diag['min'] < 0.99:
            notes.append(f'* {key}: the plant\'s last /diagnostics in run.json covered only '
                         f'{100 * diag["min"]:.0f} % of the run in its worst run (latency '
                         'quantiles are of that part; missed/late are from the plant\'s log)')
    if notes:
        out.append('\nCaveats:\n')
        out.extend(notes)
    if overhead:
        out.append('\nRecorder overhead (medians):\n')
        out.extend(overhead)
    if goals:
        rows = [[g['goal'], f'≤ {g["limit"]:g} {g["unit"]}', fmt_stat(g['measured']),
                 g['verdict']] for g in goals]
        out.append(f'\nReal-time goals ({SuiteConfig().key} / single-process, recording '
                   'on; median):\n')
        out.append(markdown_table(['goal', 'target', 'measured', 'verdict'], rows))
    if also:
        rows = [[g['config'], g['goal'], f'≤ {g["limit"]:g} {g["unit"]}',
                 fmt_stat(g['measured']), g['verdict']] for g in also]
        out.append('\nThe same goals for the other configurations measured (real-time '
                   'priority, the split layout, --cpus none):\n')
        out.append(markdown_table(['configuration', 'goal', 'target', 'measured',
                                   'verdict'], rows))
    return '\n'.join(out)


def _progress_line(i: int, total: int, rep: int, rec: Mapping[str, Any]) -> str:
    head = f'[{i}/{total}] {rec["config"]}, repeat {rep + 1}: '
    if not rec.get('ok'):
        return head + f'FAILED ({rec.get("error", "?")})'
    f = rec['figures']

    def g(x: float | None, unit: str) -> str:
        return 'n/a' if x is None else f'{x:.3g}{unit}'
    lat = f['latency_ms']
    return head + (f'p50 {g(lat["p50"], " ms")}, p99 {g(lat["p99"], " ms")}, missed+late '
                   f'{g(f["missed_late_pct"], " %")}, lost {g(f["lost_max_pct"], " %")}, '
                   f'CPU loop {g(f["cpu_loop_total_pct"], " %")}, watchdog trips '
                   f'{g(f.get("watchdog_trips"), "")}')


def run_suite(configs: Sequence[SuiteConfig], repeats: int = 5, duration: float = 5.0,
              runs_dir: Path | None = None, env: Mapping[str, str] | None = None,
              log: Callable[[str], None] = print) -> dict[str, Any]:
    """Every configuration ``repeats`` times, round robin; the runs, their summary and
    the goals. Runs go to ``runs_dir`` (kept) or a temporary directory (removed)."""
    base, tmp = _runs_base(runs_dir, 'mre-bench-')
    plan = schedule(configs, repeats)
    runs = []
    load0 = os.getloadavg()
    t0 = time.time()
    try:
        for i, (rep, cfg) in enumerate(plan, 1):
            rec = run_once(cfg, base / f'{i:03d}-{cfg.slug}-r{rep + 1}', duration, env)
            rec['repeat'] = rep
            rec['loadavg'] = os.getloadavg()
            runs.append(rec)
            log(_progress_line(i, len(plan), rep, rec))
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    summary = summarize(runs)
    return {'duration_s': duration, 'repeats': repeats, 'configs': [c.key for c in configs],
            'runs_dir': None if tmp else str(base), 'loadavg_start': load0,
            'loadavg_end': os.getloadavg(), 'elapsed_s': time.time() - t0,
            'runs': runs, 'summary': summary, 'goals': evaluate_goals(summary),
            'goals_also': evaluate_also(summary)}


# --- soak -------------------------------------------------------------------------------
class DiagnosticsListener:
    """Subscribes to /diagnostics from the bench process (a private rclpy context) and
    keeps ``(time.time(), status name, {key: value})`` of every status received."""

    def __init__(self) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions
        self._rclpy = rclpy
        self.context = Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node('mre_bench_soak', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.records: list[tuple[float, str, dict[str, str]]] = []
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on, 50)

    def _on(self, msg: Any) -> None:
        now = time.time()
        for status in msg.status:
            self.records.append((now, status.name.lstrip('/'),
                                 {kv.key: kv.value for kv in status.values}))

    def spin_for(self, seconds: float) -> None:
        """Process messages for ``seconds``."""
        end = time.monotonic() + seconds
        while True:
            left = end - time.monotonic()
            if left <= 0:
                return
            self.executor.spin_once(timeout_sec=min(left, 0.1))

    def close(self) -> None:
        self.executor.remove_node(self.node)
        self.executor.shutdown()
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)


def soak_figures(procs: Mapping[str, Mapping[str, Any]],
                 diagnostics: Sequence[tuple[float, str, Mapping[str, str]]],
                 window: tuple[float, float] | None) -> dict[str, Any]:
    """Memory, CPU and latency over time of a soak run.

    Per process: RSS first / last / peak [MB], the least-squares RSS slope over the
    loop after :data:`SOAK_WARMUP_S` [MB/hour], CPU [% of one core] over the loop and per
    sampling interval. Latency: the plant's per-window (about 1 s) p50 / p99 from
    /diagnostics, as a series and summarised per half of the run.
    """
    out: dict[str, Any] = {'processes': {}, 'latency': {}}
    for name, p in sorted(procs.items()):
        series = max(p.get('series', [[]]), key=len)     # the longest-lived process
        if not series:
            continue
        t = [s[0] for s in series]
        rss = [s[2] / MB for s in series]
        lo, hi = window if window else (t[0], t[-1])
        warm = lo + min(SOAK_WARMUP_S, 0.5 * (hi - lo))
        after = [(a, b) for a, b in zip(t, rss) if warm <= a <= hi]
        k = (slope([a / 3600.0 for a, _ in after], [b for _, b in after])
             if len(after) >= 2 else None)
        cpu_series = [((ta + tb) / 2 - lo, 100.0 * (cb - ca) / (tb - ta))
                      for (ta, ca, _), (tb, cb, _) in zip(series, series[1:]) if tb > ta]
        spent = cpu_in_window(series, lo, hi)
        out['processes'][name] = {
            'rss_first_mb': rss[0], 'rss_last_mb': rss[-1], 'rss_peak_mb': max(rss),
            'rss_slope_mb_per_hour': k, 'rss_slope_from_s': warm - lo,
            'rss_trend': None if k is None else (
                'flat' if abs(k) <= RSS_FLAT_MB_PER_HOUR else 'grows' if k > 0 else 'shrinks'),
            'cpu_loop_pct': 100.0 * spent / (hi - lo) if spent is not None and hi > lo
            else None,
            'cpu_series_pct': cpu_series,
            'rss_series_mb': [(a - lo, b) for a, b in zip(t, rss)],
        }
    plant = [(t, v) for t, name, v in diagnostics if name == 'plant_simulator']
    lat = [(t - (window[0] if window else plant[0][0]), _num(v.get('latency_p50_ms')),
            _num(v.get('latency_p99_ms'))) for t, v in plant] if plant else []
    lat = [x for x in lat if x[1] is not None]
    out['latency']['series_ms'] = lat
    if window is not None:                    # the loop only: [0, its length]
        lat = [x for x in lat if 0.0 <= x[0] <= window[1] - window[0] + 1.0]
    if lat:
        span = window[1] - window[0] if window is not None else lat[-1][0]
        halves = {'first_half': [x for x in lat if x[0] < span / 2],
                  'second_half': [x for x in lat if x[0] >= span / 2]}
        for half, xs in halves.items():
            out['latency'][half] = {'window_p50_ms': stat(x[1] for x in xs),
                                    'window_p99_ms': stat(x[2] for x in xs)}
    return out


def run_soak(seconds: float = 600.0, interval: float = 5.0, rate_hz: float = GOAL_RATE,
             runs_dir: Path | None = None, env: Mapping[str, str] | None = None,
             log: Callable[[str], None] = print, record: bool = True) -> dict[str, Any]:
    """One real-time run at ``rate_hz`` (recording, or not) for ``seconds``, sampled
    every ``interval`` s (RSS and CPU per process; the plant's latency from
    /diagnostics)."""
    cfg = SuiteConfig(rate_hz, record=record)
    env = suite_env(cfg.executor, env, cfg.rt_priority, cfg.transport)
    for key in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE'):
        os.environ[key] = env[key]            # the listener must be on the run's domain
    base, tmp = _runs_base(runs_dir, 'mre-soak-')
    listener = DiagnosticsListener()
    load0 = os.getloadavg()
    t_next = [time.monotonic() + 60.0]

    def between_samples() -> None:
        listener.spin_for(interval)
        if time.monotonic() >= t_next[0]:
            t_next[0] += 60.0
            last = [v for _, n, v in listener.records if n == 'plant_simulator']
            if last:
                v = last[-1]
                log(f'soak: sample {v.get("sample")}, window p50 {v.get("latency_p50_ms")} '
                    f'ms, p99 {v.get("latency_p99_ms")} ms, missed {v.get("missed_periods")}')
    try:
        out = base / 'soak'
        run = sampled_run(cfg.run_args(out, seconds), env, seconds + RUN_TIMEOUT_EXTRA + 300.0,
                          on_sample=between_samples, cpus=sampler_cpus(cfg))
        rec = run_record(cfg, out, seconds, run)
        window = tuple(rec['loop_window']) if rec.get('loop_window') else None
        figs = soak_figures(run.procs, listener.records, window)  # type: ignore[arg-type]
    finally:
        listener.close()
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    return {'seconds': seconds, 'interval_s': interval, 'rate_hz': rate_hz, 'record': record,
            'runs_dir': None if tmp else str(base), 'loadavg_start': load0,
            'loadavg_end': os.getloadavg(), 'run': rec, 'soak': figs,
            'diagnostics_received': len(listener.records)}


def format_soak(result: Mapping[str, Any]) -> str:
    """The soak's summary table (Markdown)."""
    figs = result['soak']
    rows = []
    for name, p in figs['processes'].items():
        k = p['rss_slope_mb_per_hour']
        rows.append([name, f'{p["rss_first_mb"]:.1f}', f'{p["rss_last_mb"]:.1f}',
                     f'{p["rss_peak_mb"]:.1f}', 'n/a' if k is None else f'{k:+.2f}',
                     f'{p["rss_trend"]}',
                     'n/a' if p['cpu_loop_pct'] is None else f'{p["cpu_loop_pct"]:.1f}'])
    warm = next((p['rss_slope_from_s'] for p in figs['processes'].values()), SOAK_WARMUP_S)
    out = [f'soak: {result["seconds"]:g} s at {result["rate_hz"]:g} Hz, '
           f'{"recording" if result.get("record", True) else "not recording"}, sampled '
           f'every {result["interval_s"]:g} s; RSS slope from {warm:g} s of the loop on '
           f'(flat: at most {RSS_FLAT_MB_PER_HOUR:g} MB/hour)',
           markdown_table(['process', 'RSS first MB', 'RSS last MB', 'RSS peak MB',
                           'RSS slope MB/hour', 'trend', 'CPU % loop'], rows)]
    lat = figs['latency']
    if 'first_half' in lat:
        out.append('\nplant latency sample -> current applied, per ~1 s window '
                   '(median (min–max) over the windows):\n')
        out.append(markdown_table(
            ['half', 'window p50 ms', 'window p99 ms'],
            [[h, fmt_stat(lat[h]['window_p50_ms']), fmt_stat(lat[h]['window_p99_ms'])]
             for h in ('first_half', 'second_half')]))
    run = result['run']
    if run.get('figures'):
        f = run['figures']
        lm = f['latency_ms']

        def g(x: float | None) -> str:
            return 'n/a' if x is None else f'{x:.3g}'
        out.append(f'\nwhole run: p50 {g(lm["p50"])} ms, p99 {g(lm["p99"])} ms, p99.9 '
                   f'{g(lm["p999"])} ms, max {g(lm["max"])} ms; missed+late '
                   f'{g(f["missed_late_pct"])} %; lost (worst topic) {g(f["lost_max_pct"])} %;'
                   f' CPU loop total {g(f["cpu_loop_total_pct"])} % of one core')
    if not run.get('ok'):
        out.append(f'\nthe run FAILED: {run.get("error")}')
    return '\n'.join(out)
