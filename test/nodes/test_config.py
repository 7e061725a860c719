"""The parameter tables, the params file and the launch file.

config/mre_control.yaml and launch/suite.launch.py are generated from one table
(mre_control/runtime/suite.py): the committed files must equal the generated text, and the
params file's defaults must equal the core dataclasses' defaults.
"""
from __future__ import annotations

import ast
from dataclasses import fields
from pathlib import Path
import subprocess
import sys

import pytest
import yaml

from mre_control.core.controller import ControllerParams
from mre_control.core.observer import ObserverParams
from mre_control.core.params import PARAMETER_SETS, PlantParams
from mre_control.nodes import specs as specs_mod
from mre_control.runtime.suite import (
    ALL_NODES,
    CONTROLLER,
    DRIVER,
    NODES,
    OBSERVER,
    PLANT,
    REPO,
    effective_params,
    flatten,
    read_params_file,
    render_launch,
    render_params,
    specs_of,
)

PARAMS = REPO / 'config' / 'mre_control.yaml'
LAUNCH = REPO / 'launch' / 'suite.launch.py'


def test_committed_files_equal_the_generated_text():
    assert PARAMS.read_text() == render_params(), 'run python -m mre_control.runtime.suite --write'
    assert LAUNCH.read_text() == render_launch(), 'run python -m mre_control.runtime.suite --write'
    check = subprocess.run([sys.executable, '-m', 'mre_control.runtime.suite', '--check'],
                           capture_output=True, text=True, cwd=REPO, timeout=60)
    assert check.returncode == 0, check.stdout + check.stderr


def test_suite_module_does_not_import_rclpy():
    code = ('import sys, mre_control.runtime.suite, mre_control.nodes.specs; '
            'sys.exit("rclpy" in sys.modules)')
    assert subprocess.run([sys.executable, '-c', code], timeout=60).returncode == 0


def test_launch_file_starts_the_table_with_the_params_file():
    tree = ast.parse(LAUNCH.read_text())
    nodes = next(n for n in tree.body if isinstance(n, ast.Assign)
                 and n.targets[0].id == 'NODES')
    listed = [tuple(ast.literal_eval(e)) for e in nodes.value.elts]
    assert listed == [(e.package, e.name) for e in NODES]
    assert "'config', 'mre_control.yaml'" in LAUNCH.read_text()
    assert 'generate_launch_description' in {f.name for f in tree.body
                                             if isinstance(f, ast.FunctionDef)}


def test_the_launch_cpu_plan_is_mre_runs_auto_for_the_params_files_rate(tmp_path):
    from mre_control.runtime.suite import launch_cpu_plan
    normal = {'MRE_RT_PRIORITY': '0'}
    assert launch_cpu_plan(PARAMS, normal, allowed={0, 1}) == '1/0'    # 1000 Hz: pinned
    assert launch_cpu_plan(PARAMS, normal, allowed={0}) == 'none'
    assert launch_cpu_plan(PARAMS, {'MRE_RT_PRIORITY': '50'}, allowed={0, 1}) == 'none'
    assert launch_cpu_plan(PARAMS, {}, allowed={0, 1}) == 'none'       # real time: default
    assert launch_cpu_plan(PARAMS, {'MRE_CPUS': '0/1'}, allowed={0, 1}) == '0/1'
    assert launch_cpu_plan(PARAMS, {**normal, 'MRE_CPUS': 'auto'}, allowed={0, 1}) == '1/0'
    fast = tmp_path / 'fast.yaml'
    fast.write_text('plant_simulator:\n  ros__parameters:\n    rate_hz: 2000.0\n')
    assert launch_cpu_plan(fast, {}, allowed={0, 1}) == 'none'        # one CPU too few


def _launch_description(monkeypatch) -> list:
    """The launch file's description run against stand-ins of launch/launch_ros (not
    installable here): each action as (kind, args, kwargs)."""
    import types

    def kind(name):
        def make(*args, **kwargs):
            return (name, args, kwargs)
        return make

    class Config:
        def __init__(self, name):
            self.name = name

        def perform(self, context):
            return context[self.name]
    stubs = {
        'ament_index_python': types.ModuleType('ament_index_python'),
        'ament_index_python.packages': types.SimpleNamespace(
            get_package_share_directory=lambda pkg: str(REPO)),
        'launch': types.SimpleNamespace(LaunchDescription=list),
        'launch.actions': types.SimpleNamespace(
            DeclareLaunchArgument=kind('arg'), OpaqueFunction=kind('opaque'),
            SetEnvironmentVariable=kind('env')),
        'launch.substitutions': types.SimpleNamespace(
            EnvironmentVariable=kind('envvar'), LaunchConfiguration=Config),
        'launch_ros': types.ModuleType('launch_ros'),
        'launch_ros.actions': types.SimpleNamespace(Node=kind('node')),
    }
    for name, module in stubs.items():
        monkeypatch.setitem(sys.modules, name, module)
    monkeypatch.delenv('MRE_CPUS', raising=False)
    monkeypatch.delenv('MRE_RT_PRIORITY', raising=False)
    scope: dict = {}
    exec(compile(LAUNCH.read_text(), str(LAUNCH), 'exec'), scope)
    return scope['generate_launch_description']()


def test_the_launch_file_sets_the_cpu_plan_before_it_starts_the_nodes(monkeypatch):
    """MRE_CPUS comes from the params files, before the nodes."""
    import os

    from mre_control.ros.cpus import DEFAULT_RT_PRIORITY, auto_plan
    entities = _launch_description(monkeypatch)
    opaque = [e[2]['function'] for e in entities if e[0] == 'opaque']
    assert [f.__name__ for f in opaque] == ['cpu_plan', 'nodes']   # plan first
    plan = auto_plan(os.sched_getaffinity(0), 1000.0, 'nodes', DEFAULT_RT_PRIORITY)
    (env,) = opaque[0]({'params_file': str(PARAMS), 'extra_params_file': ''})
    assert env == ('env', ('MRE_CPUS', plan.spec() if plan else 'none'), {})


def test_the_launch_file_layers_extra_params_files_after_the_package_file(monkeypatch,
                                                                          tmp_path):
    """extra_params_file: each node gets the package file, then every extra file in the
    given order (rcl applies them so); the CPU plan reads the rate the last file sets."""
    entities = _launch_description(monkeypatch)
    args = {e[1][0]: e[2]['default_value'] for e in entities if e[0] == 'arg'}
    assert args['params_file'].endswith('config/mre_control.yaml')
    assert args['extra_params_file'] == ''
    fit, fast = tmp_path / 'fit.yaml', tmp_path / 'fast.yaml'
    fit.write_text('plant_simulator:\n  ros__parameters:\n    plant.k0a: 3.0e4\n')
    fast.write_text('/**:\n  ros__parameters:\n    rate_hz: 2000.0\n')
    context = {'params_file': str(PARAMS), 'extra_params_file': f'{fit}, {fast}',
               'sensors': 'ideal', 'plant': 'simulator'}
    cpu_plan, suite_nodes = (e[2]['function'] for e in entities if e[0] == 'opaque')
    nodes = suite_nodes(context)
    assert [n[2]['name'] for n in nodes] == [e.name for e in NODES]
    assert all(n[2]['executable'] == n[2]['name'] for n in nodes)
    assert all(n[2]['parameters'] == [str(PARAMS), str(fit), str(fast)] for n in nodes)
    default = suite_nodes({**context, 'extra_params_file': ''})
    assert all(n[2]['parameters'] == [str(PARAMS)] for n in default)
    import os

    from mre_control.ros.cpus import auto_plan
    plan = auto_plan(os.sched_getaffinity(0), 2000.0, 'nodes')
    assert cpu_plan(context) == [('env', ('MRE_CPUS', plan.spec() if plan else 'none'), {})]



def test_the_launch_file_adds_the_estimator_for_rig_sensors(monkeypatch):
    """sensors: the estimator joins and the plant is rewired (on top of every params
    file); plant:=external leaves the plant simulator out."""
    entities = _launch_description(monkeypatch)
    _, nodes = (e[2]['function'] for e in entities if e[0] == 'opaque')
    context = {'params_file': str(PARAMS), 'extra_params_file': '', 'sensors': 'ideal',
               'plant': 'simulator'}
    assert [n[2]['executable'] for n in nodes(context)] == [e.name for e in NODES]
    rig = nodes({**context, 'sensors': 'poor', 'plant': 'external'})
    assert [n[2]['executable'] for n in rig] == [OBSERVER, CONTROLLER, DRIVER,
                                                 'state_estimator']
    assert rig[-1][2]['parameters'][0] == str(PARAMS)
    assert rig[-1][2]['parameters'][1]['sensors'] == 'poor'
    with_plant = nodes({**context, 'sensors': 'rig'})
    assert with_plant[0][2]['executable'] == PLANT
    assert with_plant[0][2]['parameters'][1] == {
        'sensors': 'typical', 'state_source': 'estimator', 'min_subscribers': 1,
        'wait_for_nodes': 'state_estimator'}

def _file_values(node: str) -> dict:
    doc = yaml.safe_load(PARAMS.read_text())
    return {**flatten(doc['/**']['ros__parameters']), **flatten(doc[node]['ros__parameters'])}


def test_params_file_lists_every_parameter_of_every_node():
    doc = yaml.safe_load(PARAMS.read_text())
    assert set(doc) == {'/**'} | {e.name for e in ALL_NODES}
    for entry in ALL_NODES:
        declared = {s.name for s in specs_of(entry.name)}
        assert set(_file_values(entry.name)) >= declared, entry.name
        own = set(flatten(doc[entry.name]['ros__parameters']))
        assert own <= declared, own - declared


def test_params_file_defaults_equal_the_core_dataclasses():
    """Independent of the spec tables: read the YAML, compare with the dataclasses."""
    plant, ctrl, obs = PlantParams(), ControllerParams(), ObserverParams()
    c = _file_values(CONTROLLER)
    for f in fields(ControllerParams):
        assert c[f.name] == getattr(ctrl, f.name), f.name
        assert type(c[f.name]) is type(getattr(ctrl, f.name)), f.name
    o = _file_values(OBSERVER)
    for f in fields(ObserverParams):
        assert o[f.name] == getattr(obs, f.name), f.name
    for node, prefix in ((CONTROLLER, 'nominal'), (OBSERVER, 'nominal'), (DRIVER, 'nominal'),
                         (PLANT, 'plant')):
        values = _file_values(node)
        for f in fields(PlantParams):
            assert values[f'{prefix}.{f.name}'] == getattr(plant, f.name), (node, f.name)
            assert isinstance(values[f'{prefix}.{f.name}'], float)
    d = _file_values(DRIVER)
    assert d['i_max'] == ctrl.i_max and d['failsafe_current'] == 0.0
    assert d['watchdog_timeout'] == pytest.approx(5.0 / _file_values(PLANT)['rate_hz'])
    assert _file_values(PLANT)['rate_hz'] == 1000.0


@pytest.mark.parametrize('node', [e.name for e in ALL_NODES])
def test_every_spec_has_units_a_range_and_a_valid_default(node):
    for s in specs_of(node):
        assert len(s.description) > 20, s.name
        if isinstance(s.default, float):
            assert '[' in s.description, f'{s.name}: no units'
            assert s.lo is not None and s.lo <= s.default <= s.hi, s.name
        elif isinstance(s.default, int) and not isinstance(s.default, bool):
            assert s.lo is not None and s.lo <= s.default <= s.hi, s.name
        elif isinstance(s.default, str) and s.choices:
            assert s.default in s.choices, s.name
    structural = {'rate_hz', 'qos_depth', 'lockstep', 'substeps', 'rbf_count', 'scenario',
                  'duration', 'form'}
    for s in specs_of(node):
        if s.name in structural:
            assert s.read_only, s.name


def test_every_core_field_is_a_parameter():
    names = {n: {s.name for s in specs_of(n)} for n in (PLANT, OBSERVER, CONTROLLER, DRIVER)}
    assert {f.name for f in fields(ControllerParams)} <= names[CONTROLLER]
    assert {f.name for f in fields(ObserverParams)} <= names[OBSERVER]
    for node in (OBSERVER, CONTROLLER, DRIVER):
        assert {f'nominal.{f.name}' for f in fields(PlantParams)} <= names[node]
    assert {f'plant.{f.name}' for f in fields(PlantParams)} <= names[PLANT]


def test_named_parameter_sets_fit_the_ros_ranges():
    by_name = {s.name: s for s in specs_mod.plant_field_specs('plant', 'x')}
    for pset in PARAMETER_SETS.values():
        for key, value in pset.as_dict().items():
            s = by_name[f'plant.{key}']
            assert s.lo <= value <= s.hi, key


@pytest.mark.ros
def test_effective_params_resolve_like_rclpy(tmp_path: Path):
    """A node section beats /** whatever the file order; later files win otherwise: the
    resolution `mre run` predicts is the one rclpy applies."""
    import rclpy
    from rclpy.context import Context

    from mre_control.nodes.switching_controller import SwitchingControllerNode
    from mre_control.runtime.suite import write_params_file
    base = read_params_file(PARAMS)
    over = {'/**': {'k_sliding': 1.0, 'lam': 3.0}, CONTROLLER: {'c1': 7.0}}
    eff = effective_params([base, over])
    assert base[CONTROLLER]['k_sliding'] != 1.0
    assert eff[CONTROLLER]['k_sliding'] == base[CONTROLLER]['k_sliding']   # node section wins
    assert eff[CONTROLLER]['lam'] == 3.0 and eff[OBSERVER]['lam'] == 3.0
    assert eff[CONTROLLER]['c1'] == 7.0
    path = tmp_path / 'over.yaml'
    write_params_file(path, over)
    ctx = Context()
    rclpy.init(context=ctx, args=['--ros-args', '--params-file', str(PARAMS),
                                  '--params-file', str(path)])
    try:
        node = SwitchingControllerNode(context=ctx)
        got = {name: node.get_parameter(name).value for name in node.specs}
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
    assert got == eff[CONTROLLER]


def test_the_controllers_own_observer_must_equal_the_observer_node():
    """With hysteresis_source internal the loop runs on the controller's copy: a copy
    that differs from the hysteresis_observer node (whose estimate is what a bag records)
    is refused, naming both; through the topic it is allowed."""
    from mre_control.core.errors import ParameterError
    from mre_control.runtime.suite import (
        CONTROLLER,
        OBSERVER,
        config_from_params,
        default_params_file,
        effective_params,
        read_params_file,
    )
    base = read_params_file(default_params_file())
    both = effective_params([base, {OBSERVER: {'c6': 4.0}, CONTROLLER: {'observer.c6': 4.0}}])
    assert config_from_params(both, duration=1.0).observer.c6 == 4.0
    one = effective_params([base, {OBSERVER: {'c6': 4.0}}])
    with pytest.raises(ParameterError, match='observer.c6'):
        config_from_params(one, duration=1.0)
    topic = effective_params([base, {OBSERVER: {'c6': 4.0},
                                     CONTROLLER: {'hysteresis_source': 'topic'}}])
    assert config_from_params(topic, duration=1.0).observer.c6 == 4.0
