"""Physical parameters of the quarter car and the MRE absorber, in SI units.

One frozen dataclass, :class:`PlantParams`, describes a plant: the "true" plant the
simulator integrates and the controller's nominal model are two instances of it, so
parameter mismatch is studied by giving them different values.

Table 1 of the paper prints its Bouc–Wen parameters without units. The project reads
them in N, mm, s (``TABLE1_MM``, the default; see ``docs/units.md`` for the hysteresis
loop check that defends this reading) and keeps the literal SI reading as
``TABLE1_LITERAL_SI`` for comparison.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace
from typing import Any, Mapping

from .errors import ParameterError, require, require_finite

# The 17 keys `mre simulate` writes under "plant" and "controller" in run.json.
PLANT_KEYS = (
    'ms', 'mu', 'ks', 'cs', 'kt', 'k0a', 'k0b', 'c0a', 'c0b', 'alpha_a', 'alpha_b',
    'A_a', 'A_b', 'beta_a', 'beta_b', 'gamma_a', 'gamma_b',
)


@dataclass(frozen=True)
class PlantParams:
    """Quarter car (8a)-(8b) with a current-dependent Bouc–Wen MRE absorber (1)-(3).

    Every coefficient of (3a)-(3f) is affine in the coil current ``I`` [A]:
    ``k0 = k0a + k0b*I`` and so on.

    Attributes
    ----------
    ms, mu : float
        Sprung and unsprung mass [kg].
    ks : float
        Suspension spring stiffness [N/m].
    cs : float
        Suspension damping [N s/m].
    kt : float
        Tyre stiffness [N/m] (the paper's k_u).
    k0a, k0b : float
        MRE stiffness [N/m] and its slope [N/(m A)].
    c0a, c0b : float
        MRE viscous damping [N s/m] and its slope [N s/(m A)].
    alpha_a, alpha_b : float
        Linearity ratio [-] and its slope [1/A]; alpha must stay in (0, 1).
    A_a, A_b : float
        Bouc–Wen gain A [-] and its slope [1/A].
    beta_a, beta_b, gamma_a, gamma_b : float
        Bouc–Wen shape parameters [1/m] and their slopes [1/(m A)].
    i_max : float
        Largest coil current [A]; currents live in [0, i_max].
    """

    ms: float = 2.45
    mu: float = 1.0
    ks: float = 900.0
    cs: float = 8.0
    kt: float = 2500.0
    k0a: float = 22.0e3
    k0b: float = 12.0e3
    c0a: float = 50.0
    c0b: float = 10.0
    alpha_a: float = 0.65
    alpha_b: float = 0.05
    A_a: float = 2.0
    A_b: float = 0.2
    beta_a: float = 3.8e3
    beta_b: float = 330.0
    gamma_a: float = -1.0e3
    gamma_b: float = 300.0
    i_max: float = 4.0

    def __post_init__(self) -> None:
        for f in fields(self):
            require_finite(f.name, getattr(self, f.name))
        for name in ('ms', 'mu', 'kt', 'i_max'):
            require(getattr(self, name) > 0.0, name, getattr(self, name), '> 0')
        for name in ('ks', 'cs'):
            require(getattr(self, name) >= 0.0, name, getattr(self, name), '>= 0')
        # Every current-dependent coefficient must be admissible at both ends of
        # [0, i_max]; being affine, it then is everywhere in between.
        for current in (0.0, self.i_max):
            k0, c0, alpha, a, beta, gamma = self.coefficients(current)
            at = f' at I={current} A'
            require(k0 > 0.0, 'k0a/k0b', (self.k0a, self.k0b), 'k0(I) > 0' + at)
            require(c0 >= 0.0, 'c0a/c0b', (self.c0a, self.c0b), 'c0(I) >= 0' + at)
            require(0.0 < alpha < 1.0, 'alpha_a/alpha_b', (self.alpha_a, self.alpha_b),
                    '0 < alpha(I) < 1' + at)
            require(a > 0.0, 'A_a/A_b', (self.A_a, self.A_b), 'A(I) > 0' + at)
            require(beta + gamma >= 0.0, 'beta/gamma', (beta, gamma),
                    'beta(I) + gamma(I) >= 0 (bounded hysteresis)' + at)
            require(beta >= abs(gamma), 'beta/gamma', (beta, gamma),
                    'beta(I) >= |gamma(I)| (dissipative loop)' + at)

    def coefficients(self, current: float) -> tuple[float, float, float, float, float, float]:
        """``(k0, c0, alpha, A, beta, gamma)`` at coil current ``current`` [A], (3a)-(3f)."""
        return (self.k0a + self.k0b * current, self.c0a + self.c0b * current,
                self.alpha_a + self.alpha_b * current, self.A_a + self.A_b * current,
                self.beta_a + self.beta_b * current, self.gamma_a + self.gamma_b * current)

    @property
    def b_true(self) -> tuple[float, float, float]:
        """The parameters of (13): ``b1 = 1/ms`` [1/kg], ``b2`` [1/s²], ``b3`` [1/s]."""
        return (1.0 / self.ms, (self.ks + self.alpha_a * self.k0a) / self.ms,
                (self.cs + self.c0a) / self.ms)

    def z_bound(self, current: float) -> float:
        """Ultimate bound A/(beta+gamma) of the Bouc–Wen state z [m] at ``current`` [A]."""
        _, _, _, a, beta, gamma = self.coefficients(current)
        return a / (beta + gamma) if beta + gamma > 0.0 else float('inf')

    def as_dict(self) -> dict[str, float]:
        """All fields, SI, as a plain dict (the keys of :data:`PLANT_KEYS` plus ``i_max``)."""
        return asdict(self)

    def with_values(self, **values: Any) -> 'PlantParams':
        """Return a validated copy with some fields replaced."""
        unknown = set(values) - {f.name for f in fields(self)}
        if unknown:
            raise ParameterError(sorted(unknown)[0], values[sorted(unknown)[0]],
                                 f'one of {sorted(f.name for f in fields(self))}')
        return replace(self, **{k: float(v) for k, v in values.items()})


TABLE1_MM = PlantParams()
"""Section 5's car with Table 1 read in N, mm, s and converted to SI (the default)."""

TABLE1_LITERAL_SI = PlantParams(
    k0a=22.0, k0b=12.0, c0a=0.05, c0b=0.01, beta_a=3.8, beta_b=0.33,
    gamma_a=-1.0, gamma_b=0.3,
)
"""Section 5's car with Table 1 read literally as SI (22 N/m beside ks = 900 N/m)."""

PARAMETER_SETS: Mapping[str, PlantParams] = {
    'table1_mm': TABLE1_MM,
    'table1_literal_si': TABLE1_LITERAL_SI,
}


def parameter_set(name: str) -> PlantParams:
    """Return a named :class:`PlantParams` set (see :data:`PARAMETER_SETS`)."""
    try:
        return PARAMETER_SETS[name]
    except KeyError:
        raise ParameterError('parameter_set', name, f'one of {sorted(PARAMETER_SETS)}') from None
