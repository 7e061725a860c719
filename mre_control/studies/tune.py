"""``mre tune``: controller gains searched with Optuna's TPE sampler (seeded).

A trial's objective is a metric averaged over the spec's TRAINING roads; its constraints
are the largest value of a metric over those roads against a limit, plus "no failed
run". Constraints go to Optuna as constraint values (``Trial.set_constraint``, which
``TPESampler`` reads; a value > 0 makes the trial infeasible: TPE steers away from it and
it never becomes the best), not as a penalty on the objective. Trials are evaluated in
parallel with ask-and-tell in batches of as many trials as there are workers, each
trial one Dask task holding all its training runs. The
best feasible gains are written as a ROS 2 params file and evaluated on the HELD-OUT
roads. The result depends on the seed and on the batch (the number of workers), which
``tune.json`` records.
"""
from __future__ import annotations

import contextlib
from dataclasses import dataclass, fields, replace
import itertools
import math
from pathlib import Path
from typing import Any, Mapping, Sequence

from mre_control.studies import engine as E
from mre_control.studies.metrics import UNITS
from mre_control.studies.runner import Task, completed
from mre_control.studies.spec import (
    RunConfig,
    SpecError,
    _int,
    _mapping,
    base_items,
    load_yaml,
    run_config,
    validate_run,
)

TUNE_KEYS = ('strategy', 'base', 'params', 'objective', 'reference', 'constraints', 'trials',
             'seed',
             'training', 'heldout', 'engine')
PARAM_KEYS = ('low', 'high', 'log', 'int')
ROAD_ENTRY_KEYS = ('scenario', 'duration')


@dataclass(frozen=True)
class Gain:
    """A tuned gain: its search range (SI), log scale, integer."""

    name: str
    low: float
    high: float
    log: bool
    integer: bool


@dataclass(frozen=True)
class TuneSpec:
    """A parsed, validated tuning spec (docs/studies.md)."""

    strategy: str
    base: dict[str, Any]
    rate_hz: float
    gains: tuple[Gain, ...]
    objective: str
    constraints: tuple[tuple[str, float], ...]
    trials: int
    seed: int
    training: tuple[RunConfig, ...]
    heldout: tuple[RunConfig, ...]
    engine: str | None
    reference: str | None = None

    def reference_spec(self) -> 'TuneSpec':
        """The same roads and base with the reference strategy (no gains)."""
        return replace(self, strategy=self.reference, gains=())

    def runs(self, roads: Sequence[RunConfig], gains: Mapping[str, Any]) -> list[RunConfig]:
        """The road set's runs with these gains."""
        return [run_config({**self._road_items(rc), **gains}, self.rate_hz) for rc in roads]

    def _road_items(self, rc: RunConfig) -> dict[str, Any]:
        items = {k: v for k, v in self.base.items()}
        items.update({'scenario': rc.scenario, 'strategy': self.strategy,
                      'duration': rc.duration})
        items.update({f'road.{k}': v for k, v in rc.road})
        return items

    def resolved(self) -> dict[str, Any]:
        """JSON-ready description."""
        def road(rc: RunConfig) -> dict[str, Any]:
            return {'scenario': rc.scenario, 'duration': rc.duration,
                    **{f'road.{k}': v for k, v in rc.road}}
        return {'strategy': self.strategy, 'base': self.base, 'rate': self.rate_hz,
                'params': {g.name: {'low': g.low, 'high': g.high, 'log': g.log,
                                    'int': g.integer} for g in self.gains},
                'objective': self.objective, 'reference': self.reference,
                'constraints': dict(self.constraints),
                'trials': self.trials, 'seed': self.seed,
                'training': [road(r) for r in self.training],
                'heldout': [road(r) for r in self.heldout]}


def _roads(entries: Any, where: str, base: Mapping[str, Any], rate: float) -> list[RunConfig]:
    if not isinstance(entries, list) or not entries:
        raise SpecError(where, 'must be a non-empty list of roads ({scenario: ..., road.*: '
                               '[...]})')
    out: list[RunConfig] = []
    for i, entry in enumerate(entries):
        w = f'{where}[{i}]'
        entry = _mapping(entry, w)
        for key in entry:
            if key not in ROAD_ENTRY_KEYS and not str(key).startswith('road.'):
                raise SpecError(f'{w}.{key}', 'unknown key (scenario, duration or road.*)')
        lists = {k: (v if isinstance(v, list) else [v]) for k, v in entry.items()}
        for k, v in lists.items():
            if not v:
                raise SpecError(f'{w}.{k}', 'empty list')
        for combo in itertools.product(*lists.values()):
            items = {**base, **dict(zip(lists, combo))}
            try:
                rc = run_config(items, rate)
            except SpecError as exc:
                raise SpecError(f'{w}.{exc.key}', exc.reason) from None
            validate_run(rc, w)
            out.append(rc)
    return out


def parse_tune(doc: Mapping[str, Any]) -> TuneSpec:
    """Parse and validate a tuning spec mapping."""
    _mapping(doc, '', TUNE_KEYS)
    strategy = doc.get('strategy')
    if strategy not in E.STRATEGIES:
        raise SpecError('strategy', f'{strategy!r} is not one of {list(E.STRATEGIES)}')
    base_doc = _mapping(doc.get('base'), 'base', ('duration', 'rate', 'set'))
    base = base_items(base_doc, 'base')
    base['strategy'] = strategy
    rate = float(base_doc.get('rate', 1000.0))
    tunable = {f.name for f in fields(E.ControllerParams)} - {
        'strategy', 'aux_mode', 'update_signs'}
    gains = []
    params = _mapping(doc.get('params'), 'params')
    if not params:
        raise SpecError('params', 'name at least one gain to tune')
    for name, rng in params.items():
        w = f'params.{name}'
        if name not in tunable:
            raise SpecError(w, f'not a controller gain (one of {sorted(tunable)})')
        rng = _mapping(rng, w, PARAM_KEYS)
        try:
            low, high = float(rng['low']), float(rng['high'])
        except (KeyError, TypeError, ValueError):
            raise SpecError(w, 'needs numbers low and high') from None
        log, integer = bool(rng.get('log', False)), bool(rng.get('int', False))
        if not (math.isfinite(low) and math.isfinite(high) and low < high):
            raise SpecError(w, f'needs finite low < high (got {low:g}, {high:g})')
        if log and low <= 0:
            raise SpecError(w, f'log scale needs low > 0 (got {low:g})')
        for end in (low, high):
            try:
                validate_run(run_config({**base, name: int(end) if integer else end}, rate), w)
            except SpecError as exc:
                raise SpecError(w, f'{name}={end:g} is invalid: {exc.reason}') from None
        gains.append(Gain(str(name), low, high, log, integer))
    objective = doc.get('objective', 'rms_acc_s')
    if objective not in UNITS:
        raise SpecError('objective', f'{objective!r} is not a metric of {sorted(UNITS)}')
    reference = doc.get('reference')
    if reference is not None and reference not in E.STRATEGIES:
        raise SpecError('reference', f'{reference!r} is not a strategy of {E.STRATEGIES}')
    constraints = []
    for name, limit in _mapping(doc.get('constraints'), 'constraints').items():
        if name not in UNITS:
            raise SpecError(f'constraints.{name}', f'not a metric of {sorted(UNITS)}')
        if isinstance(limit, bool) or not isinstance(limit, (int, float)) \
                or not math.isfinite(limit):
            raise SpecError(f'constraints.{name}', f'{limit!r} is not a finite number (the '
                                                   'largest value allowed, SI)')
        constraints.append((str(name), float(limit)))
    trials = _int(doc.get('trials', 40), 'trials', 1)
    seed = _int(doc.get('seed', 0), 'seed')
    engine = doc.get('engine')
    if engine is not None and engine not in E.ENGINES:
        raise SpecError('engine', f'{engine!r} is not one of {E.ENGINES}')
    return TuneSpec(strategy, {k: v for k, v in base.items() if k != 'strategy'}, rate,
                    tuple(gains), objective, tuple(constraints), trials, seed,
                    tuple(_roads(doc.get('training'), 'training', base, rate)),
                    tuple(_roads(doc.get('heldout'), 'heldout', base, rate)), engine,
                    reference)


def load_tune(path: str | Path) -> TuneSpec:
    """Read, parse and validate a tuning spec file."""
    return parse_tune(load_yaml(path))


def road_label(rc: RunConfig) -> str:
    """Short name of a road of a road set."""
    opts = ', '.join(f'{k}={v:g}' if isinstance(v, float) else f'{k}={v}' for k, v in rc.road)
    return f'{rc.scenario}({opts})' if opts else rc.scenario


def task_of(spec: TuneSpec, roads: Sequence[RunConfig], gains: Mapping[str, Any],
            engine: str) -> Task:
    """One task: every road of the set with these gains."""
    return Task(tuple(enumerate(spec.runs(roads, gains))), engine)


def evaluate(tasks: Sequence[Task], client: Any | None) -> list[list[dict[str, Any]]]:
    """Rows of each task, in task order (on Dask: all at once; Ctrl-C cancels them)."""
    done, interrupted = finished(tasks, client)
    if interrupted:
        raise KeyboardInterrupt
    return [done[i] for i in range(len(tasks))]


def finished(tasks: Sequence[Task], client: Any | None
             ) -> tuple[dict[int, list[dict[str, Any]]], bool]:
    """Rows of each task that finished, by position in ``tasks``, and whether Ctrl-C
    stopped the others (they are cancelled)."""
    done: dict[int, list[dict[str, Any]]] = {}
    try:
        with contextlib.closing(completed(tasks, client)) as results:
            for i, rows in results:
                done[i] = rows
    except KeyboardInterrupt:
        return done, True
    return done, False


def score(spec: TuneSpec, rows: Sequence[Mapping[str, Any]],
          reference: Sequence[float] | None = None) -> dict[str, Any]:
    """Objective (mean of the metric over the roads, each divided by the reference
    strategy's value on the same road when ``reference`` is given), constraint values
    (<= 0 holds: max over the roads minus the limit; failed runs count as a violation),
    feasible."""
    rows = sorted(rows, key=lambda r: r['index'])
    scale = reference if reference is not None else [1.0] * len(rows)
    values = [r[spec.objective] / ref for r, ref in zip(rows, scale)
              if math.isfinite(r[spec.objective] / ref)]
    objective = sum(values) / len(values) if values else math.nan
    failed = sum(r['status'] != 'ok' for r in rows)
    cons = {'failed_runs': float(failed)}
    for name, limit in spec.constraints:
        worst = max((r[name] for r in rows), key=lambda v: math.inf if math.isnan(v) else v)
        cons[name] = (worst - limit) if math.isfinite(worst) else 1e300
    return {'objective': objective, 'constraints': cons,
            'feasible': all(v <= 0 for v in cons.values()) and math.isfinite(objective),
            'means': {k: finite_mean([r[k] for r in rows]) for k in UNITS}}


def objective_text(spec: TuneSpec) -> str:
    """What the objective is, with its unit."""
    if spec.reference is None:
        return f'{spec.objective} [{UNITS[spec.objective]}]'
    return f'{spec.objective} / {spec.reference} on the same road [-]'


def finite_mean(values: Sequence[float]) -> float:
    """Mean of the finite values (NaN if there is none)."""
    finite = [v for v in values if math.isfinite(v)]
    return sum(finite) / len(finite) if finite else math.nan


def _suggest_space(spec: TuneSpec) -> dict[str, Any]:
    from optuna.distributions import FloatDistribution, IntDistribution
    return {g.name: (IntDistribution(int(g.low), int(g.high), log=g.log) if g.integer
                     else FloatDistribution(g.low, g.high, log=g.log)) for g in spec.gains}


def make_study(seed: int):
    """The Optuna study: minimise, TPE seeded (it reads the trials' constraints)."""
    import optuna
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    return optuna.create_study(direction='minimize',
                               sampler=optuna.samplers.TPESampler(seed=seed))


def reference_values(spec: TuneSpec, roads: Sequence[RunConfig], client: Any | None,
                     engine: str) -> list[float] | None:
    """The objective metric of the reference strategy on each road (None without one).

    Dividing each road's metric by it weighs every road alike: a plain mean is dominated
    by the roughest roads, where the feasible force set binds every law."""
    if spec.reference is None:
        return None
    ref = spec.reference_spec()
    rows = sorted(evaluate([task_of(ref, roads, {}, engine)], client)[0],
                  key=lambda r: r['index'])
    return [r[spec.objective] for r in rows]


def optimise(spec: TuneSpec, client: Any | None, parallel: int, engine: str,
             progress: Any = None) -> tuple[Any, list[dict[str, Any]], bool]:
    """Ask-and-tell in batches of ``parallel`` trials; returns the study, one record
    per finished trial (params, objective, constraints, feasible, mean metrics) and
    whether Ctrl-C stopped it (the trials finished by then are kept, those of the batch
    under way included)."""
    study = make_study(spec.seed)
    space = _suggest_space(spec)
    records: list[dict[str, Any]] = []
    try:
        reference = reference_values(spec, spec.training, client, engine)
        while len(records) < spec.trials:
            batch = [study.ask(space)
                     for _ in range(min(parallel, spec.trials - len(records)))]
            done, interrupted = finished(
                [task_of(spec, spec.training, t.params, engine) for t in batch], client)
            # told in trial order: what TPE sees does not depend on which finished first
            records += [_tell(study, spec, batch[i], done[i], reference) for i in sorted(done)]
            if progress is not None:
                progress(len(records), spec.trials)
            if interrupted:
                return study, records, True
    except KeyboardInterrupt:                 # in the sampler, between batches
        return study, records, True
    return study, records, False


def _tell(study: Any, spec: TuneSpec, trial: Any, rows: Sequence[Mapping[str, Any]],
          reference: Sequence[float] | None) -> dict[str, Any]:
    """Score a trial's rows, tell the study (constraints first) and return its record."""
    import optuna
    s = score(spec, rows, reference)
    for key, value in s['constraints'].items():
        trial.set_constraint(key, value)
    if math.isfinite(s['objective']):
        study.tell(trial, s['objective'])
    else:
        study.tell(trial, state=optuna.trial.TrialState.FAIL)
    return {'trial': trial.number, **trial.params, **s}


def best_record(records: Sequence[Mapping[str, Any]]) -> Mapping[str, Any] | None:
    """The feasible trial of the smallest objective (the first of equals)."""
    feasible = [r for r in records if r['feasible']]
    return min(feasible, key=lambda r: r['objective']) if feasible else None


def params_yaml(spec: TuneSpec, gains: Mapping[str, Any], header: Sequence[str]) -> str:
    """A ROS 2 params file: the strategy, the spec's base controller settings (e.g.
    ``adaptation``: the gains were tuned with them) and each gain in the section of every
    node that declares it (lam: the controller and the observer; i_max: the controller and
    the driver). A node's own section beats ``/**`` in any file order, so the file wins
    when layered after the package file, which sets the gains in the controller's
    section."""
    import yaml

    from mre_control.nodes.specs import node_sections
    controller = {f.name for f in fields(E.ControllerParams)}
    base = {k: v for k, v in spec.base.items() if k in controller and k not in gains}
    doc = {node: {'ros__parameters': values} for node, values in
           node_sections({'strategy': spec.strategy, **base, **gains}).items()}
    text = yaml.safe_dump(doc, sort_keys=False, default_flow_style=False)
    return ''.join(f'# {line}\n' for line in header) + text
