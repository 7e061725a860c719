"""PlantParams: validation, the named Table-1 sets and their unit conversion.

Expected values are the paper's printed numbers (Table 1, section 5) and the
conversion factors derived from dimensions: read in N, mm, s, a stiffness in N/mm and
a damping in N s/mm become SI by x1000; beta and gamma multiply |v| z [mm²/s] to give
dz/dt [mm/s], so they are in 1/mm and become 1/m by x1000; A and alpha are
dimensionless and the coil current is in A, so they (and their slopes per A) stay.
"""
import dataclasses
import math

import numpy as np
import pytest

from mre_control.core.errors import ParameterError
from mre_control.core.params import (
    PARAMETER_SETS,
    PLANT_KEYS,
    TABLE1_LITERAL_SI,
    TABLE1_MM,
    PlantParams,
    parameter_set,
)

FIELDS = [f.name for f in dataclasses.fields(PlantParams)]

# Table 1 as printed (header slip read as A_b, beta_b, gamma_b; "a_b" as alpha_b)
TABLE1_PRINTED = {
    'k0a': 22.0, 'c0a': 0.05, 'alpha_a': 0.65, 'A_a': 2.0, 'beta_a': 3.8, 'gamma_a': -1.0,
    'k0b': 12.0, 'c0b': 0.01, 'alpha_b': 0.05, 'A_b': 0.2, 'beta_b': 0.33, 'gamma_b': 0.3,
}
# Section 5's car, SI as printed
CAR = {'ms': 2.45, 'mu': 1.0, 'ks': 900.0, 'cs': 8.0, 'kt': 2500.0, 'i_max': 4.0}
MM_TO_SI = {
    'k0a': 1e3, 'k0b': 1e3,          # N/mm -> N/m, N/(mm A) -> N/(m A)
    'c0a': 1e3, 'c0b': 1e3,          # N s/mm -> N s/m
    'beta_a': 1e3, 'beta_b': 1e3,    # 1/mm -> 1/m
    'gamma_a': 1e3, 'gamma_b': 1e3,
    'alpha_a': 1.0, 'alpha_b': 1.0,  # dimensionless (per A)
    'A_a': 1.0, 'A_b': 1.0,
}


# ------------------------------------------------------------- validation

def raises_naming(name, **values):
    with pytest.raises(ParameterError) as info:
        PlantParams(**values)
    assert info.value.name == name
    assert name in str(info.value)
    return info.value


@pytest.mark.parametrize('field', FIELDS)
@pytest.mark.parametrize('bad', [math.nan, math.inf, -math.inf, 'abc', None])
def test_non_finite_field_is_named(field, bad):
    err = raises_naming(field, **{field: bad})
    assert 'finite' in err.allowed


@pytest.mark.parametrize('field, value', [
    ('ms', 0.0), ('ms', -1.0), ('ms', -0.0), ('mu', 0.0), ('mu', -2.0), ('kt', 0.0),
    ('i_max', 0.0), ('i_max', -4.0), ('ks', -1.0), ('cs', -1e-9),
])
def test_non_positive_field_is_named(field, value):
    err = raises_naming(field, **{field: value})
    assert err.value == value


@pytest.mark.parametrize('field', ['ks', 'cs'])
def test_zero_spring_or_damper_is_allowed(field):
    assert getattr(PlantParams(**{field: 0.0}), field) == 0.0


@pytest.mark.parametrize('values, name, at_current', [
    ({'alpha_b': 0.1}, 'alpha_a/alpha_b', 4.0),          # alpha(4) = 1.05
    ({'i_max': 10.0}, 'alpha_a/alpha_b', 10.0),          # alpha(10) = 1.15
    ({'alpha_b': 0.0875}, 'alpha_a/alpha_b', 4.0),       # alpha(4) = 1 exactly
    ({'alpha_a': 1.0, 'alpha_b': -0.1}, 'alpha_a/alpha_b', 0.0),
    ({'alpha_a': 0.0}, 'alpha_a/alpha_b', 0.0),
    ({'alpha_b': -0.2}, 'alpha_a/alpha_b', 4.0),         # alpha(4) = -0.15
    ({'k0b': -6000.0}, 'k0a/k0b', 4.0),                  # k0(4) = -2000 N/m
    ({'k0a': 0.0}, 'k0a/k0b', 0.0),
    ({'c0b': -20.0}, 'c0a/c0b', 4.0),                    # c0(4) = -30
    ({'A_b': -1.0}, 'A_a/A_b', 4.0),                     # A(4) = -2
    ({'gamma_a': -3900.0}, 'beta/gamma', 0.0),           # beta + gamma < 0
    ({'gamma_a': 3900.0}, 'beta/gamma', 0.0),            # beta < |gamma|
    ({'gamma_b': 2000.0}, 'beta/gamma', 4.0),            # gamma(4) = 7000 > beta(4)
    ({'beta_b': -1000.0}, 'beta/gamma', 4.0),            # beta(4) = -200
])
def test_current_dependent_coefficients_checked_at_both_ends(values, name, at_current):
    err = raises_naming(name, **values)
    assert f'I={at_current} A' in err.allowed


def test_table1_sets_are_valid_and_frozen():
    for p in (TABLE1_MM, TABLE1_LITERAL_SI):
        assert PlantParams(**p.as_dict()) == p
        with pytest.raises(dataclasses.FrozenInstanceError):
            p.ms = 3.0


def test_gamma_changes_sign_near_3_3_amps():
    """Paper-notes item 9: gamma(I) = -1 + 0.3 I (per mm) is negative below 10/3 A."""
    for p in (TABLE1_MM, TABLE1_LITERAL_SI):
        assert p.coefficients(3.3)[5] < 0.0 < p.coefficients(3.34)[5]


# ------------------------------------------------------------- with_values

def test_with_values_rejects_unknown_names():
    with pytest.raises(ParameterError) as info:
        TABLE1_MM.with_values(ms=3.0, zeta=1.0)
    assert info.value.name == 'zeta'
    assert 'ms' in info.value.allowed


def test_with_values_replaces_validates_and_copies():
    q = TABLE1_MM.with_values(ms=3.0, ks='950')
    assert (q.ms, q.ks) == (3.0, 950.0)
    assert TABLE1_MM.ms == 2.45
    assert {k: v for k, v in q.as_dict().items() if k not in ('ms', 'ks')} == \
        {k: v for k, v in TABLE1_MM.as_dict().items() if k not in ('ms', 'ks')}
    with pytest.raises(ParameterError) as info:
        TABLE1_MM.with_values(ms=-1.0)
    assert info.value.name == 'ms'


# ------------------------------------------------------------- derived quantities

@pytest.mark.parametrize('p, b_expected', [
    (TABLE1_MM, (1 / 2.45, (900 + 0.65 * 22000) / 2.45, (8 + 50) / 2.45)),
    (TABLE1_LITERAL_SI, (1 / 2.45, (900 + 0.65 * 22) / 2.45, (8 + 0.05) / 2.45)),
    (PlantParams(ms=2.0, ks=100.0, alpha_a=0.5, k0a=1000.0, cs=4.0, c0a=6.0),
     (0.5, 300.0, 5.0)),
])
def test_b_true(p, b_expected):
    np.testing.assert_allclose(p.b_true, b_expected, rtol=1e-14)


@pytest.mark.parametrize('current, expected', [
    (0.0, (22000.0, 50.0, 0.65, 2.0, 3800.0, -1000.0)),
    (2.0, (46000.0, 70.0, 0.75, 2.4, 4460.0, -400.0)),
    (4.0, (70000.0, 90.0, 0.85, 2.8, 5120.0, 200.0)),
])
def test_coefficients_eq3(current, expected):
    np.testing.assert_allclose(TABLE1_MM.coefficients(current), expected, rtol=1e-14)


def test_z_bound():
    np.testing.assert_allclose(TABLE1_MM.z_bound(0.0), 2.0 / 2800.0, rtol=1e-14)
    np.testing.assert_allclose(TABLE1_MM.z_bound(4.0), 2.8 / 5320.0, rtol=1e-14)
    np.testing.assert_allclose(TABLE1_LITERAL_SI.z_bound(0.0), 2.0 / 2.8, rtol=1e-14)
    # beta + gamma = 0 is admissible (bounded by beta >= |gamma|) but z is unbounded
    assert PlantParams(beta_a=1000.0, gamma_a=-1000.0).z_bound(0.0) == math.inf


def test_as_dict_keys():
    assert tuple(TABLE1_MM.as_dict()) == PLANT_KEYS + ('i_max',)


# ------------------------------------------------------------- named sets

def test_parameter_set_lookup():
    assert parameter_set('table1_mm') is TABLE1_MM
    assert parameter_set('table1_literal_si') is TABLE1_LITERAL_SI
    assert set(PARAMETER_SETS) == {'table1_mm', 'table1_literal_si'}


@pytest.mark.parametrize('name', ['nope', 'TABLE1_MM', '', 'table1'])
def test_parameter_set_unknown_name(name):
    with pytest.raises(ParameterError) as info:
        parameter_set(name)
    assert info.value.name == 'parameter_set'
    assert info.value.value == name
    assert 'table1_mm' in str(info.value) and 'table1_literal_si' in str(info.value)


@pytest.mark.parametrize('field', FIELDS)
def test_named_sets_are_table1_under_the_two_readings(field):
    literal = getattr(TABLE1_LITERAL_SI, field)
    mm = getattr(TABLE1_MM, field)
    if field in CAR:
        assert literal == mm == CAR[field]
        return
    np.testing.assert_allclose(literal, TABLE1_PRINTED[field], rtol=1e-14)
    np.testing.assert_allclose(mm, TABLE1_PRINTED[field] * MM_TO_SI[field], rtol=1e-14)
    np.testing.assert_allclose(mm / literal, MM_TO_SI[field], rtol=1e-14)


def test_conversion_table_covers_every_field():
    assert set(MM_TO_SI) | set(CAR) == set(FIELDS)
    assert set(MM_TO_SI) == set(TABLE1_PRINTED)
