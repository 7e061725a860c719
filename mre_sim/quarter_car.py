"""Quarter-car truth model (8a)-(8b) with the Bouc–Wen MRE absorber, integrated by RK4.

State ``(xs, vs, xu, vu, z)``: sprung and unsprung displacement from static
equilibrium [m] and velocity [m/s], and the absorber's hysteretic state z [m].

    ms xs'' = -cs (vs - vu) - ks (xs - xu) - F_MRE
    mu xu'' = +cs (vs - vu) + ks (xs - xu) - kt (xu - zr) + F_MRE

(8b) as printed reads ``c_s(x_u' - x_r')``; the damper connects the two masses, so the
project uses ``c_s(x_u' - x_s')`` (docs/derivation.md, slip 4).

The coil current is held constant over a step (zero-order hold). The road is given at
the RK4 nodes of the step, so any road profile is integrated exactly at its samples.
All functions accept Python floats or numpy arrays of runs.
"""
from __future__ import annotations

from typing import NamedTuple, Sequence

from mre_control.core.params import PlantParams


class PlantState(NamedTuple):
    """Quarter-car state: positions [m], velocities [m/s], Bouc–Wen state z [m]."""

    xs: float
    vs: float
    xu: float
    vu: float
    z: float


REST = PlantState(0.0, 0.0, 0.0, 0.0, 0.0)


def derivatives(state: Sequence, zr, current, p: PlantParams, f_active=None):
    """Time derivative of the state, (8a), (8b) and (2).

    Parameters
    ----------
    state : PlantState or tuple
        ``(xs, vs, xu, vu, z)`` [m, m/s, m, m/s, m].
    zr : float or ndarray
        Road displacement under the tyre [m].
    current : float or ndarray
        Coil current [A], held over the step.
    f_active : float or ndarray, optional
        If given, an ideal force actuator: this force [N] replaces F_a (5a) while the
        passive and hysteretic parts still follow the model at ``current``.
    """
    xs, vs, xu, vu, z = state
    x = xs - xu
    v = vs - vu
    k0 = p.k0a + p.k0b * current
    alpha = p.alpha_a + p.alpha_b * current
    beta = p.beta_a + p.beta_b * current
    gamma = p.gamma_a + p.gamma_b * current
    if f_active is None:
        force = alpha * k0 * x + (p.c0a + p.c0b * current) * v + (1.0 - alpha) * k0 * z
    else:
        force = (p.alpha_a * p.k0a * x + p.c0a * v + f_active
                 + (1.0 - alpha) * k0 * z)
    suspension = p.cs * v + p.ks * x + force
    dz = (p.A_a + p.A_b * current) * v - beta * abs(v) * z - gamma * v * abs(z)
    return (vs, -suspension / p.ms, vu, (suspension - p.kt * (xu - zr)) / p.mu, dz)


def sprung_acceleration(state: Sequence, zr, current, p: PlantParams, f_active=None):
    """Sprung-mass acceleration [m/s²] at a state, the ride-comfort signal."""
    return derivatives(state, zr, current, p, f_active)[1]


def rk4_step(state: Sequence, zr_nodes: Sequence, current, dt: float, p: PlantParams,
             f_active=None) -> PlantState:
    """Advance the state by ``dt`` [s] with classic RK4 in ``len(zr_nodes) // 2`` substeps.

    ``zr_nodes`` holds the road [m] at ``t + j h / 2`` for ``j = 0 .. 2n`` with
    ``h = dt / n``: the start, midpoint and end of every substep.
    """
    n = (len(zr_nodes) - 1) // 2
    h = dt / n
    xs, vs, xu, vu, z = state
    for j in range(n):
        r0, r1, r2 = zr_nodes[2 * j], zr_nodes[2 * j + 1], zr_nodes[2 * j + 2]
        k1 = derivatives((xs, vs, xu, vu, z), r0, current, p, f_active)
        k2 = derivatives((xs + 0.5 * h * k1[0], vs + 0.5 * h * k1[1], xu + 0.5 * h * k1[2],
                          vu + 0.5 * h * k1[3], z + 0.5 * h * k1[4]), r1, current, p, f_active)
        k3 = derivatives((xs + 0.5 * h * k2[0], vs + 0.5 * h * k2[1], xu + 0.5 * h * k2[2],
                          vu + 0.5 * h * k2[3], z + 0.5 * h * k2[4]), r1, current, p, f_active)
        k4 = derivatives((xs + h * k3[0], vs + h * k3[1], xu + h * k3[2],
                          vu + h * k3[3], z + h * k3[4]), r2, current, p, f_active)
        w = h / 6.0
        xs = xs + w * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0])
        vs = vs + w * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1])
        xu = xu + w * (k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2])
        vu = vu + w * (k1[3] + 2.0 * (k2[3] + k3[3]) + k4[3])
        z = z + w * (k1[4] + 2.0 * (k2[4] + k3[4]) + k4[4])
    return PlantState(xs, vs, xu, vu, z)


class QuarterCar:
    """Stateful wrapper around :func:`rk4_step` (what the plant node holds).

    Parameters
    ----------
    params : PlantParams
        The true plant.
    substeps : int
        RK4 substeps per call of :meth:`step`.
    state : PlantState
        Initial state, at rest by default.
    """

    def __init__(self, params: PlantParams, substeps: int = 1, state: PlantState = REST):
        if substeps < 1:
            raise ValueError(f'substeps={substeps!r} is invalid: must be >= 1')
        self.params = params
        self.substeps = int(substeps)
        self.state = PlantState(*state)

    def step(self, zr_nodes: Sequence, current: float, dt: float) -> PlantState:
        """Hold ``current`` [A] for ``dt`` [s] over the road nodes; return the new state."""
        self.state = rk4_step(self.state, zr_nodes, current, dt, self.params)
        return self.state

    def acceleration(self, zr: float, current: float) -> float:
        """Sprung acceleration [m/s²] now, with ``current`` [A] applied."""
        return sprung_acceleration(self.state, zr, current, self.params)
