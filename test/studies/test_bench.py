"""``mre bench --study``: the study throughput benchmark runs end to end on real
LocalClusters and reports figures consistent with themselves (numbers, never timing
bounds)."""
from __future__ import annotations

import json

import pytest

from mre_control.cli.app import main


def test_bench_study_measures_both_cluster_sizes(tmp_path, capsys):
    out = tmp_path / 'study.json'
    assert main(['bench', '--study', '--study-runs', '4', '--study-batches', '2',
                 '--study-trials', '0', '--study-repeats', '1', '--out', str(out)]) == 0
    result = json.loads(out.read_text())
    assert set(result['workers']) == {'1', '2'}
    # the in-process reference runs the same tasks, not one batch of all runs
    for b in [result['in_process']['batches'][0],
              *(w['batches'][0] for w in result['workers'].values())]:
        assert b['batch'] == 2 and b['tasks'] == 2 and len(b['samples']) == 1
        assert b['runs_per_s_min'] <= b['runs_per_s'] <= b['runs_per_s_max']
        assert all(s['load'] >= 0 and 0 <= s['other_cores'] for s in b['samples'])
        assert b['steps_per_s'] == pytest.approx(b['runs_per_s'] * 1000)  # 1 s at 1 kHz
    for w in result['workers'].values():
        assert w['task_overhead_s'] > 0 and w['batches'][0]['cpu_ms_per_run']['workers'] > 0
    assert result['in_process']['batches'][0]['cpu_ms_per_run']['workers'] == 0
    best = {n: w['batches'][0]['runs_per_s'] for n, w in result['workers'].items()}
    assert result['scaling_efficiency_1_to_2'] == best['2'] / (2 * best['1'])
    assert result['one_worker_of_in_process'] == (
        best['1'] / result['in_process']['batches'][0]['runs_per_s'])
    assert 'scaling efficiency 1 -> 2 workers' in capsys.readouterr().out
