"""``mre run``: start the node suite, collect the run, stop it cleanly, print the metrics.

The nodes of :data:`mre_control.runtime.suite.NODES` run as separate processes (``--layout
nodes``, the default), as the plant and the controller side (``--layout split``), or all
in one process on one executor, the recorder with them (``--single-process``), each with
``--ros-args --params-file PACKAGE [--params-file FILE ...] --params-file OVERRIDES``:
PACKAGE is the package's config/mre_control.yaml, each FILE one of ``--params`` in
order, OVERRIDES the run's command-line settings, written into node sections of
``OUT/params_overrides.yaml`` (a ``-p`` override is a ``/**`` entry, which a node
section of a params file would beat). A table at start-up (and ``params`` in run.json)
says which file's value each node takes of every parameter a FILE sets, and a warning
names the ``/**`` entries of a FILE that a node's own section in an earlier file beats.
A monitor node in this process collects the nodes' /diagnostics; the samples come from
the run's bag after the run (streamed, so the monitor adds no subscriber to the loop's
topics), or from the monitor's own subscriptions with ``--no-record`` (and after a
recorder died), written to ``timeseries.csv`` as they come (:mod:`mre_control.bag.stream`:
memory does not grow with the run), with the ride metrics kept as running figures. At
the end the whole set of metrics (:func:`mre_sim.simulation.run_all_metrics`, the
comfort weighting needs the whole series) is computed from the finished timeseries.csv,
``run.json`` is written like `mre simulate` writes one and the metrics are printed. A
full disk is reported in one line and the run ends with exit code 1
(docs/reliability.md, "A full disk"): the metrics are then the running ones.

Reliability and isolation (docs/reliability.md): every run gets its own DDS domain id
(``--domain-id``: ``$ROS_DOMAIN_ID`` if set, else a free id from :data:`AUTO_DOMAIN_IDS`
held with a lock file for the run's lifetime) and localhost-only discovery; the child
pids are kept in ``OUT/pids.json``; ``--respawn`` restarts a node that dies, with an
exponential back-off, and lists each restart in run.json (``suite.restarts``).
"""
from __future__ import annotations

import argparse
import json
import math
import os
from pathlib import Path
import signal
import subprocess
import sys
import time
from typing import Any, Mapping, Sequence

from mre_control.cli.parser import fail, summary
from mre_control.cli.simulate import SCENARIO_HELP, STRATEGY_HELP
from mre_control.core.controller import STRATEGIES
from mre_control.core.errors import ParameterError, unknown_key
from mre_control.ros.cpus import (
    AUTO,
    AUTO_MAX_RATE_HZ,
    CPUS_ENV,
    CpuPlan,
    env_rt_priority,
    parse_plan,
    resolve_plan,
)
from mre_control.runtime.domain import DomainLease, local_dds_env, resolve_domain
from mre_control.runtime.suite import (
    LAYOUT_LABELS,
    LAYOUTS,
    SIDE_PROCESS,
    SINGLE_PROCESS_MODULE,
    SINGLE_PROCESS_NODES,
    SINGLE_PROCESS_RECORD,
)
from mre_sim.rig_loop import SENSOR_CHOICES, sensor_grade
from mre_sim.simulation import SCENARIOS

STOP_SIGNALS = ((signal.SIGINT, 5.0), (signal.SIGTERM, 3.0), (signal.SIGKILL, 2.0))
"""How a run stops its processes: each signal, then that long [s] to exit."""
TAIL_S = 0.5
"""Seconds the monitor keeps collecting after the plant ends (last messages in flight)."""
TAIL_MAX_S, TAIL_QUIET_S = 5.0, 0.25
"""... and longer while its queues still deliver (an overloaded monitor falls behind):
until nothing new arrived for TAIL_QUIET_S, at most TAIL_MAX_S [s]."""
RESPAWN_DELAY = 0.5
"""Default delay before the first restart of a node [s]; it doubles with every restart."""
RESPAWN_DELAY_MAX = 8.0
"""Cap of the restart delay [s]."""
RESPAWN_MAX = 5
"""Default number of restarts per node and run."""


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``mre run`` to the ``mre`` parser."""
    p = sub.add_parser('run', help='start the ROS 2 node suite, record, print the metrics',
                       description=summary(__doc__))
    p.add_argument('--scenario', choices=sorted(SCENARIOS), default=None,
                   help=f"{SCENARIO_HELP} (default: the params file's, bump)")
    p.add_argument('--strategy', choices=STRATEGIES, default=None,
                   help=f"{STRATEGY_HELP} (default: the params file's, proposed)")
    p.add_argument('--duration', type=float, default=None,
                   help="simulated time [s] (default: the scenario's; 0: until Ctrl-C)")
    p.add_argument('--rate', type=float, default=None,
                   help="control rate [Hz] (default: the params file's, 1000)")
    p.add_argument('--lockstep', action='store_true',
                   help='the plant waits for the current of every sample (deterministic; '
                        'equals mre simulate sample for sample)')
    p.add_argument('--params', action='extend', nargs='+', default=[], metavar='FILE',
                   help='ROS 2 params files layered after the package\'s '
                        'config/mre_control.yaml, in order. A node\'s own section beats /** '
                        'in any file order: name the node (plant_simulator: '
                        'ros__parameters: plant: ...); a table says which value won '
                        '(default: none, the package file alone)')
    p.add_argument('--sensors', choices=SENSOR_CHOICES, default='ideal',
                   help='ideal (default): the plant publishes its true state on /mre/state; '
                        'typical, poor: the plant publishes raw sensor signals of that grade '
                        'and its truth on /mre/state_truth, and the state_estimator node '
                        'publishes /mre/state (docs/hardware.md); rig: typical')
    plant = p.add_mutually_exclusive_group()
    plant.add_argument('--plant', choices=('simulator', 'external'), default='simulator',
                       help='external: leave plant_simulator out, for a rig driver that '
                            'publishes the sensor topics (or /mre/state) and takes '
                            '/mre/current_cmd; the run then lasts --duration s of wall time '
                            '(0: until Ctrl-C)')
    plant.add_argument('--no-plant', dest='plant', action='store_const', const='external',
                       help='= --plant external')
    p.add_argument('--set', action='append', default=[], metavar='KEY=VALUE',
                   help='override a parameter as in mre simulate, repeatable: k_sliding=5, '
                        'plant.ms=2.5, nominal.k0a=2e4, observer.c6=2, road.height=0.01, '
                        'substeps=4, plant_set=table1_literal_si, and any node parameter '
                        'such as watchdog_timeout=0.01; an unknown key lists the valid ones '
                        '(default: none)')
    rec = p.add_mutually_exclusive_group()
    rec.add_argument('--bag', default=None, metavar='DIR',
                     help='record the rosbag2 (MCAP) bag into this directory (default: '
                          'OUT/bag)')
    rec.add_argument('--no-record', action='store_true', help='do not record a bag')
    p.add_argument('--foxglove', nargs='?', type=int, const=8765, default=None,
                   metavar='PORT', help='also serve the topics live to Foxglove on '
                                        'ws://127.0.0.1:PORT (default 8765; docs/live.md)')
    p.add_argument('--rt-priority', type=_rt_priority, default=None, metavar='N',
                   help='SCHED_FIFO priority 1..99 for the plant, controller and driver '
                        '(the other processes, this one included, get SCHED_FIFO 1), and '
                        'mlockall; needs CAP_SYS_NICE or root, else one warning and normal '
                        'scheduling; 0: normal scheduling (default: $MRE_RT_PRIORITY, '
                        'else 50)')
    p.add_argument('--cpus', type=_cpus, default=None, metavar='auto|none|LOOP[/SIDE]',
                   help='CPUs of the loop\'s processes (plant, controller, driver) and of '
                        'the rest, such as 1/0; auto: the loop on one CPU and the rest on '
                        f'the others up to {AUTO_MAX_RATE_HZ:g} Hz, with two CPUs or more, '
                        'without --rt-priority and not in one process (default: $MRE_CPUS, '
                        'else auto)')
    p.add_argument('--layout', choices=sorted(LAYOUTS), default=None,
                   help='the suite\'s processes: nodes (one per node, default), split (the '
                        'plant; the observer, controller and driver in a second), single '
                        '(= --single-process)')
    p.add_argument('--single-process', action='store_true',
                   help='all nodes, and the recorder, in one process on one executor')
    p.add_argument('--respawn', action='store_true',
                   help='restart a node process that dies (not the plant: its exit ends '
                        'the run), with an exponential back-off')
    p.add_argument('--respawn-delay', type=_non_negative, default=RESPAWN_DELAY,
                   metavar='SECONDS', help='delay before the first restart of a node; '
                   f'doubles with each restart, at most {RESPAWN_DELAY_MAX:g} s '
                   f'(default {RESPAWN_DELAY:g})')
    p.add_argument('--respawn-max', type=_non_negative_int, default=RESPAWN_MAX, metavar='N',
                   help=f'restarts per node; its next death counts as without --respawn '
                        f'(default {RESPAWN_MAX})')
    p.add_argument('--domain-id', default=None, metavar='N|auto',
                   help='DDS domain of the run (default: $ROS_DOMAIN_ID if set, else auto: '
                        'a free id in 1..101, held for the run)')
    p.add_argument('--out', default='out/run', metavar='DIR',
                   help='output directory (OUT): timeseries.csv, run.json, the bag, '
                        'params_overrides.yaml, pids.json and logs/')
    p.add_argument('--quiet', action='store_true', help='no progress display')
    p.set_defaults(func=run_command)


def run_layout(args: argparse.Namespace) -> str:
    """The run's :data:`~mre_control.runtime.suite.LAYOUTS` key: ``--layout``, or ``single``
    for ``--single-process``. ValueError if the two disagree."""
    layout = getattr(args, 'layout', None)
    if getattr(args, 'single_process', False):
        if layout not in (None, 'single'):
            raise ValueError(f'--single-process and --layout {layout}: give one of them')
        return 'single'
    return layout or 'nodes'


def _non_negative(text: str) -> float:
    value = float(text)
    if not (value >= 0.0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f'{text!r} is not a finite number >= 0')
    return value


def _rt_priority(text: str) -> int:
    value = _non_negative_int(text)
    if value > 99:
        raise argparse.ArgumentTypeError(f'{text!r} is not a priority in 0..99')
    return value


def _cpus(text: str) -> str:
    if text.strip().lower() != AUTO:
        try:
            parse_plan(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
    return text.strip()


def run_cpu_plan(args: argparse.Namespace, layout: str, rate_hz: float,
                 environ: Mapping[str, str]) -> CpuPlan | None:
    """The run's CPU plan (:mod:`mre_control.ros.cpus`): ``--cpus``, else ``$MRE_CPUS``,
    else ``auto``. ValueError for a malformed plan or a CPU this process may not use."""
    text = args.cpus or environ.get(CPUS_ENV, '') or AUTO
    rt_priority = (args.rt_priority if args.rt_priority is not None
                   else env_rt_priority(environ))
    return resolve_plan(text, os.sched_getaffinity(0), rate_hz, layout, rt_priority)


def _rt_fallback(args: argparse.Namespace) -> None:
    """Real time where permitted (``--rt-priority``, else ``$MRE_RT_PRIORITY``, else
    :data:`~mre_control.ros.cpus.DEFAULT_RT_PRIORITY`): where this process may not use
    SCHED_FIFO, one warning, and the run goes on with normal scheduling (``--rt-priority
    0`` for every process, so none of them warns again)."""
    from mre_control.ros.process import rt_permitted
    prio = args.rt_priority if args.rt_priority is not None else env_rt_priority(os.environ)
    if prio <= 0:
        return
    why = rt_permitted(prio)
    if why is not None:
        print(f'mre run: warning: SCHED_FIFO priority {prio} not permitted ({why}): the '
              'loop runs with normal scheduling (docs/reliability.md, "Real-time '
              'scheduling"; --rt-priority 0 runs so without this warning)', file=sys.stderr)
        args.rt_priority = 0


def _non_negative_int(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f'{text!r} is not an integer >= 0')
    return value


# --- settings -> params ---------------------------------------------------------------
def _coerce_to(spec: Any, text: Any) -> Any:
    default = spec.default
    if isinstance(text, str):
        if isinstance(default, bool):
            low = text.strip().lower()
            if low not in ('true', 'false', '1', '0'):
                raise ParameterError(spec.name, text, 'true or false')
            return low in ('true', '1')
        try:
            if isinstance(default, int):
                return int(text)
            if isinstance(default, float):
                return float(text)
        except ValueError:
            raise ParameterError(spec.name, text, f'a {type(default).__name__}') from None
        return text
    if isinstance(default, float) and not isinstance(text, bool):
        return float(text)
    return text


def setting_keys(specs: Mapping[str, Mapping[str, Any]], road_kind: str) -> list[str]:
    """The keys ``mre run --set`` accepts: every node parameter (the observer's fields as
    ``observer.<field>``, which sets the observer and the controller's copy), the options
    of the road ``road_kind`` as ``road.<option>``, and ``nominal_set``."""
    from dataclasses import fields

    from mre_control.core.observer import ObserverParams
    from mre_control.nodes.specs import OBSERVER_NODE
    from mre_sim.roads import road_defaults
    own = {f.name for f in fields(ObserverParams)}      # set through observer.<field>
    keys = {k: None for node, table in specs.items() for k in table
            if not (node == OBSERVER_NODE and k in own)}
    keys.update({'observer.lam': None, **{f'road.{k}': None for k in road_defaults(road_kind)},
                 'nominal_set': None})
    return list(keys)


def build_overrides(args: argparse.Namespace, base: dict[str, dict[str, Any]],
                    extra_readers: Sequence[str] = (), monitor_subscribes: bool = True
                    ) -> dict[str, dict[str, Any]]:
    """Node sections for the run's command-line settings (see :func:`suite.override_sections`).
    The plant waits for its state readers, by count and by name: observer, controller,
    driver, the monitor if it subscribes (``monitor_subscribes``: an unrecorded run) and
    the nodes of ``extra_readers`` (the recorder)."""
    from mre_control.core.params import parameter_set
    from mre_control.nodes.specs import LOOP_READERS, MONITOR_NODE, OBSERVER_NODE
    from mre_control.runtime.suite import (
        ALL_NODES,
        CONTROLLER,
        ESTIMATOR,
        OBSERVER,
        PLANT,
        effective_params,
        specs_of,
    )
    from mre_sim.nodes.road_sampler import format_options, parse_options
    from mre_sim.roads import road_defaults, road_options

    specs = {e.name: {s.name: s for s in specs_of(e.name)} for e in ALL_NODES}
    out: dict[str, dict[str, Any]] = {e.name: {} for e in ALL_NODES}

    eff0 = effective_params([base])
    road = parse_options(eff0[PLANT]['road'])
    scenario0 = args.scenario or eff0[PLANT]['scenario']
    road_kind = SCENARIOS[scenario0][0] if scenario0 in SCENARIOS else 'bump'

    def put(key: str, value: Any, nodes: Sequence[str] | None = None,
            shown: str | None = None) -> None:
        targets = [n for n in (nodes or specs) if key in specs[n]]
        if not targets:
            raise unknown_key(shown or key, value, setting_keys(specs, road_kind))
        for n in targets:
            try:
                out[n][key] = _coerce_to(specs[n][key], value)
            except ParameterError as exc:
                raise ParameterError(shown or key, exc.value, exc.allowed) from None

    for item in args.set:
        if '=' not in item:
            raise ParameterError('--set', item, 'of the form key=value')
        key, value = item.split('=', 1)
        group, _, name = key.partition('.')
        if group == 'road' and name:
            if name not in road_defaults(road_kind):
                raise unknown_key(key, value, setting_keys(specs, road_kind))
            road.update(road_options(road_kind, parse_options(f'{name}={value}')))
        elif group == 'controller' and name:
            put(name, value, [CONTROLLER], shown=key)
        elif group == 'observer' and name:
            put(name, value, [OBSERVER], shown=key)
            if name != 'lam':       # and the controller's own copy of the observer
                put(key, value, [CONTROLLER])
        elif group == 'plant' and name:
            put(key, value, [PLANT])
        elif key == 'nominal_set':
            for field, v in parameter_set(value).as_dict().items():
                put(f'nominal.{field}', v)
        else:
            put(key, value)
    if road != parse_options(eff0[PLANT]['road']):
        put('road', format_options(road), [PLANT])
    if args.scenario is not None:
        put('scenario', args.scenario, [PLANT])
    if args.strategy is not None:
        put('strategy', args.strategy, [CONTROLLER])
    if args.rate is not None:
        put('rate_hz', float(args.rate))
    if args.lockstep:
        put('lockstep', True)
        # Lockstep runs as fast as the loop can: the reliable writers keep a deep
        # history so the monitor (and a recorder) can fall behind without losing any.
        if 'qos_depth' not in out[PLANT]:
            put('qos_depth', 1000)
    scenario = out[PLANT].get('scenario', eff0[PLANT]['scenario'])
    duration = args.duration if args.duration is not None else SCENARIOS[scenario][2]
    put('duration', float(duration), [PLANT])
    # the recorder and the monitor read /mre/hysteresis, so the observer reads the state
    readers = [OBSERVER_NODE, *LOOP_READERS, *([MONITOR_NODE] if monitor_subscribes else []),
               *extra_readers]
    grade = sensor_grade(getattr(args, 'sensors', 'ideal'))
    if grade != 'ideal':
        # The estimator publishes /mre/state and waits for its readers; the plant waits
        # for the estimator (on the sensor topics) and for the truth's readers.
        put('sensors', grade, [PLANT, ESTIMATOR])
        put('state_source', 'estimator', [PLANT])
        put('min_subscribers', len(readers), [ESTIMATOR])
        put('wait_for_nodes', ','.join(readers), [ESTIMATOR])
        readers = [ESTIMATOR, *readers[len(LOOP_READERS) + 1:]]
    put('min_subscribers', len(readers), [PLANT])
    put('wait_for_nodes', ','.join(readers), [PLANT])
    eff = effective_params([base, out])
    if eff[CONTROLLER]['strategy'] == 'passive' and 'initial_current' not in out[PLANT]:
        # The offline loop holds passive_current from t = 0 for the passive strategy.
        put('initial_current', float(eff[CONTROLLER]['passive_current']), [PLANT, ESTIMATOR])
    return {n: v for n, v in out.items() if v}


def params_layering(layers: Sequence[Any], overrides: Any) -> dict[str, Any]:
    """How the run's params files resolve (run.json's ``params``): the files in the
    order the nodes apply them (the package's first, the run's ``overrides`` layer
    last), one row per parameter a user file (``layers[1:]``) sets saying which entry
    each node takes and which lost, and the warnings for that file's ``/**`` entries
    that a node's own section in an earlier file beats."""
    from mre_control.ros.params_files import (
        PRECEDENCE,
        resolution_table,
        resolutions,
        shadow_lines,
        shadowed,
    )
    from mre_control.runtime.suite import declared_names
    declared = declared_names()
    stack = [*layers, overrides]
    rows = resolutions(declared, stack, [layer.label for layer in layers[1:]])
    shadows = [s for node, keys in declared.items() for s in shadowed(node, keys, layers)]
    return {'files': [layer.label for layer in stack], 'rule': ' '.join(PRECEDENCE),
            'resolved': [r.as_dict() for r in rows],
            'table': resolution_table(rows) if rows else '',
            'warnings': shadow_lines(shadows),
            'lost_keys': sorted({f'{s.node}.{s.key}' for s in shadows})}


def print_layering(layering: Mapping[str, Any], stream: Any = None) -> None:
    """The start-up report of :func:`params_layering` (nothing without a user file)."""
    stream = stream or sys.stderr
    if len(layering['files']) <= 2:
        return
    print('mre run: params files, in the order the nodes apply them: '
          + ' -> '.join(layering['files']), file=stream)
    if layering['table']:
        print(layering['table'], file=stream)
    for line in layering['warnings']:
        print(f'mre run: warning: {line}', file=stream)


# --- processes ------------------------------------------------------------------------
def _parent_death_signal() -> None:  # pragma: no cover - runs in the child
    """Children get SIGTERM if `mre run` itself dies (Linux), so no node is orphaned;
    and SIGINT/SIGTERM wait, blocked, until the node's package can take them (a stop
    while the interpreter starts is then a clean exit too: ros.early)."""
    from mre_control.ros.early import block_stop_signals
    block_stop_signals()
    try:
        import ctypes
        ctypes.CDLL('libc.so.6', use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


class Process:
    """One child process of the run, its log file and how it ended.

    :meth:`restart` starts the same argv again (``--respawn``); each instance logs to
    its own file: ``NAME.log``, then ``NAME.1.log``, ``NAME.2.log``, ...
    """

    def __init__(self, name: str, argv: list[str], env: dict[str, str], log: Path):
        self.name = name
        self.argv = argv
        self.env = env
        self.first_log = log
        self.attempt = 0                     # restarts so far
        self.pending: dict[str, Any] | None = None  # run.json entry of a pending restart
        self.restart_at = 0.0                # and its monotonic time
        self._start(log)

    def _start(self, log: Path) -> None:
        self.log = log
        self._fh = open(log, 'wb')
        self.proc = subprocess.Popen(self.argv, env=self.env, stdout=self._fh,
                                     stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                     start_new_session=True,
                                     preexec_fn=_parent_death_signal)
        self.signalled: str | None = None

    def log_of(self, attempt: int) -> Path:
        """The log file of instance ``attempt`` (0: the first start)."""
        base = self.first_log
        return base if attempt == 0 else base.with_name(f'{base.stem}.{attempt}{base.suffix}')

    def restart(self) -> None:
        """Start the same argv again (the previous instance has exited)."""
        self.proc.wait()
        self._fh.close()
        self.attempt += 1
        self.pending = None
        self._start(self.log_of(self.attempt))

    def poll(self) -> int | None:
        return self.proc.poll()

    def stop(self) -> int:
        """SIGINT, then SIGTERM, then SIGKILL, each with a timeout; return the exit code."""
        for sig, timeout in STOP_SIGNALS:
            if self.proc.poll() is not None:
                break
            self.signalled = signal.Signals(sig).name
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                continue
        rc = self.proc.wait()
        self._fh.close()
        return rc

    def tail(self, lines: int = 15) -> str:
        try:
            return '\n'.join(self.log.read_text(errors='replace').splitlines()[-lines:])
        except OSError:
            return ''


def exit_text(rc: int) -> str:
    """``code 1`` or ``code -9 (SIGKILL)``."""
    if rc < 0:
        try:
            return f'code {rc} ({signal.Signals(-rc).name})'
        except ValueError:
            pass
    return f'code {rc}'


def respawn_delay(base: float, restarts: int) -> float:
    """Delay [s] before restart number ``restarts + 1``: ``base * 2**restarts``, capped."""
    return min(base * 2.0 ** restarts, RESPAWN_DELAY_MAX)


# --- the DDS domain -------------------------------------------------------------------
def _env(out: Path, domain_id: int) -> dict[str, str]:
    """The children's environment: the run's domain; localhost-only discovery, the
    suite's Fast DDS profile and a log folder in OUT unless already set (this process's
    monitor uses them too)."""
    local_dds_env(os.environ)
    os.environ.setdefault('ROS_LOG_DIR', str((out / 'ros_log').resolve()))
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(domain_id)
    env['PYTHONUNBUFFERED'] = '1'
    return env


def _record_hook():
    """The recorder's hook, ``mre_control.bag.record_hook``. A dependency of the bag
    module that is missing (mcap) raises: a run asked to record must not silently not
    record (:func:`mre_control.cli.app.main` names the module and its install)."""
    from mre_control import bag
    return bag.record_hook


# --- the run --------------------------------------------------------------------------
def run_command(args: argparse.Namespace) -> int:
    """``mre run``: see the module doc. Exit 0 on a complete run, 1 if a node died (or
    the recorder: the run goes on without it), 130 when interrupted."""
    from mre_control.ros.params_files import Layer, merged, read_layers
    from mre_control.runtime.suite import (
        PLANT,
        config_from_params,
        default_params_file,
        effective_params,
        suite_nodes,
        write_params_file,
    )

    rig = sensor_grade(args.sensors) != 'ideal'
    names = [e.name for e in suite_nodes(rig, args.plant != 'external')]
    try:
        layout = run_layout(args)        # (checked before anything starts)
    except ValueError as exc:
        return fail(args, exc)
    files = [default_params_file(), *(Path(f) for f in args.params)]
    try:
        layers = read_layers(files)
    except (ParameterError, OSError) as exc:     # one line naming the file
        return fail(args, exc)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    base = merged(layers)
    hook = None if args.no_record else _record_hook()
    extra: list[tuple[str, list[str]]] = []
    bag = None                # recorded: the time series is read from it after the run
    if hook is not None:
        lockstep = bool(args.lockstep or effective_params([base])[PLANT]['lockstep'])
        extra = list(hook(bag=Path(args.bag) if args.bag else None, out=out,
                          params_files=files, reliable=lockstep,
                          state_after=names, rig=rig) or [])
        from mre_control.bag import default_bag
        bag = default_bag(Path(args.bag) if args.bag else None, out)
    overrides = build_overrides(args, base, extra_readers=[name for name, _ in extra],
                                monitor_subscribes=bag is None)
    if args.foxglove is not None:  # not counted: it subscribes only while a viewer watches
        from mre_control.live import live_bridge_hook
        extra += live_bridge_hook(args.foxglove)
    eff = effective_params([base, overrides])
    p = eff[PLANT]
    rate = float(p['rate_hz'])
    steps = int(round(p['duration'] * rate))
    config_from_params(eff, duration=p['duration'] or 1.0)   # refuse bad settings early
    _rt_fallback(args)
    try:
        cpus = run_cpu_plan(args, layout, rate, os.environ)
    except ValueError as exc:
        return fail(args, f'--cpus: {exc}')
    ov_path = out / 'params_overrides.yaml'
    write_params_file(ov_path, overrides)
    layering = params_layering(layers, Layer(str(ov_path), overrides))
    print_layering(layering)
    lease = resolve_domain(args.domain_id, os.environ)
    try:
        return _run(args, layout, cpus, lease, out, files, overrides, eff, extra, steps,
                    rate, bag, layering, rig)
    finally:
        lease.release()


def _run(args: argparse.Namespace, layout: str, cpus: CpuPlan | None, lease: DomainLease,
         out: Path, files: Sequence[Path], overrides: dict[str, dict[str, Any]],
         eff: dict[str, dict[str, Any]], extra: list[tuple[str, list[str]]], steps: int,
         rate: float, bag: Path | None, layering: Mapping[str, Any],
         rig: bool = False) -> int:
    """The run itself in ``layout`` (:func:`run_layout`) on the CPUs of ``cpus``
    (:func:`run_cpu_plan`), on the domain of ``lease`` (see :func:`run_command`); the
    time series comes from ``bag`` when the run is recorded, else from the monitor."""
    import rclpy
    from rclpy.context import Context
    from rclpy.signals import SignalHandlerOptions

    from mre_control.bag import RECORDER, in_process_args
    from mre_control.bag.stream import TimeseriesWriter
    from mre_control.cli.progress import progress_printer
    from mre_control.nodes.run_monitor import RunMonitorNode
    from mre_control.ros.cpus import DEFAULT_RT_PRIORITY, RT_PRIORITY_ENV
    from mre_control.ros.process import apply_cpu_affinity, apply_rt_priority, make_executor
    from mre_control.runtime.labels import run_label, scenario_title
    from mre_control.runtime.suite import (
        ALL_NODES,
        CONTROLLER,
        PLANT,
        config_from_params,
        layout_groups,
        suite_nodes,
    )
    from mre_control.runtime.tables import metrics_table

    p = eff[PLANT]
    ov_path = out / 'params_overrides.yaml'
    env = _env(out, lease.domain_id)
    if args.rt_priority is not None:
        env[RT_PRIORITY_ENV] = str(args.rt_priority)
    elif RT_PRIORITY_ENV not in env:
        env[RT_PRIORITY_ENV] = str(DEFAULT_RT_PRIORITY)
    env[CPUS_ENV] = cpus.spec() if cpus is not None else 'none'
    apply_rt_priority(env, control_path=False, background=True)   # the monitor: off the loop
    apply_cpu_affinity(env, control_path=False)
    logs = out / 'logs'
    logs.mkdir(exist_ok=True)
    ros_args = ['--ros-args']
    for path in [*files, ov_path]:
        ros_args += ['--params-file', str(path)]
    mode = 'lockstep' if p['lockstep'] else 'realtime'
    strategy = eff[CONTROLLER]['strategy']
    span = f'{p["duration"]:g} s' if steps else 'until Ctrl-C'
    label = (f'run {p["scenario"]}/{strategy} {mode}'
             f'{"" if layout == "nodes" else " " + LAYOUT_LABELS[layout]} ({span})')
    domain = lease.domain_id
    print(f'mre run: ROS_DOMAIN_ID={domain} ({lease.source}), discovery '
          f'{env["ROS_AUTOMATIC_DISCOVERY_RANGE"]}; from another shell: '
          f'ROS_DOMAIN_ID={domain} ros2 param list', file=sys.stderr)
    print(f'mre run: {cpus.describe() if cpus is not None else "CPUs not pinned"} '
          f'({CPUS_ENV}={env[CPUS_ENV]})', file=sys.stderr)
    if lease.shared:
        print(f'mre run: warning: another mre run uses domain {domain} too: the two runs '
              'will see each other\'s topics', file=sys.stderr)

    stop = {'reason': None}

    def on_signal(signum, _frame):
        stop['reason'] = 'interrupted'

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
    with_plant = args.plant != 'external'
    started = tuple(e.name for e in suite_nodes(rig, with_plant))
    rig_rows = rig and with_plant     # the truth on /mre/state_truth, the estimate beside
    csv_path, part_path = out / 'timeseries.csv', out / PART_FILE
    # unrecorded: the monitor writes timeseries.csv as the run goes; recorded: it is
    # read from the bag after the run (and the part the monitor collects if the
    # recorder dies goes to PART_FILE until then)
    live = TimeseriesWriter(csv_path, rate, rig=rig_rows) if bag is None else None
    monitor = RunMonitorNode(rate, lockstep=bool(p['lockstep']), collect=bag is None,
                             producers=started, sink=live, rig=rig_rows, context=ctx)
    executor = make_executor(ctx)
    executor.add_node(monitor)
    procs: list[Process] = []
    codes: dict[str, int] = {}        # final exit code of each process
    died: list[str] = []              # ended for good, not by design
    restarts: list[dict[str, Any]] = []
    pids_path = out / 'pids.json'

    def write_pids() -> None:
        """OUT/pids.json: name -> pid of the running instance (for tests and tools);
        a full disk leaves the last one (the run needs it not)."""
        tmp = pids_path.with_name(pids_path.name + '.tmp')
        try:
            tmp.write_text(json.dumps({pr.name: pr.proc.pid for pr in procs}, indent=2)
                           + '\n')
            os.replace(tmp, pids_path)
        except OSError as exc:
            print(f'mre run: could not write {pids_path}: {exc.strerror}', file=sys.stderr)

    wall0 = time.monotonic()
    since_ns = time.time_ns()         # a continued --bag holds earlier runs before this
    disk_full_line: list[str | None] = [None]    # the recorder's report of a full disk
    try:
        if layout == 'single':
            # the recorder joins the suite's process: the loop's messages reach it
            # without leaving the process
            inside = [argv for name, argv in extra if name == RECORDER]
            extra = [(name, argv) for name, argv in extra if name != RECORDER]
            head = [SINGLE_PROCESS_RECORD] if inside else []
            if started != tuple(e.name for e in suite_nodes()):
                head += [SINGLE_PROCESS_NODES, ','.join(started)]
            procs.append(Process('suite', [sys.executable, '-m', SINGLE_PROCESS_MODULE]
                                 + head + ros_args
                                 + (in_process_args(inside[0]) if inside else []),
                                 env, logs / 'suite.log'))
        else:
            by_name = {e.name: e for e in ALL_NODES}
            for group in layout_groups(layout, rig, with_plant):
                if len(group) == 1:
                    entry = by_name[group[0]]
                    procs.append(Process(entry.name, [sys.executable, '-m', entry.module]
                                         + ros_args, env, logs / f'{entry.name}.log'))
                else:
                    procs.append(Process(SIDE_PROCESS, [
                        sys.executable, '-m', SINGLE_PROCESS_MODULE,
                        SINGLE_PROCESS_NODES, ','.join(group)] + ros_args,
                        env, logs / f'{SIDE_PROCESS}.log'))
        loop_procs = list(procs)      # the loop; a recorder or bridge is not part of it
        for name, argv in extra:
            procs.append(Process(name, argv, env, logs / f'{name}.log'))
        write_pids()
        # the plant (or the whole suite) ends the run; with an external plant, the clock
        main_proc = procs[0] if with_plant or layout == 'single' else None
        ends_at = (time.monotonic() + float(p['duration'])
                   if not with_plant and p['duration'] > 0 else math.inf)
        progress = progress_printer(label) if not args.quiet and steps else None
        ready_deadline = time.monotonic() + float(p['startup_timeout'])
        finished = fatal = False
        while stop['reason'] is None:
            # Messages arrive at several kHz: spin for a while between the (slower)
            # process checks, so the monitor costs little CPU per message.
            t_check = time.monotonic() + 0.05
            while time.monotonic() < t_check:
                executor.spin_once(timeout_sec=0.01)
            if monitor.waiting_for_inputs and (monitor.inputs_matched()
                                               or time.monotonic() > ready_deadline):
                monitor.subscribe_state()
            if progress is not None and monitor.samples:
                progress(min(monitor.samples, steps), steps)
            if disk_full_line[0] is None:
                disk_full_line[0] = _disk_full_reported(monitor.diagnostics)
                if disk_full_line[0]:
                    print(f'mre run: {disk_full_line[0]}; the run goes on without recording '
                          '(exit code 1 at the end)', file=sys.stderr)
            now = time.monotonic()
            for proc in procs:
                if proc.name in codes:
                    continue
                if proc.pending is not None:
                    if now >= proc.restart_at:
                        entry = proc.pending
                        proc.restart()
                        entry.update(started=True, pid=proc.proc.pid)
                        write_pids()
                    continue
                rc = proc.poll()
                if rc is None:
                    continue
                if proc is main_proc and (rc == 0 or (rc == 1 and layout == 'single'
                                                      and disk_full_line[0])):
                    # (in one process the recorder's exit 1 for a full disk is the suite's)
                    codes[proc.name] = rc
                    finished = True
                elif args.respawn and proc is not main_proc and proc.attempt < args.respawn_max:
                    # The plant is never respawned: a new one would restart the car at
                    # rest, the road and the duration: a second experiment spliced in.
                    delay = respawn_delay(args.respawn_delay, proc.attempt)
                    proc.restart_at = now + delay
                    proc.pending = {'t_s': round(now - wall0, 3), 'node': proc.name,
                                    'exit_code': rc, 'attempt': proc.attempt + 1,
                                    'delay_s': delay, 'started': False,
                                    'log': str(proc.log_of(proc.attempt + 1))}
                    restarts.append(proc.pending)
                    print(f'mre run: {proc.name} exited with {exit_text(rc)}; restart '
                          f'{proc.attempt + 1}/{args.respawn_max} in {delay:g} s',
                          file=sys.stderr)
                else:
                    codes[proc.name] = rc
                    died.append(proc.name)
                    if proc in loop_procs:
                        fatal = True
                    else:             # the loop does not need it: report it, go on
                        if proc.name == RECORDER and live is None:
                            # the rest of the run from here, into a part of its own
                            live = TimeseriesWriter(part_path, rate, stamps=True,
                                                    rig=rig_rows)
                            monitor.start_collecting(live)
                        print(f'mre run: {proc.name} exited with {exit_text(rc)}; the run '
                              'goes on without it (exit code 1 at the end)', file=sys.stderr)
            if fatal:
                stop['reason'] = 'died'
            elif finished or time.monotonic() >= ends_at:
                stop['reason'] = 'finished'
        if stop['reason'] == 'finished':
            _drain(executor, monitor)
            if progress is not None:
                progress(steps, steps)
    finally:
        for proc in procs:
            if proc.pending is not None:      # died; the run ended before its restart
                codes[proc.name] = proc.stop()
            elif proc.name not in codes or proc.poll() is None:
                rc = proc.stop()
                codes[proc.name] = rc
                # (a recorder that reported a full disk exits 1: said once, below)
                expected = rc == 1 and proc.name == RECORDER and disk_full_line[0]
                if rc != 0 and proc.name not in died and not expected:
                    died.append(proc.name)
            else:
                proc.stop()
        monitor.finish()
        if live is not None:
            live.close()
        diagnostics = dict(monitor.diagnostics)
        executor.remove_node(monitor)
        executor.shutdown()
        monitor.destroy_node()
        rclpy.try_shutdown(context=ctx)
        for s, handler in old.items():
            signal.signal(s, handler)
    wall = time.monotonic() - wall0

    for name in died:
        proc = next(pr for pr in procs if pr.name == name)
        print(f'mre run: {name} exited with code {codes.get(name)}'
              f'{f" after {proc.signalled}" if proc.signalled else ""}; last lines of '
              f'{proc.log}:\n{proc.tail()}', file=sys.stderr)
    writer = (live if bag is None
              else _from_bag(bag, since_ns, live, csv_path, rate, rig_rows))
    if bag is not None and part_path.exists():
        part_path.unlink()
    summary = writer.summary()
    complete = summary.pop('complete_samples')
    problems = _disk_problems(diagnostics, writer, csv_path)
    n = summary['samples']
    if n == 0:
        print('mre run: no samples were received (see the logs in '
              f'{logs})', file=sys.stderr)
        if problems:
            print('mre run: ' + '; '.join(problems), file=sys.stderr)
        return 1 if stop['reason'] != 'interrupted' or problems else 130
    from mre_control.cli.simulate import run_doc
    cfg = config_from_params(eff, duration=n / rate)
    metrics, columns = _final_metrics(writer, csv_path, cfg)
    doc = run_doc(cfg, metrics, columns=columns)
    doc['suite'] = {
        'mode': mode, 'single_process': layout == 'single', 'layout': layout,
        'sensors': sensor_grade(args.sensors), 'plant': args.plant, 'nodes': list(started),
        'executor': os.environ.get('MRE_EXECUTOR', 'events'),
        'domain_id': domain, 'domain_source': lease.source,
        'discovery_range': env['ROS_AUTOMATIC_DISCOVERY_RANGE'],
        'rt_priority': env_rt_priority(env),
        'cpus': {'plan': env[CPUS_ENV],
                 'loop': sorted(cpus.loop) if cpus is not None else [],
                 'side': sorted(cpus.side) if cpus is not None else []},
        'end': stop['reason'], 'wall_time_s': wall, 'exit_codes': codes, 'died': died,
        'respawn': {'enabled': bool(args.respawn), 'delay_s': args.respawn_delay,
                    'max': args.respawn_max},
        'restarts': restarts,
        'params_files': [*(str(f) for f in files), str(ov_path)], 'overrides': overrides,
        'params': layering,
        'complete_samples': complete, **summary,
        'watchdog_trips': watchdog_trips(diagnostics),
        'watchdog_at_end': watchdog_at_end(diagnostics),
        'diagnostics': diagnostics,
    }
    try:
        (out / 'run.json').write_text(json.dumps(doc, indent=2, default=_json_default)
                                      + '\n')
    except OSError as exc:
        problems.append(f'{out / "run.json"} not written ({exc.strerror})')
    print(f'{scenario_title(cfg)}, through the nodes ({mode})')
    print(metrics_table({run_label(cfg): metrics}))
    print(_loop_line(summary, diagnostics, mode, n, steps))
    if restarts:
        print('restarts: ' + ', '.join(
            f'{r["node"]} at {r["t_s"]:g} s ({exit_text(r["exit_code"])})' for r in restarts))
    print(f'results in {out}')
    if problems:                      # one line for what could not be written
        print('mre run: ' + '; '.join(problems), file=sys.stderr)
    if died or problems:
        return 1
    return 130 if stop['reason'] == 'interrupted' else 0


PART_FILE = 'timeseries.monitor.csv'
"""What the monitor collects after a recorder died, until it is merged into
timeseries.csv after the bag's part (then removed)."""


def _from_bag(bag: Path, since_ns: int, part: Any, csv_path: Path, rate: float,
              rig: bool = False) -> Any:
    """timeseries.csv of a recorded run, streamed: the run's samples from its bag, then
    the rows the monitor collected itself after a recorder died (``part``, None if it
    did not), those after the bag's last sample. ``rig``: a run with rig sensors (the
    estimate beside the truth). Returns the writer (its figures)."""
    from mre_control.bag import run_messages
    from mre_control.bag.stream import RowAssembler, TimeseriesWriter, feed, read_part
    writer = TimeseriesWriter(csv_path, rate, rig=rig)
    assembler = RowAssembler(rate, writer)
    try:
        feed(assembler, run_messages(bag, since_ns))
    except Exception as exc:  # noqa: BLE001 - report it; the monitor's part still counts
        print(f'mre run: could not read the run from {bag}: {exc}', file=sys.stderr)
    assembler.finish()
    if part is not None and part.path is not None and part.path.exists():
        for stamp, row in read_part(part.path, rig):
            if writer.last_stamp is None or stamp > writer.last_stamp:
                writer.add(stamp, row)
    writer.close()
    return writer


READBACK_MAX_SAMPLES = 600_000
"""Longest run whose timeseries.csv is read back for every metric (10 min at 1 kHz;
the table then takes about 0.2 kB per sample, some 120 MB) [samples]."""


def _final_metrics(writer: Any, csv_path: Path, cfg: Any
                   ) -> tuple[dict[str, float], tuple[str, ...]]:
    """The run's metrics and the columns of its timeseries.csv. Every metric
    (:func:`mre_sim.simulation.run_all_metrics`: the ISO 2631 comfort weighting and the
    spectra need the whole series) from the finished file, over its complete rows; if
    the file could not be written whole (a full disk), or the run is longer than
    :data:`READBACK_MAX_SAMPLES` (memory would grow with it), the writer's running ride
    metrics, which saw every row."""
    from mre_control.bag.stream import COMPLETE_KEYS
    from mre_sim.simulation import run_all_metrics
    columns = tuple(writer.csv_columns)
    if writer.error is not None or not csv_path.is_file():
        return writer.metrics.result(), columns
    if writer.rows_written > READBACK_MAX_SAMPLES:
        print(f'mre run: {writer.rows_written} samples (more than {READBACK_MAX_SAMPLES}): '
              'the running ride metrics only; the comfort and spectral metrics of '
              f'{csv_path.name} need the whole series in memory', file=sys.stderr)
        return writer.metrics.result(), columns
    import numpy as np
    # The one place where memory is proportional to the run's length (bounded above):
    # the whole series, read back once, after the run.
    try:
        table = np.loadtxt(csv_path, delimiter=',', skiprows=1, ndmin=2)
    except (OSError, ValueError) as exc:
        print(f'mre run: could not read back {csv_path} ({exc}): the running metrics only',
              file=sys.stderr)
        return writer.metrics.result(), columns
    cols = {name: table[:, i] for i, name in enumerate(columns)}
    complete = np.all([np.isfinite(cols[k]) for k in (*COMPLETE_KEYS, 'zr')], axis=0)
    return run_all_metrics({k: v[complete] for k, v in cols.items()}, cfg), columns


def _disk_problems(diagnostics: Mapping[str, Any], writer: Any, csv_path: Path
                   ) -> list[str]:
    """What the run could not write, a phrase each: the bag (the recorder's
    /diagnostics report a full disk) and timeseries.csv."""
    parts = []
    full = _disk_full_reported(diagnostics)
    if full:
        parts.append(full)
    if writer.error is not None:
        parts.append(f'{csv_path}: {writer.error.strerror} after {writer.rows_written} of '
                     f'{writer.samples} rows (the metrics are of all of them)')
    return parts


def _disk_full_reported(diagnostics: Mapping[str, Any]) -> str | None:
    """The recorder's line on a full disk from its /diagnostics, or None."""
    from mre_control.bag import RECORDER
    rec = diagnostics.get(RECORDER, {})
    if str(rec.get('disk_full', '')).lower() != 'true':
        return None
    return f'{RECORDER}: {rec.get("message", "disk full")}'


def watchdog_trips(diagnostics: Mapping[str, Mapping[str, Any]]) -> dict[str, int]:
    """Watchdog trips per node during the run, from each node's last /diagnostics
    (``watchdog_trips``), without the trip the run ends on: one still open at the end
    that began when no state arrived either (``tripped_without_state``: the plant has
    finished and stopped publishing, so the driver commands its fail-safe current, as it
    must; :func:`watchdog_at_end` says which nodes did)."""
    out = {}
    ended = watchdog_at_end(diagnostics)
    for name, values in diagnostics.items():
        if 'watchdog_trips' in values:
            try:
                out[name] = int(values['watchdog_trips']) - (name in ended)
            except (TypeError, ValueError):
                pass
    return out


def watchdog_at_end(diagnostics: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """The nodes whose watchdog was open at the end with no state coming either: the
    loop had stopped (``tripped_without_state`` on the last /diagnostics)."""
    return sorted(name for name, values in diagnostics.items()
                  if str(values.get('tripped_without_state', '')).lower() == 'true'
                  and 'watchdog_trips' in values)


def _intake(monitor: Any) -> tuple[int, int]:
    """What the monitor has received of the run's samples (not the currents: a tripped
    watchdog keeps publishing them after the plant's end) and the plant's latest
    /diagnostics (a new dict per message)."""
    return (sum(n for k, n in monitor.received.items() if k != 'current'),
            id(monitor.diagnostics.get('plant_simulator')))


def _drain(executor: Any, monitor: Any) -> None:
    """Collect the messages still in flight or queued after the plant has exited."""
    now = time.monotonic()
    t_min, t_max, last_change = now + TAIL_S, now + TAIL_MAX_S, now
    seen = _intake(monitor)
    while now < t_max and (now < t_min or now - last_change < TAIL_QUIET_S):
        executor.spin_once(timeout_sec=0.05)
        now = time.monotonic()
        got = _intake(monitor)
        if got != seen:
            seen, last_change = got, now


def _json_default(value: Any) -> Any:
    if isinstance(value, float) and math.isnan(value):
        return None
    return str(value)


def _loop_line(summary: dict, diagnostics: dict, mode: str, n: int, steps: int) -> str:
    plant = diagnostics.get('plant_simulator', {})
    what = 'round trip' if mode == 'lockstep' else 'sample -> current applied'
    parts = [f'{n}/{steps or n} samples', f'state gaps {summary["state_gaps"]}',
             'missing ' + ', '.join(f'{k} {v}' for k, v in summary['missing'].items() if v)
             if any(summary['missing'].values()) else 'nothing missing']
    if 'run_latency_p50_ms' in plant:
        parts.append(f'{what} p50 {plant["run_latency_p50_ms"]} ms, '
                     f'p99 {plant["run_latency_p99_ms"]} ms, max {plant["run_latency_max_ms"]} ms')
    for key in ('timeouts', 'missed_periods', 'late_currents'):
        if plant.get(key, '0') not in ('0', 0):
            parts.append(f'{key} {plant[key]}')
    return 'loop: ' + '; '.join(parts)
