"""mre_control.core.running: run_metrics kept as running figures, block by block."""
from __future__ import annotations

import math

import numpy as np
import pytest

from mre_control.core.metrics import run_metrics
from mre_control.core.running import METRIC_ORDER, RunningMetrics

DT = 1e-3


def _columns(kind: str, n: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    t = np.arange(n) * DT
    if kind == 'settles':       # a damped oscillation after a bump, then quiet
        xs = 0.01 * np.exp(-t / 0.3) * np.cos(2 * np.pi * 1.5 * t)
    elif kind == 'random':      # a stationary road: never settles
        xs = 0.002 * rng.standard_normal(n)
    else:                       # below the floor throughout
        xs = 1e-5 * rng.standard_normal(n)
    return {'t': t, 'xs': xs, 'xu': 0.3 * xs + 1e-4 * rng.standard_normal(n),
            'acc_s': rng.standard_normal(n), 'force_cmd': 10 * rng.standard_normal(n),
            'current': rng.uniform(0, 2, n)}


@pytest.mark.parametrize('kind', ['settles', 'random', 'quiet'])
@pytest.mark.parametrize('block', [1, 7, 1000, 5000])
def test_block_by_block_equals_the_whole_run(kind, block):
    rng = np.random.default_rng(4)
    cols = _columns(kind, 5000, rng)
    running = RunningMetrics()
    for i in range(0, 5000, block):
        running.add({k: v[i:i + block] for k, v in cols.items()})
    want = run_metrics(cols)
    got = running.result()
    assert list(got) == list(want) == list(METRIC_ORDER)
    for key in want:
        # sums in another order: a few ulp over 5000 samples
        np.testing.assert_allclose(got[key], want[key], rtol=1e-12, equal_nan=True,
                                   err_msg=key)


def test_settling_of_an_exponential_decay_is_tau_ln_20():
    """|xs| = A exp(-t/tau) leaves the 5 % band for good at tau ln(1/0.05)."""
    tau, a = 0.2, 0.01
    t = np.arange(3000) * DT
    cols = {'t': t, 'xs': a * np.exp(-t / tau), 'xu': np.zeros_like(t),
            'acc_s': np.zeros_like(t), 'force_cmd': np.zeros_like(t),
            'current': np.zeros_like(t)}
    running = RunningMetrics()
    for i in range(0, 3000, 256):
        running.add({k: v[i:i + 256] for k, v in cols.items()})
    assert abs(running.result()['settling_time'] - tau * math.log(20.0)) <= DT


def test_the_staircase_stays_short_on_a_stationary_road():
    """Only suffix maxima are kept: a handful of steps for 200 000 random samples."""
    rng = np.random.default_rng(1)
    running = RunningMetrics()
    for _ in range(200):
        cols = _columns('random', 1000, rng)
        running.add(cols)
    assert len(running._steps_a) < 60


def test_without_samples_every_metric_is_nan():
    assert all(math.isnan(v) for v in RunningMetrics().result().values())
