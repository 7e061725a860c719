"""``mre bench``: the options of the benchmarks in :mod:`mre_control.bench`."""
from __future__ import annotations

import argparse
import math
from pathlib import Path
import sys

from mre_control.core.errors import ParameterError


def _floats(text: str | None, name: str) -> list[float] | None:
    if text is None:
        return None
    try:
        values = [float(x) for x in text.split(',') if x.strip()]
    except ValueError:
        raise ParameterError(name, text, 'comma-separated numbers') from None
    if not values or any(not math.isfinite(v) or v <= 0 for v in values):
        raise ParameterError(name, text, 'comma-separated positive numbers')
    return values


def _bench(args: argparse.Namespace) -> int:
    from mre_control.bench.main import run_bench, run_soak_bench
    from mre_control.bench.suite import EXECUTORS
    for name in ('repeats', 'suite_duration', 'soak', 'soak_interval'):
        value = getattr(args, name)
        if value is not None and not value > 0:
            raise ParameterError(f'--{name.replace("_", "-")}', value, '> 0')
    runs_dir = Path(args.runs_dir) if args.runs_dir else None
    if args.study:
        return _study(args)
    if args.soak is not None:
        if args.offline or args.suite or args.floor or args.replay:
            raise ParameterError('--soak', args.soak,
                                 'used without --offline, --suite, --floor and --replay')
        run_soak_bench(Path(args.out or 'out/soak.json'), args.soak, args.soak_interval,
                       runs_dir, command=['mre', *sys.argv[1:]],
                       record=not args.soak_no_record)
        return 0
    if args.soak_no_record:
        raise ParameterError('--soak-no-record', True, 'used with --soak')
    executors = args.executors.split(',') if args.executors else None
    if executors and any(e not in EXECUTORS for e in executors):
        raise ParameterError('--executors', args.executors, f'a list of {EXECUTORS}')
    transports = args.transports.split(',') if args.transports else None
    if transports == ['none']:
        transports = []
    elif transports:
        from mre_control.ros.control_path.transport import TRANSPORTS
        if any(t not in TRANSPORTS for t in transports):
            raise ParameterError('--transports', args.transports, f'a list of {TRANSPORTS}')
    sensors = [g for g in (args.sensors or '').split(',') if g]
    if sensors:
        from mre_sim.rig_loop import SENSOR_CHOICES
        grades = [g for g in SENSOR_CHOICES if g != 'ideal']
        if any(g not in grades for g in sensors):
            raise ParameterError('--sensors', args.sensors, f'a list of {", ".join(grades)}')
    every = not (args.offline or args.suite or args.floor or args.replay)
    run_bench(Path(args.out or 'out/bench.json'), args.repeats,
              offline_part=args.offline or every, suite_part=args.suite or every,
              floor_part=args.floor or every, replay_part=args.replay or every,
              quick=args.quick, suite_duration=args.suite_duration,
              rates=_floats(args.rates, '--rates'), executors=executors, runs_dir=runs_dir,
              transports=transports, command=['mre', *sys.argv[1:]], sensors=sensors)
    return 0


def _study(args: argparse.Namespace) -> int:
    if args.offline or args.suite or args.floor or args.replay or args.soak is not None:
        raise ParameterError('--study', True, 'used without --offline, --suite, --floor, '
                                              '--replay and --soak')
    batches = _floats(args.study_batches, '--study-batches')
    if any(b != int(b) for b in batches or ()):
        raise ParameterError('--study-batches', args.study_batches, 'whole batch sizes')
    for name, low in (('study_runs', 1), ('study_repeats', 1), ('study_trials', 0)):
        if getattr(args, name) < low:
            raise ParameterError(f'--{name.replace("_", "-")}', getattr(args, name),
                                 f'>= {low}')
    from mre_control.studies import bench as study_bench
    argv = ['--runs', str(args.study_runs), '--trials', str(args.study_trials),
            '--repeats', str(args.study_repeats), '--out', args.out or 'out/bench_study.json']
    if batches:
        argv += ['--batches', ','.join(str(int(b)) for b in batches)]
    return study_bench.main(argv, command=['mre', *sys.argv[1:]])


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``mre bench`` to the subcommands."""
    bench = sub.add_parser(
        'bench', help='benchmarks: print a table, write JSON',
        description='Benchmarks that print numbers (never pass/fail) with the machine they '
                    'ran on. No flag: offline, floor, suite and replay. See docs/benchmarks.md.')
    bench.add_argument('--offline', action='store_true',
                       help='the offline part (real-time factor, batch throughput)')
    bench.add_argument('--suite', action='store_true',
                       help='the node suite: mre run over rates x process layout x executor, '
                            'with and without recording')
    bench.add_argument('--floor', action='store_true',
                       help='what rclpy and DDS allow here: the suite\'s loop of echo nodes '
                            '(same topics, types, QoS, executor; no computation, no '
                            'recorder), multi- and single-process, at 1 kHz (or --rates)')
    bench.add_argument('--replay', action='store_true',
                       help='how closely bag_replay keeps a bag\'s timing: a 1 kHz run '
                            'replayed at rates 1 and 2, the state topic alone and every '
                            'topic')
    bench.add_argument('--soak', nargs='?', type=float, const=600.0, default=None,
                       metavar='SECONDS', help='one long real-time run at 1 kHz with '
                                               'recording (default 600 s); nothing else')
    bench.add_argument('--soak-no-record', action='store_true',
                       help='soak: the run without recording (the monitor collects and '
                            'streams timeseries.csv itself)')
    bench.add_argument('--soak-interval', type=float, default=5.0, metavar='SECONDS',
                       help='soak: seconds between samples of memory, CPU and latency')
    bench.add_argument('--study', action='store_true',
                       help='mre study on Dask: runs/s in process and for 1 and 2 workers '
                            'at several batch sizes (alternated, repeated), CPU per run by '
                            'process, the 1 -> 2 scaling efficiency, the overhead per task, '
                            'and the two ways of tuning on Dask; nothing else')
    bench.add_argument('--study-runs', type=int, default=512, metavar='N',
                       help='study: runs per measurement (default 512)')
    bench.add_argument('--study-batches', default=None, metavar='N,N,...',
                       help='study: batch sizes (runs per task; default 1,8,32,128)')
    bench.add_argument('--study-repeats', type=int, default=3, metavar='N',
                       help='study: alternated repeats of every figure (median; default 3)')
    bench.add_argument('--study-trials', type=int, default=24, metavar='N',
                       help='study: tuning trials per method (0: skip; default 24)')
    bench.add_argument('--quick', action='store_true',
                       help='smoke configuration: 1 repeat, 2 s suite runs at 1000 Hz only')
    bench.add_argument('--repeats', type=int, default=None,
                       help='repeats per figure (median; default 5, --quick 1)')
    bench.add_argument('--suite-duration', type=float, default=None, metavar='SECONDS',
                       help='duration of each suite run (default 5, --quick 2)')
    bench.add_argument('--rates', default=None, metavar='HZ,HZ,...',
                       help='suite rates (default 500,1000,2000; --quick 1000)')
    bench.add_argument('--executors', default=None, metavar='NAME,...',
                       help='suite executors, MRE_EXECUTOR values (default events,single)')
    bench.add_argument('--transports', default=None, metavar='NAME,...',
                       help='suite: MRE_TRANSPORT values to compare with the default '
                            '(native where built); each adds its multi- and single-process '
                            'runs at 1000 Hz, recorded and not (default: rclpy when the '
                            'default is native; none: no comparison)')
    bench.add_argument('--sensors', default=None, metavar='GRADE,...',
                       help='suite: also run the default and the split layout at 1000 Hz '
                            'with these rig sensor grades (typical, poor, rig), the state '
                            'estimator in the loop (default: none)')
    bench.add_argument('--runs-dir', default=None, metavar='DIR',
                       help="keep every run's output here (default: a temporary directory, "
                            'removed)')
    bench.add_argument('--out', default=None,
                       help='JSON output file (default out/bench.json; --soak: out/soak.json; '
                            '--study: out/bench_study.json)')
    bench.set_defaults(func=_bench)
