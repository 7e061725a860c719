"""``mre replay`` and the ``mre_replay`` fixture on the golden bags: new settings act as
their closed forms say, the checks pass and fail as they should, the output bag is a
run that replays again, bad input is one line with exit 2, the input is never written."""
from __future__ import annotations

import contextlib
import hashlib
import io
import json
from pathlib import Path
import shutil
import subprocess
import sys

import numpy as np
import pytest

from mre_control.bag import suite
from mre_control.bag.reader import bag_columns, read_bag
from mre_control.bag.writer import BagWriter
from mre_control.cli import main
from mre_control.core.metrics import METRIC_UNITS
from mre_sim.golden import write_run_bag

ROOT = Path(__file__).resolve().parents[2]
BAG = ROOT / 'bags' / 'bump_proposed'


def mre(*args: str) -> subprocess.CompletedProcess:
    """``mre replay ARGS`` in this process (its exit code, stdout and stderr): the
    replay's own work, without a Python start-up and the imports for every call. The
    command as a process is run by :func:`mre_processes`."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = main(['replay', *args])
        except SystemExit as exc:                  # argparse's own errors exit
            rc = exc.code
    return subprocess.CompletedProcess(['mre', 'replay', *args], rc, out.getvalue(),
                                       err.getvalue())


def mre_processes(*argvs: list[str]) -> list[subprocess.CompletedProcess]:
    """``python -m mre_control.cli replay ARGV`` as a process for each ARGV, all started
    at once (each spends most of its time starting Python and importing)."""
    procs = [subprocess.Popen([sys.executable, '-m', 'mre_control.cli', 'replay', *argv],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                              cwd=ROOT) for argv in argvs]
    done = []
    for proc in procs:
        out, err = proc.communicate(timeout=300)
        done.append(subprocess.CompletedProcess(proc.args, proc.returncode, out, err))
    return done


def tree_hash(path: Path) -> str:
    digest = hashlib.sha256()
    for p in sorted(path.rglob('*')):
        if p.is_file():
            digest.update(p.relative_to(path).as_posix().encode())
            digest.update(p.read_bytes())
    return digest.hexdigest()


def copy_without_config(src: Path, dst: Path, topics=None) -> Path:
    """``src``'s messages (or only ``topics``) in a new bag without custom_data: a
    recording the replay knows nothing about."""
    data = read_bag(src, topics=topics, raw=True)
    writer = BagWriter(dst, flush_interval=0.0)
    for topic, td in data.items():
        writer.add_topic(topic, td.msgtype, offered_qos_profiles=[suite.TOPICS[topic][1]])
    merged = sorted((int(t), topic, raw) for topic, td in data.items()
                    for t, raw in zip(td.log_ns, td.raw))
    for t, topic, raw in merged:
        writer.write(topic, raw, t)
    writer.close()
    return dst


def test_closed_loop_with_new_settings_is_the_offline_run_with_them(tmp_path, mre_replay):
    """Oracle: the generator's bag of the same scenario simulated with the settings."""
    settings = ['k_sliding=20', 'observer.c6=2000']
    write_run_bag(tmp_path / 'made', 'bump', 'proposed', 1.5, settings=settings)
    made = bag_columns(tmp_path / 'made')
    result = mre_replay(BAG, settings, mode='closed')
    for topic in result.topics:
        for name in suite.TOPIC_COLUMNS[topic]:
            np.testing.assert_array_equal(result.replayed[name], made[name], err_msg=name)
    assert not all(d.identical for d in result.differences)   # the settings did act


def test_open_loop_skyhook_is_the_clipped_skyhook_law(mre_replay):
    """Oracle: u = clip(c_sky vs, u_min, u_max) on the recorded vs; the recorded plant
    (and so its ride metrics) stays as recorded."""
    result = mre_replay(BAG, ['strategy=skyhook', 'c_sky=1234'], mode='open')
    vs = result.recorded['vs']
    force = result.topic(suite.FORCE)['force_cmd']
    ctrl = result.topic(suite.CONTROLLER_STATE)
    np.testing.assert_array_equal(ctrl['u_c'], 1234.0 * vs)
    np.testing.assert_array_equal(force, np.clip(1234.0 * vs, ctrl['u_min'], ctrl['u_max']))
    assert np.any(force != result.recorded['force_cmd'])
    rec, rep = result.metrics['recorded'], result.metrics['replayed']
    for key in ('rms_acc_s', 'peak_xs', 'peak_deflection'):
        assert rep[key] == rec[key]
    assert any('does not react' in note for note in result.notes)


def test_open_loop_passive_commands_the_passive_current(mre_replay):
    """The controller asks for the force 1.25 A gives; the driver's inverse model turns
    it back into the current (to the last bit or two of the round trip)."""
    result = mre_replay(BAG, ['strategy=passive', 'passive_current=1.25'], mode='open')
    np.testing.assert_allclose(result.topic(suite.CURRENT)['current'], 1.25, rtol=1e-15)
    assert result.metrics['replayed']['rms_current'] == pytest.approx(1.25, rel=1e-15)


def test_check_passes_unchanged_and_names_the_first_difference(tmp_path):
    # as a process: the exit codes of the command itself (0, 1 and 2)
    ok, bad, missing = mre_processes([str(BAG), '--check', '--mode', 'open'],
                                     [str(BAG), '--check', '--mode', 'open', '--set',
                                      'k_sliding=20'],
                                     [str(tmp_path / 'nothing'), '--check'])
    assert ok.returncode == 0, ok.stdout + ok.stderr
    assert bad.returncode == 1, bad.stdout + bad.stderr
    line, = bad.stdout.strip().splitlines()
    assert 'differs' in line and 'sample #' in line and ' s:' in line
    assert missing.returncode == 2, missing.stdout + missing.stderr
    said, = missing.stderr.strip().splitlines()
    assert said.startswith('mre replay: error: ') and 'no such bag' in said, said
    # a difference below the tolerance passes; the state topic is not even compared
    loose = mre(str(BAG), '--check', '--mode', 'open', '--set', 'k_sliding=20',
                '--rtol', '10', '--atol', '1e6')
    assert loose.returncode == 0, loose.stdout + loose.stderr
    only = mre(str(BAG), '--check', '--mode', 'open', '--set', 'k_sliding=20',
               '--topics', suite.HYSTERESIS)
    assert only.returncode == 0, only.stdout + only.stderr    # Phi^ does not use the gain


def test_output_bag_figures_and_comparison(tmp_path):
    before = tree_hash(BAG)
    out = tmp_path / 'out'
    proc = mre(str(BAG), '--out', str(out), '--mode', 'open', '--set', 'k_sliding=20')
    assert proc.returncode == 0, proc.stderr
    assert 'does not react' in proc.stdout
    assert tree_hash(BAG) == before                       # the input is only read
    doc = json.loads((out / 'comparison.json').read_text())
    force = next(f for f in doc['fields'] if f['field'] == 'force_cmd')
    assert force['unit'] == 'N' and force['max_abs'] > 0 and force['first'] is not None
    assert doc['metric_units'] == METRIC_UNITS
    assert {p.name for p in (out / 'figures').glob('*.png')} >= {'force.png', 'current.png'}
    replayed = read_bag(out / 'bag', raw=True)
    recorded = read_bag(BAG, raw=True)
    # the recorded counterparts beside the replayed ones, byte for byte
    assert replayed['/recorded' + suite.FORCE].raw == recorded[suite.FORCE].raw
    assert replayed[suite.STATE].raw == recorded[suite.STATE].raw
    assert replayed[suite.FORCE].raw != recorded[suite.FORCE].raw
    # the output is a run of its own: it carries its settings and replays unchanged
    again = mre(str(out / 'bag'), '--check')
    assert again.returncode == 0, again.stdout + again.stderr
    assert 'open-loop' in again.stdout
    assert mre(str(BAG), '--out', str(out)).returncode == 2    # never overwrites a bag


def _broken(tmp_path: Path) -> Path:
    bag = tmp_path / 'broken'
    shutil.copytree(BAG, bag)
    mcap = next(bag.glob('*.mcap'))
    mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 2])
    return bag


def _no_state(tmp_path: Path) -> Path:
    return copy_without_config(BAG, tmp_path / 'no_state', topics=[suite.FORCE])


@pytest.mark.parametrize('case, args, says', [
    ('missing', ['{tmp}/nothing'], 'no such bag'),
    ('broken', ['{broken}'], 'mre bag repair'),
    ('no state', ['{no_state}'], 'no /mre/state'),
    ('closed, no config', ['{bare}', '--mode', 'closed'], 'closed loop needs'),
    ('unknown key', [str(BAG), '--set', 'k_slidng=3'], 'k_slidng'),
    ('unknown observer key', [str(BAG), '--set', 'observer.c7=1'], 'observer.c7'),
    ('bad road option', [str(BAG), '--set', 'road.heigth=0.1'], 'road'),
    ('rtol 0', [str(BAG), '--check', '--rtol', '0'], 'rtol'),
    ('atol < 0', [str(BAG), '--check', '--atol=-1e-9'], 'atol'),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, case, args, says):
    paths = {'tmp': tmp_path}
    joined = ' '.join(args)
    if '{broken}' in joined:
        paths['broken'] = _broken(tmp_path)
    if '{no_state}' in joined:
        paths['no_state'] = _no_state(tmp_path)
    if '{bare}' in joined:
        paths['bare'] = copy_without_config(BAG, tmp_path / 'bare')
    argv = [a.format(**paths) for a in args]
    targets = [Path(a) for a in argv if Path(a).is_dir()]
    before = [tree_hash(p) for p in targets]
    proc = mre(*argv)
    assert proc.returncode == 2, (case, proc.stdout, proc.stderr)
    assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert 'Traceback' not in proc.stderr and says in proc.stderr, proc.stderr
    assert [tree_hash(p) for p in targets] == before


def test_a_bag_without_configuration_replays_open_loop_with_the_defaults(tmp_path,
                                                                          mre_replay):
    """The golden bags were made with the defaults, so a copy that lost its
    custom_data still replays exactly (at the rate its stamps give)."""
    bare = copy_without_config(BAG, tmp_path / 'bare')
    result = mre_replay(bare)
    assert result.mode == 'open' and result.config_source.startswith('none')
    assert result.recording.rate_hz == pytest.approx(1000.0, rel=1e-12)
    result.assert_identical()


def test_a_run_bag_is_configured_by_its_params_files(tmp_path):
    """``mre run`` names its params files in custom_data; the replay reads them."""
    from mre_control.runtime.replay import recorded_config
    from mre_control.runtime.suite import default_params_file, write_params_file
    from mre_sim.simulation import config_from_settings
    overrides = tmp_path / 'params_overrides.yaml'
    write_params_file(overrides, {'plant_simulator': {'scenario': 'bump', 'duration': 1.5},
                                  'switching_controller': {'k_sliding': 20.0}})
    custom = {'mre.generator': 'mre run', 'mre.params_files': str(default_params_file()),
              'mre.overrides_file': str(overrides)}
    cfg, source = recorded_config(tmp_path, custom)
    assert cfg == config_from_settings('bump', 'proposed', 1.5, settings=['k_sliding=20'])
    assert 'params files' in source
    overrides.unlink()
    assert recorded_config(tmp_path, custom)[0] is None


def test_the_plugin_is_declared_as_a_pytest11_entry_point(tmp_path):
    """setup.py's metadata (egg_info) registers mre_control.testing with pytest."""
    subprocess.run([sys.executable, 'setup.py', '-q', 'egg_info', '--egg-base',
                    str(tmp_path)], cwd=ROOT, check=True, capture_output=True, timeout=120)
    text = next(tmp_path.glob('*.egg-info')).joinpath('entry_points.txt').read_text()
    section = text.split('[pytest11]')[1].split('[')[0]
    assert 'mre_replay = mre_control.testing' in section


@pytest.mark.ros
@pytest.mark.slow
def test_nodes_in_lockstep_reproduce_the_bag_closed_loop(mre_replay, ros_env):
    """The plant simulator and the three nodes in lockstep, with the recorded settings:
    every topic's every field equal to the bag's (the stamps start at the run's own
    time, so the bytes differ in the header stamp only)."""
    result = mre_replay(BAG, mode='closed', through='nodes')
    assert result.attempts and all(n == result.samples
                                   for n in result.attempts[-1]['counts'].values())
    result.assert_identical()
    for topic in result.topics:
        for rec, rep in zip(result.recording.raw[topic], result.raw_replayed[topic]):
            assert rep[12:] == rec[12:], topic    # after CDR header (4) + stamp (8)
