"""Fit the current-dependent Bouc–Wen model to records: differential evolution, then a
local least-squares refinement.

Cost: the mean over records of NRMS^2, NRMS = rms(F_model - F) / rms(F) on each record's
samples after the warm-up (:func:`.model.pack`). Candidates that PlantParams would
refuse (alpha outside (0, 1), beta < |gamma|, ... at 0 or i_max) get a penalty above
every admissible cost, so the answer always loads as a PlantParams.

Identifiability (docs/identification.md): at one current, z -> c z with A -> c A and
(1 - alpha) k0 -> (1 - alpha) k0 / c at fixed alpha k0 leaves the force unchanged (for
n = 1, beta and gamma do not change: in general they scale by c^(1-n)). Across currents
the affine laws (3a)-(3f) break that symmetry only through the I^2 term alpha_b k0b of
alpha k0, so A is poorly determined. By default A_a is fixed to Table 1's 2 (a
normalisation, :data:`DEFAULT_FIXED`) and 11 parameters are fitted; what the data
determine are the combinations of :func:`identifiable`.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import math
import multiprocessing as mp
import time
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from mre_control.core.errors import ParameterError
from mre_control.core.params import TABLE1_MM, PlantParams

from . import model
from .model import NAMES, Packed

TABLE1_SI = {n: getattr(TABLE1_MM, n) for n in NAMES}
"""Table 1 read in N, mm, s, converted to SI (docs/units.md)."""

DEFAULT_BOUNDS: dict[str, tuple[float, float]] = {
    'k0a': (2.0e3, 1.0e5),       # 2 .. 100 N/mm           (Table 1: 22 N/mm)
    'k0b': (-5.0e3, 5.0e4),      # -5 .. 50 N/(mm A)       (12)
    'c0a': (0.0, 500.0),         # 0 .. 0.5 N s/mm         (0.05)
    'c0b': (-50.0, 100.0),       # -0.05 .. 0.1 N s/(mm A) (0.01)
    'alpha_a': (0.01, 0.99),     # (0.65)
    'alpha_b': (-0.2, 0.2),      # 1/A                     (0.05)
    'A_a': (0.2, 20.0),          # (2; fixed by default)
    'A_b': (-0.45, 2.0),         # 1/A                     (0.2)
    'beta_a': (0.0, 2.0e4),      # 0 .. 20 1/mm            (3.8)
    'beta_b': (-2.0e3, 5.0e3),   # -2 .. 5 1/(mm A)        (0.33)
    'gamma_a': (-1.0e4, 1.0e4),  # -10 .. 10 1/mm          (-1)
    'gamma_b': (-2.0e3, 5.0e3),  # -2 .. 5 1/(mm A)        (0.3)
}
"""Default search box, SI: Table 1 (N-mm-s reading) widened by a factor of about 5 in
each direction; overridable with ``--bound NAME=LO:HI``."""

DEFAULT_FIXED = {'A_a': TABLE1_SI['A_a']}
"""Parameters held fixed by default: A_a = 2 (Table 1), the normalisation of z."""

WARN_NRMS = 0.1
"""A record fitted worse than this NRMS makes the fit 'poor' (a warning, exit code 3)."""
_PENALTY = 1.0e10


@dataclass
class FitOptions:
    """Settings of one identification run (all recorded in fit.json)."""

    bounds: Mapping[str, tuple[float, float]] = field(
        default_factory=lambda: dict(DEFAULT_BOUNDS))
    fixed: Mapping[str, float] = field(default_factory=lambda: dict(DEFAULT_FIXED))
    seed: int = 0
    popsize: int = 15
    maxiter: int = 300
    tol: float = 1e-3
    workers: int = 1
    parallel: str = 'vectorized'
    refine: bool = True
    scheme: str = 'exact'
    warmup: float = 1.0
    i_max: float = 4.0
    warn_nrms: float = WARN_NRMS

    def __post_init__(self) -> None:
        for name, (lo, hi) in self.bounds.items():
            if name not in NAMES:
                raise ParameterError('bound', name, f'one of {NAMES}')
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ParameterError(f'bound {name}', (lo, hi), 'finite with lo < hi')
        for name in self.fixed:
            if name not in NAMES:
                raise ParameterError('fix', name, f'one of {NAMES}')
        if not self.free:
            raise ParameterError('fix', sorted(self.fixed), 'leaving a parameter to fit')
        missing = [n for n in self.free if n not in self.bounds]
        if missing:
            raise ParameterError('bound', missing, 'given for every free parameter')
        if self.parallel not in ('vectorized', 'scipy'):
            raise ParameterError('parallel', self.parallel, "'vectorized' or 'scipy'")
        if self.popsize < 2 or self.maxiter < 1 or self.workers < 1:
            raise ParameterError('popsize/maxiter/workers',
                                 (self.popsize, self.maxiter, self.workers),
                                 'popsize >= 2, maxiter >= 1, workers >= 1')

    @property
    def free(self) -> tuple[str, ...]:
        """The fitted parameters, in :data:`NAMES` order."""
        return tuple(n for n in NAMES if n not in self.fixed)


def full_theta(x: np.ndarray, opts: FitOptions) -> np.ndarray:
    """Rows of free parameters ``(S, n_free)`` -> full parameter rows ``(S, 12)``."""
    x = np.atleast_2d(x)
    out = np.empty((x.shape[0], len(NAMES)))
    j = 0
    for i, name in enumerate(NAMES):
        if name in opts.fixed:
            out[:, i] = opts.fixed[name]
        else:
            out[:, i] = x[:, j]
            j += 1
    return out


class Objective:
    """The penalised cost of free-parameter rows; picklable (the data travel with it)."""

    def __init__(self, packed: Packed, opts: FitOptions):
        self.packed = packed
        self.opts = opts
        self.evaluations = 0

    def many(self, x: np.ndarray) -> np.ndarray:
        """Cost of each row of ``x`` ``(S, n_free)``: ``(S,)``."""
        th = full_theta(x, self.opts)
        viol = model.violation(th, self.opts.i_max)
        out = _PENALTY * (1.0 + viol)
        ok = viol == 0.0
        if ok.any():
            c = model.cost(th[ok], self.packed, self.opts.scheme)
            out[ok] = np.where(np.isfinite(c), c, _PENALTY)
        self.evaluations += x.shape[0]
        return out

    def __call__(self, x: np.ndarray) -> float:
        """One row (scipy's ``workers`` path)."""
        return float(self.many(np.asarray(x)[None, :])[0])


_WORKER: dict[str, Any] = {}


def _worker_init(objective: Objective) -> None:
    _WORKER['objective'] = objective


def _worker_eval(x: np.ndarray) -> np.ndarray:
    return _WORKER['objective'].many(x)


class PopulationEvaluator:
    """``func(x)`` for ``differential_evolution(vectorized=True)``: x is ``(N, S)``.

    With ``workers > 1`` the S candidates are split into that many chunks, each
    evaluated vectorised in a forked process that holds the data since start-up.
    """

    def __init__(self, objective: Objective, workers: int = 1):
        self.objective = objective
        self.workers = workers
        self.pool = None
        if workers > 1:
            self.pool = mp.get_context('fork').Pool(workers, _worker_init, (objective,))

    def __call__(self, x: np.ndarray) -> np.ndarray:
        rows = np.asarray(x).T
        if self.pool is None or rows.shape[0] < 2 * self.workers:
            return self.objective.many(rows)
        parts = self.pool.map(_worker_eval, np.array_split(rows, self.workers))
        self.objective.evaluations += rows.shape[0]
        return np.concatenate(parts)

    def close(self) -> None:
        if self.pool is not None:
            self.pool.close()
            self.pool.join()
            self.pool = None


def identifiable(theta: np.ndarray | Mapping[str, float], currents: Sequence[float],
                 ) -> dict[str, list[float]]:
    """What the force determines at each current [A], invariant under the scaling
    z -> c z (module doc): ``alpha k0`` [N/m], ``c0`` [N s/m], ``(1-alpha) k0 A`` [N/m]
    (the hysteretic stiffness at z = 0), ``beta`` and ``gamma`` [1/m], and the
    hysteretic force bound ``(1-alpha) k0 A / (beta + gamma)`` [N]."""
    if isinstance(theta, Mapping):
        theta = np.array([theta[n] for n in NAMES])
    th = np.atleast_2d(np.asarray(theta, float))
    cur = np.asarray(currents, float)
    k0, c0, alpha, a, beta, gamma = (c[0] for c in model.coefficients(th, cur))
    with np.errstate(divide='ignore', invalid='ignore'):
        out = {'current': cur, 'alpha_k0': alpha * k0, 'c0': c0,
               'hysteretic_k0A': (1.0 - alpha) * k0 * a, 'beta': beta, 'gamma': gamma,
               'hysteretic_force_bound': (1.0 - alpha) * k0 * a / (beta + gamma)}
    return {k: [float(x) for x in v] for k, v in out.items()}


@dataclass
class FitResult:
    """Outcome of :func:`fit`."""

    params: dict[str, float]
    nrms: dict[str, float]
    cost: float
    cost_de: float
    cost_refined: float | None
    refined: bool
    generations: int
    evaluations: int
    de_message: str
    wall: dict[str, float]
    at_bounds: list[str]
    warnings: list[str]
    options: FitOptions
    history: list[tuple[int, float, float]]

    @property
    def poor(self) -> bool:
        """True if some record is fitted worse than ``warn_nrms`` or a parameter is
        pinned at its bound."""
        return bool(self.at_bounds) or any(v > self.options.warn_nrms
                                           for v in self.nrms.values())

    def plant(self, base: PlantParams = TABLE1_MM) -> PlantParams:
        """The identified model as PlantParams (car fields and i_max from ``base``)."""
        return base.with_values(**self.params, i_max=self.options.i_max)


def _refine(objective: Objective, x0: np.ndarray, opts: FitOptions):
    """least_squares (trf, box bounds) from x0 with a vectorised forward-difference
    Jacobian; returns (x, cost) or None if it did not produce an admissible improvement."""
    from scipy.optimize import least_squares
    packed = objective.packed
    lo = np.array([opts.bounds[n][0] for n in opts.free])
    hi = np.array([opts.bounds[n][1] for n in opts.free])
    width = hi - lo
    memo: dict[bytes, np.ndarray] = {}

    def res_rows(x: np.ndarray) -> np.ndarray:
        th = full_theta(x, opts)
        r = model.residuals(th, packed, opts.scheme)
        return np.where(np.isfinite(r), r, 1e3)

    def fun(x):
        key = x.tobytes()
        if key not in memo:
            memo.clear()
            memo[key] = res_rows(x)[0]
        return memo[key]

    def jac(x):
        h = 1e-6 * width
        xs = np.vstack([x, x + np.diag(h)])
        xs[1:] = np.minimum(xs[1:], hi)   # stay in the box: step backwards at the top
        step = xs[1:].diagonal() - x
        step = np.where(step == 0.0, -h, step)
        xs[1:] = x + np.diag(step)
        r = res_rows(xs)
        return ((r[1:] - r[0]) / step[:, None]).T

    x0 = np.clip(x0, lo, hi)
    try:
        sol = least_squares(fun, x0, jac=jac, bounds=(lo, hi), x_scale=width, method='trf',
                            max_nfev=200, xtol=1e-10, ftol=1e-10)
    except (ValueError, np.linalg.LinAlgError):
        return None
    c = float(objective.many(sol.x[None, :])[0])
    return sol.x, c


def fit(records_or_packed, opts: FitOptions | None = None,
        progress: Callable[[int, float, float, float], None] | None = None) -> FitResult:
    """Identify the 12 (default: 11 free, A_a fixed) parameters.

    Parameters
    ----------
    records_or_packed : sequence of Record, or Packed
    opts : FitOptions
    progress : callable, optional
        ``progress(generation, best_cost, convergence, elapsed_s)`` after each DE
        generation.
    """
    from scipy.optimize import differential_evolution
    opts = opts or FitOptions()
    if isinstance(records_or_packed, Packed):
        packed, names = records_or_packed, [f'record_{i}' for i in
                                            range(records_or_packed.records)]
    else:
        packed = model.pack(records_or_packed, opts.warmup)
        names = [r.name for r in records_or_packed]
    objective = Objective(packed, opts)
    bounds = [opts.bounds[n] for n in opts.free]
    history: list[tuple[int, float, float]] = []
    start = time.perf_counter()

    def callback(intermediate_result):
        gen = len(history) + 1
        best = float(intermediate_result.fun)
        conv = float(getattr(intermediate_result, 'convergence', float('nan')))
        history.append((gen, best, conv))
        if progress is not None:
            progress(gen, best, conv, time.perf_counter() - start)

    common = dict(strategy='best1bin', maxiter=opts.maxiter, popsize=opts.popsize,
                  tol=opts.tol, rng=opts.seed, callback=callback, polish=False,
                  init='latinhypercube', updating='deferred')
    evaluator = None
    try:
        if opts.parallel == 'vectorized':
            evaluator = PopulationEvaluator(objective, opts.workers)
            res = differential_evolution(evaluator, bounds, vectorized=True, **common)
        else:
            res = differential_evolution(objective, bounds, workers=opts.workers, **common)
    finally:
        if evaluator is not None:
            evaluator.close()
    t_de = time.perf_counter() - start
    x, cost_de = np.asarray(res.x), float(res.fun)
    if opts.parallel == 'scipy':   # evaluations ran in worker copies of the objective
        objective.evaluations = int(res.nfev)
    cost_ref = None
    refined = False
    t0 = time.perf_counter()
    if opts.refine:
        out = _refine(objective, x, opts)
        if out is not None:
            cost_ref = out[1]
            if out[1] < cost_de:
                x, refined = out[0], True
    t_ref = time.perf_counter() - t0
    theta = full_theta(x, opts)[0]
    per_record = model.nrms(theta, packed, opts.scheme)[0]
    params = {n: float(v) for n, v in zip(NAMES, theta)}
    at_bounds = []
    for n, v in zip(opts.free, x):
        lo, hi = opts.bounds[n]
        tol = 1e-3 * (hi - lo)
        # a bound at 0 (c0a, beta_a) is a physical limit, not a search limit
        if (v - lo < tol and lo != 0.0) or hi - v < tol:
            at_bounds.append(n)
    warnings = []
    for name, e in zip(names, per_record):
        if not e <= opts.warn_nrms:
            warnings.append(f'poor fit: record {name!r} has NRMS {e:.3f} > {opts.warn_nrms:g}')
    for n in at_bounds:
        lo, hi = opts.bounds[n]
        warnings.append(f'parameter {n} = {params[n]:.6g} is pinned at its bound [{lo:g}, '
                        f'{hi:g}]: widen it with --bound {n}=LO:HI, or check the units')
    return FitResult(
        params=params, nrms={n: float(e) for n, e in zip(names, per_record)},
        cost=float(objective.many(x[None, :])[0]), cost_de=cost_de,
        cost_refined=cost_ref, refined=refined, generations=int(res.nit),
        evaluations=int(objective.evaluations), de_message=str(res.message),
        wall={'de_s': t_de, 'refine_s': t_ref, 'fit_s': t_de + t_ref},
        at_bounds=at_bounds, warnings=warnings, options=opts, history=history)
