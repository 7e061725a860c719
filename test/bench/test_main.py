"""`mre bench`: the statistics, parsing and formatting of the suite and soak benchmarks
(no processes are started and nothing is timed)."""
from __future__ import annotations

import math

import pytest

from mre_control.bench import main as bench
from mre_control.bench import suite as bs
from mre_control.cli import build_parser

PLANT_LOG = [
    '[INFO] [1700000000.500000000] [plant_simulator]: real time at 1000 Hz, scenario bump, 5 s',
    '[WARN] [1700000001.000000000] [current_driver]: watchdog: no force command',
    "[INFO] [1700000005.500000000] [plant_simulator]: run complete: 5000 samples, "
    "{'timeouts': 0, 'retries': 0, 'missed_periods': 12, 'stale': 3, 'clamped': 0, "
    "'late_currents': 8}",
]


def _doc(p999: bool = True, sample: int = 4999) -> dict:
    plant = {'run_latency_p50_ms': '0.8', 'run_latency_p99_ms': '2.5',
             'run_latency_max_ms': '9.0', 'missed_periods': '10', 'late_currents': '5',
             'sample': str(sample), 'samples': '4900'}
    if p999:
        plant['run_latency_p999_ms'] = '4.0'
    return {'suite': {'wall_time_s': 10.0, 'samples': 4980, 'state_gaps': 20,
                      'missing': {'accel': 0, 'current': 249, 'force': 0},
                      'diagnostics': {'plant_simulator': plant}}}


def _series(t0: float, rate: float, n: int = 11, rss: int = 100 * 1024 * 1024):
    """A process using ``rate`` s of CPU per s, sampled every second from ``t0``."""
    return [(t0 + i, rate * i, rss) for i in range(n)]


@pytest.mark.parametrize('cmdline, name', [
    (['/v/bin/python', '-m', 'mre_sim.nodes.plant_simulator', '--ros-args'], 'plant_simulator'),
    (['/v/bin/python', '-m', 'mre_control.nodes.current_driver', '--ros-args', '-p', 'x:=1'],
     'current_driver'),
    (['/v/bin/python', '-m', 'mre_control.runtime.suite_process', '--ros-args'], 'suite'),
    (['/v/bin/python', '-m', 'mre_control.runtime.suite_process', '--nodes', 'a,b',
      '--ros-args'], 'controller_side'),
    (['/v/bin/python', '-m', 'mre_control.nodes.bag_recorder', '--ros-args'], 'bag_recorder'),
    (['/v/bin/python', '-m', 'mre_control.cli', 'run', '--quiet'], bs.MONITOR),
    (['/v/bin/python3.11', '/v/bin/switching_controller', '--ros-args'],
     'switching_controller'),
    (['/v/bin/live_bridge'], 'live_bridge'),
])
def test_processes_are_named_by_their_command_line(cmdline, name):
    assert bs.node_name(cmdline) == name


def test_matrix_adds_each_named_transport_beside_the_default():
    base = bs.matrix([1000.0], ['events'])
    both = bs.matrix([1000.0], ['events'], transports=['rclpy'])
    extra = [c for c in both if c not in base]
    assert sorted(c.key for c in extra) == sorted([
        '1000 Hz multi-process events rclpy', '1000 Hz single-process events rclpy',
        '1000 Hz multi-process events no-record rclpy',
        '1000 Hz single-process events no-record rclpy'])
    assert all(c.transport == '' for c in base)
    assert bs.suite_env('events', {}, 0, 'rclpy')['MRE_TRANSPORT'] == 'rclpy'
    assert 'MRE_TRANSPORT' not in bs.suite_env('events', {'MRE_TRANSPORT': 'rclpy'})


def test_the_default_bench_compares_rclpy_when_native_is_the_default(monkeypatch):
    monkeypatch.setattr(bs, 'default_transport', lambda: 'native')
    assert bs.comparison_transports() == ('rclpy',)
    monkeypatch.setattr(bs, 'default_transport', lambda: 'rclpy')
    assert bs.comparison_transports() == ()


def test_matrix_covers_rates_layouts_executors_and_the_recorder():
    configs = bs.matrix()
    keys = [c.key for c in configs]
    assert len(keys) == len(set(keys)) == 3 * 2 * 2 + 2 + 1 + 3 + 2
    normal = [c for c in configs if c.rt_priority == 0]      # against the default FIFO
    assert {(c.rate_hz, c.single_process, c.split, c.record, c.cpus) for c in normal} == {
        (1000.0, False, False, True, ''), (1000.0, True, False, True, ''),
        (1000.0, False, True, True, ''), (1000.0, False, False, True, 'none'),
        (1000.0, False, True, True, 'none')}
    assert all(c.rt_priority == bs.DEFAULT_RT_PRIORITY == 50 for c in configs
               if c not in normal)
    split = [c for c in configs if c.split and not c.cpus]
    assert sorted(c.key for c in split) == ['1000 Hz split events',
                                            '1000 Hz split events normal']
    unpinned = [c for c in configs if c.cpus == 'none']      # against --cpus auto
    assert sorted(c.key for c in unpinned) == ['1000 Hz multi-process events normal unpinned',
                                               '1000 Hz split events normal unpinned']
    assert unpinned[0].run_args('OUT', 5.0)[-2:] == ['--cpus', 'none']
    assert '--cpus' not in bs.SuiteConfig().run_args('OUT', 5.0)
    assert 'MRE_CPUS' not in bs.suite_env('events', {'MRE_CPUS': '0/1'})
    assert split[0].run_args('OUT', 5.0)[-2:] == ['--layout', 'split']
    assert bs.suite_env('events', {}, normal[0].rt_priority)['MRE_RT_PRIORITY'] == '0'
    assert bs.suite_env('events', {})['MRE_RT_PRIORITY'] == '50'     # mre run's default
    assert bs.SuiteConfig(rt_priority=20).key == '1000 Hz multi-process events rt20'
    assert {c.rate_hz for c in configs} == {500.0, 1000.0, 2000.0}
    assert {c.executor for c in configs} == {'events', 'single'}
    no_record = [c for c in configs if not c.record]
    assert {(c.rate_hz, c.single_process) for c in no_record} == {(1000.0, False),
                                                                  (1000.0, True)}
    rig = [c for c in bs.matrix([1000.0], ['events'], (), ['rig']) if c.sensors]
    assert [c.key for c in rig] == ['1000 Hz multi-process events sensors rig',
                                    '1000 Hz split events sensors rig']
    assert rig[1].run_args('OUT', 5.0)[-4:] == ['--layout', 'split', '--sensors', 'rig']
    assert not any(c.sensors for c in configs)
    assert [c.key for c in bs.matrix([2000.0], ['events'])] == [
        '2000 Hz multi-process events', '2000 Hz single-process events']
    args = bs.SuiteConfig(2000.0, True, 'single', False).run_args('OUT', 5.0)
    assert args[:5] == ['run', '--rate', '2000', '--duration', '5']
    assert {'--single-process', '--no-record', '--quiet'} <= set(args)
    assert '--single-process' not in bs.SuiteConfig().run_args('OUT', 5.0)


def test_schedule_is_round_robin():
    a, b, c = bs.matrix([1000.0], ['events'])[:3]
    plan = bs.schedule([a, b, c], 2)
    assert plan == [(0, a), (0, b), (0, c), (1, a), (1, b), (1, c)]


def test_suite_env_selects_the_executor_and_keeps_a_given_domain():
    env = bs.suite_env('single', {'ROS_DOMAIN_ID': '7', 'PATH': '/bin'})
    assert env['MRE_EXECUTOR'] == 'single' and env['ROS_DOMAIN_ID'] == '7'
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    assert 0 <= int(bs.suite_env('events', {})['ROS_DOMAIN_ID']) <= 232


def test_stat_is_median_min_max_of_the_finite_values():
    assert bs.stat([3.0, 1.0, None, 2.0, math.nan, 10.0]) == {
        'median': 2.5, 'min': 1.0, 'max': 10.0, 'n': 4}
    assert bs.stat([]) is None and bs.stat([None, math.nan]) is None


def test_slope_of_a_line():
    assert bs.slope([0.0, 1.0, 2.0, 3.0], [1.0, 3.0, 5.0, 7.0]) == pytest.approx(2.0)
    assert bs.slope([1.0], [2.0]) is None and bs.slope([1.0, 1.0], [2.0, 3.0]) is None


def test_summarize_skips_failed_runs_and_takes_each_figure_over_repeats():
    runs = [{'config': 'A', 'ok': True, 'figures': {'x': 1.0, 'd': {'y': 4.0, 'z': None}}},
            {'config': 'A', 'ok': True, 'figures': {'x': 3.0, 'd': {'y': 2.0, 'z': None}}},
            {'config': 'A', 'ok': False, 'error': 'exit code 1'},
            {'config': 'B', 'ok': True, 'figures': {'x': 5.0, 'flag': True}}]
    s = bs.summarize(runs)
    assert s['A']['runs'] == 3 and s['A']['failed'] == 1
    assert s['A']['figures']['x'] == {'median': 2.0, 'min': 1.0, 'max': 3.0, 'n': 2}
    assert s['A']['figures']['d.y']['median'] == 3.0
    assert s['A']['figures']['d.z'] is None
    assert 'flag' not in s['B']['figures']                    # booleans are not figures


def test_plant_log_gives_the_loop_window_and_the_final_counters():
    info = bs.plant_log(PLANT_LOG)
    assert info['start'] == 1700000000.5 and info['end'] == 1700000005.5
    assert info['final'] == {'samples': 5000, 'timeouts': 0, 'retries': 0,
                             'missed_periods': 12, 'stale': 3, 'clamped': 0,
                             'late_currents': 8}
    assert bs.loop_window(PLANT_LOG) == (1700000000.5, 1700000005.5)
    assert bs.loop_window(PLANT_LOG[:2]) is None
    assert bs.plant_log([])['final'] is None


def test_plant_log_reads_the_run_logs_directory(tmp_path):
    (tmp_path / 'suite.log').write_text('\n'.join(PLANT_LOG) + '\n')
    (tmp_path / 'other.txt').write_text(PLANT_LOG[0])
    assert bs.loop_window(tmp_path) == (1700000000.5, 1700000005.5)


def test_cpu_in_window_interpolates_between_samples():
    series = [(0.0, 0.0, 0), (1.0, 0.5, 0), (2.0, 0.5, 0), (3.0, 2.0, 0)]
    assert bs.cpu_in_window(series, 0.5, 2.5) == pytest.approx(1.25 - 0.25)
    assert bs.cpu_in_window(series, -5.0, 10.0) == pytest.approx(2.0)   # clamped
    assert bs.cpu_in_window(series[:1], 0.0, 1.0) is None
    assert bs.cpu_in_window(series, 2.0, 1.0) is None


def _procs():
    return {'plant_simulator': {'cpu_s': 2.0, 'rss_peak': 70 * bs.MB,
                                'series': [_series(100.0, 0.3)]},
            'current_driver': {'cpu_s': 1.0, 'rss_peak': 60 * bs.MB,
                               'series': [_series(100.0, 0.1)]},
            bs.MONITOR: {'cpu_s': 5.0, 'rss_peak': 90 * bs.MB,
                         'series': [_series(100.0, 0.5)]}}


def test_run_figures_from_run_json_and_the_processes():
    f = bs.run_figures(_doc(), _procs(), steps=5000, window=(102.0, 108.0),
                       final={'samples': 5000, 'missed_periods': 12, 'late_currents': 8})
    assert f['latency_ms'] == {'p50': 0.8, 'p99': 2.5, 'p999': 4.0, 'max': 9.0}
    # missed/late from the plant's final counters (its log), over all steps
    assert (f['missed_periods'], f['late_currents']) == (12, 8)
    assert f['missed_late_pct'] == pytest.approx(100.0 * 20 / 5000)
    assert f['diagnostics_coverage'] == 1.0 and f['monitor_coverage'] == 1.0
    # state: published 4988, received 4980; others: of the state samples received
    assert f['lost_pct']['state'] == pytest.approx(100.0 * 8 / 4988)
    assert f['lost_pct']['current'] == pytest.approx(5.0)
    assert f['lost_pct']['accel'] == 0.0 and f['lost_max_pct'] == pytest.approx(5.0)
    # CPU: life = cpu_s / wall; loop = from the series over the window; no monitor
    assert f['cpu_pct']['plant_simulator'] == pytest.approx(20.0)
    assert f['cpu_loop_pct']['plant_simulator'] == pytest.approx(30.0)
    assert f['cpu_total_pct'] == pytest.approx(30.0)
    assert f['cpu_loop_total_pct'] == pytest.approx(40.0)
    assert f['cpu_loop_pct'][bs.MONITOR] == pytest.approx(50.0)
    assert f['rss_total_mb'] == pytest.approx(130.0) and f['loop_s'] == 6.0


def test_run_figures_fall_back_to_the_diagnostics_and_without_p999():
    f = bs.run_figures(_doc(p999=False, sample=3999), _procs(), steps=5000)
    assert f['latency_ms']['p999'] is None and f['latency_ms']['p99'] == 2.5
    assert f['diagnostics_coverage'] == pytest.approx(0.8)
    assert f['missed_late_pct'] == pytest.approx(100.0 * 15 / 4000)   # over what it covered
    assert f['cpu_loop_total_pct'] is None and f['loop_s'] is None


def test_goals_are_met_not_met_or_not_measured():
    multi, single = bs.SuiteConfig().key, bs.SuiteConfig(single_process=True).key

    def s(v):
        return {'median': v, 'min': v, 'max': v, 'n': 1}
    summary = {multi: {'figures': {'latency_ms.p99': s(0.9), 'missed_late_pct': s(0.5),
                                   'lost_max_pct': s(0.1), 'cpu_loop_total_pct': None}},
               single: {'figures': {'latency_ms.p99': s(0.6)}}}
    verdicts = {g['goal']: g['verdict'] for g in bs.evaluate_goals(summary)}
    assert verdicts == {
        'multi-process end-to-end p99': 'met',
        'multi-process missed or late periods': 'not met',
        'multi-process lost messages (worst topic)': 'met',
        'multi-process total CPU (loop)': 'not measured',
        'single-process end-to-end p99': 'not met'}
    assert [g.limit for g in bs.GOALS] == [1.0, 0.1, 0.1, 100.0, 0.5]
    assert {g.config for g in bs.GOALS} == {'1000 Hz multi-process events',
                                           '1000 Hz single-process events'}


def test_the_goals_are_also_evaluated_for_normal_scheduling_and_split_where_measured():
    def s(v):
        return {'median': v, 'min': v, 'max': v, 'n': 1}
    split_rt = bs.SuiteConfig(split=True, rt_priority=0).key
    single_rt = bs.SuiteConfig(single_process=True, rt_priority=0).key
    summary = {split_rt: {'runs': 1, 'failed': 0, 'figures': {
                   'latency_ms.p99': s(0.8), 'missed_late_pct': s(0.2),
                   'lost_max_pct': s(0.0), 'cpu_loop_total_pct': s(80)}},
               single_rt: {'runs': 1, 'failed': 0, 'figures': {'latency_ms.p99': s(0.45)}}}
    got = {(g['config'], g['goal']): g['verdict'] for g in bs.evaluate_also(summary)}
    assert got == {
        (split_rt, 'multi-process end-to-end p99'): 'met',
        (split_rt, 'multi-process missed or late periods'): 'not met',
        (split_rt, 'multi-process lost messages (worst topic)'): 'met',
        (split_rt, 'multi-process total CPU (loop)'): 'met',
        (single_rt, 'single-process end-to-end p99'): 'met'}     # unmeasured: left out
    text = bs.format_suite(summary, bs.evaluate_goals(summary), bs.evaluate_also(summary))
    assert f'| {split_rt} | multi-process missed or late periods | ≤ 0.1 % | 0.2 | not met |' \
        in text


def test_fmt_stat_and_markdown_table():
    assert bs.fmt_stat(None) == 'n/a'
    assert bs.fmt_stat({'median': 1.23456, 'min': 1.0, 'max': 2.0, 'n': 3}) == '1.23 (1–2)'
    assert bs.fmt_stat({'median': 0.5, 'min': 0.5, 'max': 0.5, 'n': 1}) == '0.5'
    assert bs.markdown_table(['a', 'b'], [['1', '2']]).splitlines() == [
        '| a | b |', '|---|---|', '| 1 | 2 |']


def test_format_suite_prints_every_table_the_overhead_and_the_goals():
    rec, norec = bs.SuiteConfig(), bs.SuiteConfig(record=False)
    runs = []
    for cfg, cpu in ((rec, 120.0), (norec, 90.0)):
        for rep in range(2):
            f = bs.run_figures(_doc(), _procs(), 5000, (102.0, 108.0))
            f['cpu_loop_total_pct'] = cpu + 2 * rep - 1
            runs.append({'config': cfg.key, 'ok': True, 'figures': f})
    runs.append({'config': rec.key, 'ok': False})
    summary = bs.summarize(runs)
    text = bs.format_suite(summary, bs.evaluate_goals(summary))
    assert '| 1000 Hz multi-process events | 2 (1 failed) | 0.8 | 2.5 | 4 | 9 |' in text
    assert '| 1000 Hz multi-process events no-record | 2 |' in text
    assert 'current_driver' in text and 'plant_simulator' in text and 'state' in text
    assert ('recorder, 1000 Hz multi-process events: with vs without: CPU loop 120 vs '
            '90 % of a core (+30)') in text
    assert '| multi-process end-to-end p99 | ≤ 1 ms | 2.5 | not met |' in text
    assert '| single-process end-to-end p99 | ≤ 0.5 ms | n/a | not measured |' in text
    assert 'Caveats' not in text


def test_format_suite_warns_when_the_monitor_fell_behind():
    f = bs.run_figures(_doc(sample=2999), _procs(), 5000)
    text = bs.format_suite(bs.summarize([{'config': 'X', 'ok': True, 'figures': f}]))
    assert 'Caveats' in text and "plant's last /diagnostics" in text and '60 %' in text


def test_soak_figures_memory_slope_cpu_and_latency_over_time():
    mb = bs.MB
    t0 = 1000.0
    grows = [(t0 + 10 * i, 0.2 * 10 * i, int((50 + 0.5 * i) * mb)) for i in range(13)]
    flat = [(t0 + 10 * i, 0.1 * 10 * i, int(70 * mb)) for i in range(13)]
    procs = {'plant_simulator': {'series': [flat]}, 'bag_recorder': {'series': [grows]}}
    diag = [(t0 + i, 'plant_simulator', {'latency_p50_ms': str(1 + (i >= 60)),
                                         'latency_p99_ms': str(3 + (i >= 60))})
            for i in range(120)]
    diag.append((t0 + 5, 'current_driver', {'latency_p50_ms': '99'}))
    s = bs.soak_figures(procs, diag, (t0, t0 + 120.0))
    rec = s['processes']['bag_recorder']
    # after the warm-up (60 s of the 120 s loop): 0.5 MB / 10 s = 180 MB/hour
    assert rec['rss_slope_mb_per_hour'] == pytest.approx(180.0)
    assert rec['rss_slope_from_s'] == pytest.approx(60.0)
    assert rec['rss_trend'] == 'grows' and rec['rss_first_mb'] == pytest.approx(50.0)
    assert rec['cpu_loop_pct'] == pytest.approx(20.0)
    plant = s['processes']['plant_simulator']
    assert plant['rss_trend'] == 'flat' and plant['cpu_loop_pct'] == pytest.approx(10.0)
    assert plant['cpu_series_pct'][0] == (pytest.approx(5.0), pytest.approx(10.0))
    lat = s['latency']
    assert len(lat['series_ms']) == 120
    assert lat['first_half']['window_p50_ms']['median'] == 1.0
    assert lat['second_half']['window_p99_ms']['median'] == 4.0
    text = bs.format_soak({'seconds': 120, 'rate_hz': 1000.0, 'interval_s': 10.0,
                           'soak': s, 'run': {'ok': True}})
    assert '| bag_recorder | 50.0 | 56.0 | 56.0 | +180.00 | grows | 20.0 |' in text
    assert 'RSS slope from 60 s of the loop on' in text
    assert 'second_half' in text


def test_bench_cli_flags(monkeypatch):
    calls = []
    monkeypatch.setattr(bench, 'run_bench', lambda out, repeats, **kw: calls.append(
        ('bench', str(out), repeats, kw)))
    monkeypatch.setattr(bench, 'run_soak_bench', lambda out, seconds, interval, runs_dir,
                        **kw: calls.append(('soak', str(out), seconds, interval)))
    parser = build_parser()

    def run(*argv):
        args = parser.parse_args(['bench', *argv])
        assert args.func(args) == 0
        return calls.pop()

    name, out, repeats, kw = run()
    assert (name, out, repeats) == ('bench', 'out/bench.json', None)
    assert kw['offline_part'] and kw['suite_part'] and kw['floor_part'] and not kw['quick']
    _, _, _, kw = run('--offline')
    assert kw['offline_part'] and not kw['suite_part'] and not kw['floor_part']
    _, _, _, kw = run('--floor')
    assert kw['floor_part'] and not kw['offline_part'] and not kw['suite_part']
    _, _, repeats, kw = run('--suite', '--quick', '--repeats', '2', '--rates', '500,1000',
                            '--executors', 'events', '--suite-duration', '3')
    assert not kw['offline_part'] and kw['suite_part'] and kw['quick'] and repeats == 2
    assert kw['rates'] == [500.0, 1000.0] and kw['executors'] == ['events']
    assert kw['suite_duration'] == 3.0
    assert run('--suite')[3]['transports'] is None          # the default comparison
    assert run('--suite', '--transports', 'rclpy')[3]['transports'] == ['rclpy']
    assert run('--suite', '--transports', 'none')[3]['transports'] == []
    assert run('--suite')[3]['sensors'] == []
    assert run('--suite', '--sensors', 'rig,poor')[3]['sensors'] == ['rig', 'poor']
    assert run('--soak') == ('soak', 'out/soak.json', 600.0, 5.0)
    assert run('--soak', '30', '--soak-interval', '2', '--out', 'x.json') == (
        'soak', 'x.json', 30.0, 2.0)


@pytest.mark.parametrize('argv', [['--soak', '10', '--suite'], ['--soak', '10', '--floor'],
                                  ['--rates', '0,1000'],
                                  ['--executors', 'multi'], ['--repeats', '0'],
                                  ['--transports', 'zenoh'],
                                  ['--sensors', 'ideal'], ['--sensors', 'rig,good'],
                                  ['--soak', '-1']])
def test_bench_cli_refuses_bad_flags(argv, capsys):
    from mre_control.cli import main
    assert main(['bench', *argv]) == 2
    assert 'mre bench: error:' in capsys.readouterr().err


def test_machine_info_and_quick_preset():
    info = bench.machine_info()
    assert {'cpu', 'cores', 'python', 'numpy', 'rclpy', 'psutil', 'rmw', 'date'} <= set(info)
    assert bench.QUICK['repeats'] == 1 and bench.QUICK['rates'] == (1000.0,)
    assert bench.DEFAULTS['rates'] == bs.RATES


def test_floor_summary_from_the_plants_latencies_and_every_process_cpu():
    from mre_control.bench import floor as bf
    plant = {'roles': ['plant'], 'cpu_pct': 30.0, 'published': 10,
             'latency_ns': [500_000] * 6 + [1_500_000] * 2}        # 8 of 10 answered
    others = [{'roles': ['controller'], 'cpu_pct': 25.0},
              {'roles': ['driver'], 'cpu_pct': 20.0}]
    s = bf.summarize(plant, others, 1000.0)
    assert s['p50_ms'] == 0.5 and s['max_ms'] == 1.5
    assert s['unanswered_pct'] == pytest.approx(20.0)
    assert s['late_pct'] == pytest.approx(25.0)          # 2 of 8 slower than 1 ms
    assert s['cpu_pct'] == {'plant': 30.0, 'controller': 25.0, 'driver': 20.0}
    assert s['cpu_total_pct'] == 75.0
    empty = bf.summarize({'roles': ['plant'], 'cpu_pct': 1.0}, [], 1000.0)
    assert math.isnan(empty['p50_ms']) and math.isnan(empty['unanswered_pct'])


FLOOR_S = 0.5
"""Length of the floor runs below [s]."""


def _assert_loop_closed(s: dict, layout: str) -> None:
    """Samples went round the loop and came back with the stamps the plant sent: some
    answered, never more than were sent, and every latency (receive time - stamp) within
    the run's window, which a stamp not sent by the plant would leave. How many went
    unanswered depends on the machine's load (the bench measures it): reported, not
    bounded."""
    import warnings

    from mre_control.bench import floor as bf
    answered = round(s['published'] * (1 - s['unanswered_pct'] / 100.0))
    assert answered >= 10 and s['unanswered_pct'] >= 0.0, s
    window_ms = 1e3 * (FLOOR_S + bf.SETTLE_S + 30.0)
    assert 0.0 < s['p50_ms'] <= s['max_ms'] < window_ms, s
    if s['unanswered_pct'] > 0.0:
        warnings.warn(f'floor {layout}: {s["unanswered_pct"]:.1f} % of {s["published"]} '
                      'samples unanswered', stacklevel=2)


@pytest.mark.ros
def test_floor_single_process_closes_its_loop(ros_env):
    """A short real floor run in this process: samples go round the echo loop."""
    from mre_control.bench import floor as bf
    _assert_loop_closed(bf.floor_run('single', 1000.0, FLOOR_S), 'single')


@pytest.mark.ros
@pytest.mark.parametrize('layout,module,processes', [
    ('fastpath', 'fastpath', {'plant', 'controller', 'driver'}),
    ('fastpath-single', 'fastpath', {'controller+driver+plant'}),
    ('native', 'floor', {'plant', 'controller', 'driver'})])
def test_floor_on_the_native_transports_closes_its_loop(ros_env, layout, module, processes):
    """The floor on the native path (Python loops on the C transport, in three processes
    or on three threads of one; all C): the samples go round the loop and come back
    with their stamps, and every process's CPU is counted."""
    from mre_control.bench import floor as bf
    from mre_control.native import available
    if not available(module):
        pytest.skip(f'mre_control.native._{module} not built here')
    s = bf.floor_run(layout, 1000.0, FLOOR_S)
    _assert_loop_closed(s, layout)
    assert set(s['cpu_pct']) == processes
    assert s.get('hung', []) == []


def test_a_floor_echo_that_does_not_end_is_killed_and_named_not_fatal():
    """Once, an rclpy echo ran past its own timeout and the bench died of it: now the
    wait is bounded, the stuck process is killed, and the run keeps the others."""
    import subprocess
    import sys
    import time

    from mre_control.bench import floor as bf
    code = {'controller': 'print(\'{"roles": ["controller"], "cpu_pct": 12.5}\')',
            'driver': 'import time; time.sleep(60)'}
    procs = {r: subprocess.Popen([sys.executable, '-c', c], stdout=subprocess.PIPE, text=True)
             for r, c in code.items()}
    t0 = time.monotonic()
    others, hung = bf.collect_echoes(procs, 3.0)
    assert time.monotonic() - t0 < 10.0
    assert others == [{'roles': ['controller'], 'cpu_pct': 12.5}] and hung == ['driver']
    assert procs['driver'].poll() is not None                  # killed, reaped


def test_floor_refuses_an_unknown_layout():
    from mre_control.bench import floor as bf
    with pytest.raises(ValueError, match='layout'):
        bf.floor_run('quantum')


def test_tree_sampler_names_a_process_only_once_its_command_line_is_readable():
    """A child seen while its argv reads empty (exec in progress) is named at the next
    sample, not recorded as '?' (a '?' column appeared in a bench table)."""
    import os
    from types import SimpleNamespace
    sampler = bs.TreeSampler(os.getpid())
    argv = [[], ['/v/bin/python', '-m', 'mre_control.nodes.current_driver']]

    class Child:
        pid = 999999

        def oneshot(self):
            import contextlib
            return contextlib.nullcontext()

        def create_time(self):
            return 1.0

        def cmdline(self):
            return argv[0]

        def cpu_times(self):
            return SimpleNamespace(user=1.0, system=0.5)

        def memory_info(self):
            return SimpleNamespace(rss=1000)

    root = sampler.root
    sampler.root = SimpleNamespace(pid=root.pid, children=lambda recursive: [Child()],
                                   oneshot=root.oneshot, create_time=root.create_time,
                                   cmdline=root.cmdline, cpu_times=root.cpu_times,
                                   memory_info=root.memory_info)
    sampler.sample()
    assert {r.name for r in sampler.records.values()} == {bs.MONITOR}
    argv.pop(0)
    sampler.sample()
    names = {r.name for r in sampler.records.values()}
    assert names == {bs.MONITOR, 'current_driver'}


def test_the_sampler_runs_off_the_loops_cpu_and_comes_back(monkeypatch):
    """The bench's own threads run on the side's CPUs of the run's plan (not on the
    loop's) while it samples, a thread started before included; they are pinned only
    after the run started (mre run must see every CPU to plan its own), and restored
    afterwards."""
    import os
    import subprocess
    import sys
    import time
    monkeypatch.setattr(os, 'sched_getaffinity', lambda pid: {0, 1})
    assert bs.sampler_cpus(bs.SuiteConfig(rt_priority=0)) == {0}
    assert bs.sampler_cpus(bs.SuiteConfig(split=True, rt_priority=0)) == {0}
    assert bs.sampler_cpus(bs.SuiteConfig(cpus='none', rt_priority=0)) == frozenset()
    assert bs.sampler_cpus(bs.SuiteConfig()) == frozenset()      # FIFO: auto pins nothing
    assert bs.sampler_cpus(bs.SuiteConfig(single_process=True, rt_priority=0)) == frozenset()
    assert bs.sampler_cpus(bs.SuiteConfig(2000.0, rt_priority=0)) == frozenset()
    monkeypatch.undo()
    home = os.sched_getaffinity(0)
    target = frozenset({min(home)})
    started_with: list[set[int]] = []
    during: list[set[int]] = []

    def start(args, env):
        started_with.append(os.sched_getaffinity(0))
        return subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(0.5)'],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    monkeypatch.setattr(bs, 'start_run', start)
    import threading
    stop = threading.Event()
    early = threading.Thread(target=stop.wait)   # started before: a soak's listener
    early.start()
    try:
        run = bs.sampled_run([], {}, 30.0, on_sample=lambda: (during.append(
            {frozenset(os.sched_getaffinity(0)),
             frozenset(os.sched_getaffinity(early.native_id))}), time.sleep(0.05)),
            cpus=target)
        assert os.sched_getaffinity(early.native_id) == home
    finally:
        stop.set()
        early.join()
    assert run.returncode == 0
    assert started_with == [home] and during and all(c == {target} for c in during)
    assert os.sched_getaffinity(0) == home
