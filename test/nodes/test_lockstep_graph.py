"""The four nodes through the ROS graph (in one process, on one executor), in lockstep,
equal `mre simulate` of the same settings sample for sample: every column of
timeseries.csv, bit for bit."""
from __future__ import annotations

import numpy as np
import pytest
from rclpy.parameter import Parameter

pytestmark = pytest.mark.ros

CASES = {
    'bump/proposed': ({'scenario': 'bump', 'road': 'start=0.1'}, {}),
    # Phi^ through /mre/hysteresis instead of the controller's own observer copy
    'bump/proposed/hysteresis_topic': ({'scenario': 'bump', 'road': 'start=0.1'},
                                       {'hysteresis_source': 'topic'}),
    'sine/skyhook/substeps': ({'scenario': 'sine', 'substeps': 2}, {'strategy': 'skyhook'}),
    'random/adaptive/literal': ({'scenario': 'random', 'plant_set': 'table1_literal_si'},
                                {'strategy': 'adaptive', 'k_sliding': 4.0}),
    'chirp/passive': ({'scenario': 'chirp'}, {'strategy': 'passive', 'passive_current': 1.5}),
}


def _run(ros, tmp_path, plant: dict, controller: dict, duration: float = 0.5):
    from mre_control.bag.stream import TimeseriesWriter
    from mre_control.nodes.run_monitor import RunMonitorNode
    from mre_control.runtime.suite import (
        CONTROLLER,
        NODES,
        PLANT,
        default_params_file,
        effective_params,
        node_class,
        read_params_file,
    )
    overrides = {PLANT: {'lockstep': True, 'duration': duration, 'min_subscribers': 4,
                         **plant},
                 CONTROLLER: controller, '/**': {'lockstep': True}}
    if controller.get('strategy') == 'passive':
        overrides[PLANT]['initial_current'] = controller['passive_current']
    params = effective_params([read_params_file(default_params_file()), overrides])
    writer = TimeseriesWriter(tmp_path / 'timeseries.csv', 1000.0)
    monitor = ros.add(RunMonitorNode(1000.0, sink=writer, context=ros.context))
    nodes = {}
    for entry in NODES:
        values = params[entry.name]
        nodes[entry.name] = ros.add(node_class(entry)(
            context=ros.context,
            parameter_overrides=[Parameter(k, value=v) for k, v in values.items()]))
    assert ros.spin_until(monitor.inputs_matched, timeout=10.0)
    monitor.subscribe_state()
    plant_node = nodes[PLANT]
    assert ros.spin_until(lambda: plant_node.finished, timeout=30.0)
    ros.spin_for(0.1)
    monitor.finish()
    writer.close()
    return params, plant_node, writer


@pytest.mark.parametrize('case', sorted(CASES))
def test_lockstep_graph_equals_simulate(ros, tmp_path, case):
    """... and what the monitor streamed to timeseries.csv, and its running metrics,
    equal the offline run's columns and run_metrics."""
    from mre_control.core.metrics import run_metrics
    from mre_control.runtime.suite import config_from_params
    from mre_sim.simulation import COLUMNS, simulate
    plant, controller = CASES[case]
    params, plant_node, writer = _run(ros, tmp_path, plant, controller)
    reference = simulate(config_from_params(params))
    summary = writer.summary()
    table = np.loadtxt(tmp_path / 'timeseries.csv', delimiter=',', skiprows=1)
    cols = {name: table[:, i] for i, name in enumerate(COLUMNS)}
    with open(tmp_path / 'timeseries.csv') as fh:
        assert fh.readline().strip().split(',') == list(COLUMNS)
    assert summary['samples'] == 500 and summary['state_gaps'] == 0
    assert not any(summary['missing'].values()), summary
    assert plant_node.counters['timeouts'] == 0
    for name in COLUMNS:
        np.testing.assert_array_equal(cols[name], reference.columns[name], err_msg=name)
    # not a trivial run: the plant moved and the coil was driven
    assert np.max(np.abs(reference.columns['xs'])) > 1e-5
    if controller.get('strategy') != 'passive':
        assert np.ptp(reference.columns['current']) > 0.1
    want = run_metrics(reference.columns)
    got = writer.metrics.result()
    for key, value in want.items():
        np.testing.assert_allclose(got[key], value, rtol=1e-12, equal_nan=True,
                                   err_msg=key)


@pytest.mark.parametrize('grade', ['typical', 'poor'])
def test_lockstep_graph_with_rig_sensors_equals_simulate_rig(ros, tmp_path, grade):
    # The plant publishes raw sensors and its truth on /mre/state_truth; the estimator
    # publishes /mre/state; controller, observer and driver unchanged: sample for sample
    # the offline rig loop (mre simulate --sensors GRADE), truth and estimates, as the
    # monitor streams them to timeseries.csv.
    from mre_control.bag.samples import ESTIMATE_COLUMNS
    from mre_control.bag.stream import TimeseriesWriter
    from mre_control.core.sensors import sensor_suite
    from mre_control.nodes.run_monitor import RunMonitorNode
    from mre_control.runtime.suite import (
        ESTIMATOR,
        ESTIMATOR_ENTRY,
        NODES,
        PLANT,
        config_from_params,
        default_params_file,
        effective_params,
        node_class,
        read_params_file,
    )
    from mre_sim.rig_loop import simulate_rig
    from mre_sim.simulation import COLUMNS
    overrides = {PLANT: {'lockstep': True, 'duration': 0.5, 'scenario': 'bump',
                         'road': 'start=0.1', 'sensors': grade, 'sensor_seed': 5,
                         'state_source': 'estimator', 'min_subscribers': 2,
                         'wait_for_nodes': 'state_estimator,mre_run_monitor'},
                 ESTIMATOR: {'sensors': grade, 'min_subscribers': 2,
                             'wait_for_nodes': 'switching_controller,current_driver'},
                 '/**': {'lockstep': True}}
    params = effective_params([read_params_file(default_params_file()), overrides])
    writer = TimeseriesWriter(tmp_path / 'timeseries.csv', 1000.0, rig=True)
    monitor = ros.add(RunMonitorNode(1000.0, lockstep=True, rig=True, sink=writer,
                                     context=ros.context))
    nodes = {}
    for entry in NODES + (ESTIMATOR_ENTRY,):
        nodes[entry.name] = ros.add(node_class(entry)(
            context=ros.context,
            parameter_overrides=[Parameter(k, value=v) for k, v in params[entry.name].items()]))
    assert ros.spin_until(monitor.inputs_matched, timeout=10.0)
    monitor.subscribe_state()
    plant_node = nodes[PLANT]
    assert ros.spin_until(lambda: plant_node.finished, timeout=60.0)
    ros.spin_for(0.1)
    monitor.finish()
    writer.close()
    summary = writer.summary()
    with open(tmp_path / 'timeseries.csv') as fh:
        names = fh.readline().strip().split(',')
    assert names == list(COLUMNS + ESTIMATE_COLUMNS)
    table = np.loadtxt(tmp_path / 'timeseries.csv', delimiter=',', skiprows=1)
    cols = {name: table[:, i] for i, name in enumerate(names)}
    reference = simulate_rig(config_from_params(params), sensor_suite(grade), seed=5)
    assert summary['samples'] == 500 and plant_node.counters['timeouts'] == 0
    assert summary['missing']['estimate'] == 0, summary
    for name in names:
        np.testing.assert_array_equal(cols[name], reference.columns[name], err_msg=name)
    # the estimate is not the truth: the controller really ran on the estimate
    assert not np.array_equal(reference.columns['xs_hat'], reference.columns['xs'])
