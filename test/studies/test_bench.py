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
                 '--study-trials', '0', '--out', str(out)]) == 0
    result = json.loads(out.read_text())
    assert set(result['workers']) == {'1', '2'}
    for w in result['workers'].values():
        (batch,) = w['batches']
        assert batch['batch'] == 2 and batch['tasks'] == 2
        assert batch['steps_per_s'] == pytest.approx(batch['runs_per_s'] * 1000)  # 1 s, 1 kHz
        assert w['task_overhead_s'] > 0
    best = {n: w['batches'][0]['runs_per_s'] for n, w in result['workers'].items()}
    assert result['scaling_efficiency_1_to_2'] == best['2'] / (2 * best['1'])
    assert 'scaling efficiency 1 -> 2 workers' in capsys.readouterr().out
