"""Force–displacement records for identification: CSV and bag input, units, validation.

CSV: a header row names the columns ``time``, ``displacement``, ``force``, ``current``
(aliases: ``t``; ``x``, ``deflection``; ``f``; ``i``), optionally ``velocity`` (``v``) and
``record``. A unit may follow the name in brackets or parentheses, ``displacement[mm]``,
``force (kN)``, or be given with ``--displacement-unit mm`` etc.; the default is SI.
Rows with the same ``record`` value form one record (in order of first appearance);
without that column the file is one record.

Bag: a rosbag2 directory (or ``.mcap``) of the suite: deflection = position[sprung] -
position[unsprung] of ``/mre/state``, its rate from the velocities, the current from
effort[mre_coil]; the force from a topic named with ``--force-topic``
(``geometry_msgs/WrenchStamped`` force.z or ``std_msgs/Float64`` data), interpolated
onto the state stamps.
"""
from __future__ import annotations

import csv
from dataclasses import dataclass
import math
from pathlib import Path
import re
from typing import Iterable, Mapping, Sequence

import numpy as np


class DataError(ValueError):
    """Input data that cannot be identified from (the message says which and why)."""


UNIT_SCALE: dict[str, dict[str, float]] = {
    'time': {'s': 1.0, 'ms': 1e-3, 'us': 1e-6, 'µs': 1e-6, 'min': 60.0},
    'displacement': {'m': 1.0, 'cm': 1e-2, 'mm': 1e-3, 'um': 1e-6, 'µm': 1e-6,
                     'in': 0.0254},
    'velocity': {'m/s': 1.0, 'mm/s': 1e-3, 'cm/s': 1e-2},
    'force': {'n': 1.0, 'kn': 1e3, 'mn': 1e-3, 'lbf': 4.4482216152605},
    'current': {'a': 1.0, 'ma': 1e-3},
}
"""Accepted units per quantity and their factor to SI (case-insensitive, except that
``mN`` and ``MN`` are not told apart: ``mn`` means milli-newton)."""

ALIASES = {
    'time': 'time', 't': 'time',
    'displacement': 'displacement', 'x': 'displacement', 'deflection': 'displacement',
    'disp': 'displacement',
    'force': 'force', 'f': 'force',
    'current': 'current', 'i': 'current',
    'velocity': 'velocity', 'v': 'velocity',
    'record': 'record',
}
REQUIRED = ('time', 'displacement', 'force', 'current')

MIN_SAMPLES = 20
"""Fewest samples a record may have."""
PLAUSIBLE_AMPLITUDE = (1e-6, 0.05)
"""Deflection amplitudes [m] outside this range get a units warning (an MRE shear sample
moves micrometres to centimetres)."""


@dataclass
class Record:
    """One force–displacement record, SI.

    Attributes
    ----------
    name : str
        ``file`` or ``file:record``.
    t : ndarray
        Time [s], strictly increasing.
    x : ndarray
        Absorber deflection [m].
    force : ndarray
        Measured absorber force [N].
    current : ndarray
        Coil current [A].
    v : ndarray or None
        Measured deflection rate [m/s]; None: differentiated from x.
    """

    name: str
    t: np.ndarray
    x: np.ndarray
    force: np.ndarray
    current: np.ndarray
    v: np.ndarray | None = None

    @property
    def velocity(self) -> np.ndarray:
        """Deflection rate [m/s]: measured, or ``np.gradient(x, t)`` (second order)."""
        if self.v is not None:
            return self.v
        return np.gradient(self.x, self.t, edge_order=2)

    @property
    def amplitude(self) -> float:
        """Half the peak-to-peak deflection [m]."""
        return float(np.ptp(self.x) / 2.0)

    @property
    def frequency(self) -> float:
        """Dominant frequency of the deflection [Hz] (FFT peak, zero-padded x8,
        interpolated)."""
        n = len(self.t)
        dt = float(np.mean(np.diff(self.t)))
        x = self.x - np.mean(self.x)
        spec = np.abs(np.fft.rfft(x * np.hanning(n), 8 * n))
        k = 1 + int(np.argmax(spec[1:]))
        shift = 0.0
        if 1 < k < spec.size - 1:   # parabolic interpolation of the log peak
            lm, l0, lp = np.log(spec[k - 1:k + 2] + 1e-300)
            den = lm - 2.0 * l0 + lp
            shift = 0.5 * (lm - lp) / den if den < 0.0 else 0.0
        return float((k + shift) / (8 * n * dt))

    @property
    def mean_current(self) -> float:
        """Mean coil current [A]."""
        return float(np.mean(self.current))

    def condition(self) -> str:
        """``0.8 mm, 15 Hz, 2 A``: the test condition, for labels."""
        return (f'{self.amplitude * 1e3:.2g} mm, {self.frequency:.3g} Hz, '
                f'{self.mean_current:.2g} A')

    def decimated(self, max_samples: int) -> 'Record':
        """Every k-th sample so at most ``max_samples`` remain (the same record if it fits)."""
        n = len(self.t)
        if max_samples <= 0 or n <= max_samples:
            return self
        step = int(math.ceil(n / max_samples))
        sl = slice(None, None, step)
        return Record(self.name, self.t[sl], self.x[sl], self.force[sl], self.current[sl],
                      None if self.v is None else self.v[sl])


def parse_header(name: str) -> tuple[str | None, str | None]:
    """``'displacement[mm]'`` -> ``('displacement', 'mm')``; unknown names -> (None, unit)."""
    m = re.fullmatch(r'\s*([^\[\(]+?)\s*(?:[\[\(]\s*([^\]\)]*?)\s*[\]\)])?\s*', name)
    if not m:
        return None, None
    base = ALIASES.get(m.group(1).strip().lower())
    return base, (m.group(2) or None)


def unit_factor(quantity: str, unit: str | None) -> float:
    """Factor from ``unit`` to SI for ``quantity``; None -> SI."""
    if unit is None or unit == '':
        return 1.0
    table = UNIT_SCALE[quantity]
    key = unit.strip()
    for cand in (key, key.lower()):
        if cand in table:
            return table[cand]
    raise DataError(f'unknown unit {unit!r} for {quantity}: use one of {sorted(table)}')


def read_csv(path: str | Path, units: Mapping[str, str | None] | None = None,
             ) -> list[Record]:
    """Read a CSV file of one or several records (module doc for the format).

    ``units`` maps a quantity (``time``, ``displacement``, ``force``, ``current``,
    ``velocity``) to a unit for columns whose header does not state one; a header that
    states a different unit than ``units`` is an error.
    """
    path = Path(path)
    units = dict(units or {})
    with open(path, newline='') as fh:
        rows = list(csv.reader(row for row in fh if row.strip() and not row.startswith('#')))
    if not rows:
        raise DataError(f'{path}: empty file')
    header, body = rows[0], rows[1:]
    columns: dict[str, int] = {}
    factors: dict[str, float] = {}
    for j, raw in enumerate(header):
        base, unit = parse_header(raw)
        if base is None:
            continue
        if base in columns:
            raise DataError(f'{path}: two columns for {base!r}')
        columns[base] = j
        if base == 'record':
            continue
        flag = units.get(base)
        if unit is not None and flag is not None and \
                unit_factor(base, unit) != unit_factor(base, flag):
            raise DataError(f'{path}: column {raw!r} says {unit} but --{base}-unit says '
                            f'{flag}')
        factors[base] = unit_factor(base, unit if unit is not None else flag)
    missing = [c for c in REQUIRED if c not in columns]
    if missing:
        raise DataError(f'{path}: no column for {", ".join(missing)} (header: {header}); '
                        'expected time, displacement, force, current')
    if not body:
        raise DataError(f'{path}: no data rows')
    groups: dict[str, list[list[str]]] = {}
    rec_col = columns.get('record')
    for lineno, row in enumerate(body, start=2):
        if len(row) < len(header):
            raise DataError(f'{path}:{lineno}: {len(row)} fields, header has {len(header)}')
        key = row[rec_col].strip() if rec_col is not None else ''
        groups.setdefault(key, []).append(row)
    records = []
    for key, grp in groups.items():
        cols = {}
        for base, j in columns.items():
            if base == 'record':
                continue
            try:
                cols[base] = np.array([float(r[j]) for r in grp]) * factors[base]
            except ValueError as exc:
                raise DataError(f'{path}: record {key or path.stem!r}: column {base}: '
                                f'{exc}') from None
        name = path.stem if rec_col is None else f'{path.stem}:{key}'
        records.append(Record(name, cols['time'], cols['displacement'], cols['force'],
                              cols['current'], cols.get('velocity')))
    return records


def write_csv(path: str | Path, records: Sequence[Record], displacement_unit: str = 'mm',
              ) -> Path:
    """Write records as one CSV, units in the header; a ``record`` column if there are
    several."""
    path = Path(path)
    scale = unit_factor('displacement', displacement_unit)
    several = len(records) > 1
    with open(path, 'w', newline='') as fh:
        w = csv.writer(fh)
        w.writerow((['record'] if several else []) + [
            'time[s]', f'displacement[{displacement_unit}]', 'force[N]', 'current[A]'])
        for rec in records:
            for row in zip(rec.t, rec.x / scale, rec.force, rec.current):
                w.writerow(([rec.name] if several else []) + [repr(float(v)) for v in row])
    return path


def read_bag_records(path: str | Path, force_topic: str | None,
                     name: str | None = None) -> list[Record]:
    """One record from a bag of the suite (module doc)."""
    try:
        from mre_control.bag import suite
        from mre_control.bag.reader import read_bag
    except ImportError as exc:   # pragma: no cover - the bag package is part of the tree
        raise NotImplementedError(f'bag input needs mre_control.bag ({exc}); export the '
                                  'bag to CSV instead') from None
    path = Path(path)
    if not force_topic:
        raise DataError(f'{path}: a bag has no absorber-force topic of its own: name the '
                        'topic of your load cell with --force-topic (WrenchStamped force.z '
                        'or Float64 data)')
    data = read_bag(path, topics=[suite.STATE, force_topic])
    state = data.get(suite.STATE)
    if state is None or not len(state):
        raise DataError(f'{path}: no {suite.STATE} messages')
    ftd = data.get(force_topic)
    if ftd is None or not len(ftd):
        available = sorted(read_bag(path, decode=False))
        raise DataError(f'{path}: no messages on --force-topic {force_topic}; topics: '
                        f'{available}')
    t_ns, xs, vs, cur = [], [], [], []
    for stamp, msg in zip(state.stamps_ns, state.messages):
        names = list(msg.name)
        pos, vel, eff = list(msg.position), list(msg.velocity), list(msg.effort)
        i_s = names.index('sprung') if 'sprung' in names else 0
        i_u = names.index('unsprung') if 'unsprung' in names else 1
        i_c = names.index('mre_coil') if 'mre_coil' in names else len(names) - 1
        t_ns.append(int(stamp))
        xs.append(pos[i_s] - pos[i_u])
        vs.append(vel[i_s] - vel[i_u] if len(vel) > max(i_s, i_u) else math.nan)
        cur.append(eff[i_c] if len(eff) > i_c else math.nan)
    order = np.argsort(t_ns, kind='stable')
    t_ns_a = np.asarray(t_ns, np.int64)[order]
    keep = np.concatenate([[True], np.diff(t_ns_a) > 0])
    t_ns_a = t_ns_a[keep]
    x = np.asarray(xs)[order][keep]
    v = np.asarray(vs)[order][keep]
    current = np.asarray(cur)[order][keep]
    values = []
    for msg in ftd.messages:
        if hasattr(msg, 'wrench'):
            values.append(float(msg.wrench.force.z))
        elif hasattr(msg, 'data'):
            values.append(float(msg.data))
        else:
            raise DataError(f'{path}: {force_topic} is {ftd.msgtype}: expected '
                            'geometry_msgs/WrenchStamped or std_msgs/Float64')
    f_order = np.argsort(ftd.stamps_ns, kind='stable')
    f_t = ftd.stamps_ns[f_order]
    f_v = np.asarray(values)[f_order]
    inside = (t_ns_a >= f_t[0]) & (t_ns_a <= f_t[-1])
    t0 = t_ns_a[0]
    force = np.interp((t_ns_a - t0) / 1e9, (f_t - t0) / 1e9, f_v)
    sl = inside
    return [Record(name or path.name, ((t_ns_a - t0) / 1e9)[sl], x[sl], force[sl],
                   current[sl], None if np.isnan(v).any() else v[sl])]


def load(paths: Iterable[str | Path], units: Mapping[str, str | None] | None = None,
         force_topic: str | None = None) -> list[Record]:
    """Records from CSV files and bags (a directory, or a ``.mcap`` file, is a bag)."""
    records: list[Record] = []
    for p in paths:
        path = Path(p)
        if not path.exists():
            raise DataError(f'{path}: no such file or directory')
        if path.is_dir() or path.suffix == '.mcap':
            records += read_bag_records(path, force_topic)
        else:
            records += read_csv(path, units)
    names = [r.name for r in records]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise DataError(f'record names must be unique; repeated: {dup}')
    return records


def validate(records: Sequence[Record], i_max: float) -> list[str]:
    """Raise :class:`DataError` for records that cannot be fitted; return warnings for
    records that can, but look wrong (e.g. implausible units)."""
    if not records:
        raise DataError('no records')
    warnings: list[str] = []
    for rec in records:
        n = len(rec.t)
        where = f'record {rec.name!r}'
        if n < MIN_SAMPLES:
            raise DataError(f'{where}: {n} samples, need at least {MIN_SAMPLES}')
        arrays = {'time': rec.t, 'displacement': rec.x, 'force': rec.force,
                  'current': rec.current}
        if rec.v is not None:
            arrays['velocity'] = rec.v
        for label, arr in arrays.items():
            if len(arr) != n:
                raise DataError(f'{where}: {label} has {len(arr)} samples, time has {n}')
            bad = ~np.isfinite(arr)
            if bad.any():
                raise DataError(f'{where}: {label} is not finite at sample '
                                f'{int(np.flatnonzero(bad)[0])} ({int(bad.sum())} samples)')
        dt = np.diff(rec.t)
        if np.any(dt <= 0.0):
            k = int(np.flatnonzero(dt <= 0.0)[0])
            raise DataError(f'{where}: time is not strictly increasing at sample {k + 1} '
                            f'({rec.t[k]!r} -> {rec.t[k + 1]!r} s)')
        lo, hi = float(np.min(rec.current)), float(np.max(rec.current))
        if lo < -1e-9 or hi > i_max + 1e-9:
            raise DataError(f'{where}: current spans [{lo:g}, {hi:g}] A, must stay in '
                            f'[0, i_max={i_max:g}] A (units: --current-unit mA?)')
        if np.ptp(rec.x) == 0.0:
            raise DataError(f'{where}: the deflection is constant: nothing to identify')
        if np.ptp(rec.force) == 0.0:
            raise DataError(f'{where}: the force is constant: nothing to identify')
        v = rec.velocity
        moving = np.sign(v[v != 0.0])
        if not np.any(moving[:-1] != moving[1:]):
            warnings.append(f'{where}: the deflection never reverses: a single stroke '
                            'shows no hysteresis loop')
        amp = rec.amplitude
        if not PLAUSIBLE_AMPLITUDE[0] <= amp <= PLAUSIBLE_AMPLITUDE[1]:
            warnings.append(
                f'{where}: deflection amplitude {amp:.3g} m is outside the plausible '
                f'[{PLAUSIBLE_AMPLITUDE[0]:g}, {PLAUSIBLE_AMPLITUDE[1]:g}] m for an MRE '
                'sample: check the units (a header like displacement[mm], or '
                '--displacement-unit mm)')
        # A force that does not follow the motion at all: R^2 of F ~ x, v, 1 near zero.
        design = np.column_stack([rec.x, v, np.ones(n)])
        coef, *_ = np.linalg.lstsq(design, rec.force, rcond=None)
        res = rec.force - design @ coef
        r2 = 1.0 - float(res @ res) / max(float(np.sum((rec.force - rec.force.mean()) ** 2)),
                                          1e-300)
        if r2 < 0.2:
            warnings.append(f'{where}: the force is nearly uncorrelated with deflection '
                            f'and rate (linear R^2 = {r2:.2f}): noise, or the wrong '
                            'columns?')
    currents = sorted({round(r.mean_current, 3) for r in records})
    if len(currents) < 2:
        warnings.append(f'every record is at {currents[0]:g} A: the current slopes (k0b, '
                        'c0b, alpha_b, A_b, beta_b, gamma_b) are not determined; add '
                        'records at other currents or hold them with --fix NAME=VALUE')
    return warnings
