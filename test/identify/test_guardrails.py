"""Guardrails: data that cannot give a trustworthy model must produce a warning or an
error, not a confident answer. Each case is run with the same budget that fits the
correctly scaled data well (the control case), so a poor result is the data's fault.
"""
import numpy as np
import pytest

from mre_control.core.params import TABLE1_MM
from mre_control.identify import data as D
from mre_control.identify import synthetic
from mre_control.identify.fit import FitOptions, fit

CONDITIONS = synthetic.grid([0.4e-3, 0.8e-3], [1.0, 20.0], [0.0, 4.0])
BUDGET = FitOptions(popsize=8, maxiter=100, seed=0)


@pytest.fixture(scope='module')
def records():
    return synthetic.sine_records(TABLE1_MM, CONDITIONS, cycles=2, per_cycle=60, noise=0.01,
                                  seed=3)


def _scaled(records, x=1.0, force=1.0):
    return [D.Record(r.name, r.t, r.x * x, r.force * force, r.current) for r in records]


def test_control_case_fits_well(records):
    assert D.validate(records, 4.0) == []
    result = fit(records, BUDGET)
    assert not result.poor and max(result.nrms.values()) < 0.03


@pytest.mark.parametrize('label, x, force', [
    ('displacement in mm declared as m', 1e3, 1.0),
    ('displacement in m declared as mm', 1e-3, 1.0),
    ('force in kN declared as N', 1.0, 1e-3),
])
def test_wrong_units_give_a_poor_fit(records, label, x, force):
    wrong = _scaled(records, x, force)
    result = fit(wrong, BUDGET)
    assert result.poor, label
    assert max(result.nrms.values()) > 0.1 or result.at_bounds
    assert any('poor fit' in w or 'pinned at its bound' in w for w in result.warnings)
    if x != 1.0:     # and the input check names the likely cause before any fit
        assert all('check the units' in w for w in D.validate(wrong, 4.0))


def test_pure_noise_record_is_flagged(records):
    rng = np.random.default_rng(0)
    base = records[0]
    noise = D.Record('noise', base.t, base.x, rng.normal(0.0, 10.0, base.t.size), base.current)
    (w,) = [w for w in D.validate([noise], 4.0) if "'noise'" in w]
    assert 'uncorrelated' in w
    alone = fit([noise], FitOptions(popsize=6, maxiter=30))
    assert alone.poor and alone.nrms['noise'] > 0.9
    mixed = fit(records + [noise], BUDGET)
    assert mixed.poor and mixed.nrms['noise'] > 0.9
    assert any("'noise'" in w for w in mixed.warnings)


def test_bound_overrides_and_fixes_are_checked():
    from mre_control.core.errors import ParameterError
    with pytest.raises(ParameterError, match='bound'):
        FitOptions(bounds={'k0a': (5.0, 1.0)})
    with pytest.raises(ParameterError, match='fix'):
        FitOptions(fixed={'nope': 1.0})
    opts = FitOptions(fixed={'A_a': 2.0, 'c0b': 0.0})
    assert 'c0b' not in opts.free and len(opts.free) == 10
