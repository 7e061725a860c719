"""Round trip: records made by the project's own model (RK4 in time on core.absorber) at
the paper's test conditions (0.4 and 0.8 mm; 1, 10, 20 Hz; 0, 2, 4 A; 1 % force noise)
are fitted, and the refitted model must reproduce the force

* on the fitted records within NRMS < 3 % (the noise alone gives 1 %), and
* on held-out conditions (0.6 mm; 5 and 15 Hz; 1 and 3 A; noise-free) within 3 %,

for Table 1 and for a perturbed parameter set whose A_a (3) is NOT the normalisation
the fit uses (A_a fixed at 2), so the comparison is of forces and of the identifiable
combinations (alpha k0, c0, (1 - alpha) k0 A, beta, force bound), not raw parameters.
Budgets are small (population 100, 200 generations): about 2-3 s per fit.
"""
import numpy as np
import pytest

from mre_control.core.params import TABLE1_MM, PlantParams
from mre_control.identify import model, synthetic
from mre_control.identify.fit import FitOptions, fit, identifiable
from mre_control.identify.model import NAMES

PERTURBED = TABLE1_MM.with_values(
    k0a=28e3, k0b=9e3, c0a=80.0, c0b=15.0, alpha_a=0.55, alpha_b=0.07, A_a=3.0, A_b=0.1,
    beta_a=5e3, beta_b=250.0, gamma_a=-500.0, gamma_b=400.0)
FIT_CONDITIONS = synthetic.grid([0.4e-3, 0.8e-3], [1.0, 10.0, 20.0], [0.0, 2.0, 4.0])
HELD_OUT = synthetic.grid([0.6e-3], [5.0, 15.0], [1.0, 3.0])
TOLERANCE = 0.03
OPTIONS = dict(popsize=10, maxiter=200, seed=0)


def _theta(p):
    return {n: getattr(p, n) for n in NAMES}


@pytest.fixture(scope='module', params=['table1', 'perturbed'])
def case(request):
    truth: PlantParams = TABLE1_MM if request.param == 'table1' else PERTURBED
    recs = synthetic.sine_records(truth, FIT_CONDITIONS, cycles=2, per_cycle=100,
                                  noise=0.01, seed=3)
    result = fit(recs, FitOptions(**OPTIONS))
    return request.param, truth, recs, result


def test_fit_reproduces_the_fitted_records(case):
    _, _, recs, result = case
    assert len(result.nrms) == len(recs) == 18
    assert max(result.nrms.values()) < TOLERANCE
    assert min(result.nrms.values()) > 0.005     # not below the 1 % noise: no overfit
    assert not result.poor and result.warnings == []


def test_fit_predicts_held_out_conditions(case):
    _, truth, _, result = case
    held = synthetic.sine_records(truth, HELD_OUT, cycles=2, per_cycle=100)
    theta = np.array([[result.params[n] for n in NAMES]])
    assert model.nrms(theta, model.pack(held)).max() < TOLERANCE


def test_identifiable_combinations_are_recovered(case):
    name, truth, _, result = case
    currents = [0.0, 2.0, 4.0]
    got, want = identifiable(result.params, currents), identifiable(_theta(truth), currents)
    for key, tol in (('alpha_k0', 0.03), ('c0', 0.03), ('hysteretic_k0A', 0.05),
                     ('beta', 0.03), ('hysteretic_force_bound', 0.03)):
        np.testing.assert_allclose(got[key], want[key], rtol=tol, err_msg=key)
    if name == 'table1':      # the normalisation A_a = 2 is the truth's: raw values too
        for n in ('k0a', 'k0b', 'c0a', 'alpha_a', 'beta_a'):
            assert result.params[n] == pytest.approx(getattr(truth, n), rel=0.03), n
    else:                      # A_a is held at 2, not the truth's 3
        assert result.params['A_a'] == 2.0


def test_result_is_admissible_and_refinement_does_not_hurt(case):
    _, _, _, result = case
    plant = result.plant()
    assert plant.k0a == result.params['k0a'] and plant.i_max == 4.0
    assert result.cost <= result.cost_de * (1 + 1e-12)
    assert result.generations <= OPTIONS['maxiter']


def test_same_seed_same_answer_another_seed_another_path():
    recs = synthetic.sine_records(TABLE1_MM, FIT_CONDITIONS[::4], cycles=2, per_cycle=60,
                                  noise=0.01, seed=5)
    a = fit(recs, FitOptions(popsize=8, maxiter=40, seed=11))
    b = fit(recs, FitOptions(popsize=8, maxiter=40, seed=11))
    assert a.params == b.params
    c = fit(recs, FitOptions(popsize=8, maxiter=40, seed=12))
    assert c.params != a.params
