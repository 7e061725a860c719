"""Synthetic force–displacement records from the project's own model, for tests, demos
and timing: sinusoidal shear ``x = X0 sin(2 pi f t)`` at constant current, z integrated
in time with RK4 on :func:`mre_control.core.absorber.z_rate` (fine substeps), the force
from :func:`~mre_control.core.absorber.absorber_force`, plus optional Gaussian noise.

This integrator is deliberately independent of the identifier's (exact in deflection,
:mod:`.model`), so a round trip tests both.

    python -m mre_control.identify.synthetic --out data/ \\
        --amplitudes 0.4,0.8 --freqs 1,5,10,20 --currents 0,2,4
"""
from __future__ import annotations

import argparse
import itertools
import math
from pathlib import Path
import sys
from typing import Sequence

import numpy as np

from mre_control.core.absorber import absorber_force, z_rate
from mre_control.core.params import TABLE1_MM, PlantParams

from .data import Record, write_csv

PAPER_AMPLITUDES = (0.4e-3, 0.8e-3)
"""The paper's shear amplitudes [m] (section 2.2)."""


def sine_records(p: PlantParams, conditions: Sequence[tuple[float, float, float]],
                 cycles: float = 3.0, per_cycle: int = 200, substeps: int = 8,
                 noise: float = 0.0, seed: int | None = 0,
                 prefix: str = 'syn') -> list[Record]:
    """One record per ``(amplitude [m], frequency [Hz], current [A])`` condition.

    Parameters
    ----------
    p : PlantParams
        The model that makes the data.
    cycles : float
        Sine cycles per record.
    per_cycle : int
        Samples per cycle (the sample rate is ``per_cycle * f``).
    substeps : int
        RK4 steps per sample.
    noise : float
        Standard deviation of additive force noise, as a fraction of the record's
        force RMS.
    """
    cond = np.asarray(conditions, float).reshape(-1, 3)
    x0, freq, current = cond.T
    n = int(round(cycles * per_cycle)) + 1
    omega = 2.0 * math.pi * freq
    dt = 1.0 / (freq * per_cycle)          # (C,)
    h = dt / substeps

    def vel(t):
        return x0 * omega * np.cos(omega * t)

    z: np.ndarray = np.zeros(cond.shape[0])
    zs = np.empty((n, cond.shape[0]))
    zs[0] = z
    t: np.ndarray = np.zeros(cond.shape[0])
    for k in range(1, n):
        for _ in range(substeps):
            k1 = z_rate(vel(t), z, current, p)
            k2 = z_rate(vel(t + 0.5 * h), z + 0.5 * h * k1, current, p)
            k3 = z_rate(vel(t + 0.5 * h), z + 0.5 * h * k2, current, p)
            k4 = z_rate(vel(t + h), z + h * k3, current, p)
            z = z + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            t = t + h
        zs[k] = z
    tt = np.arange(n)[:, None] * dt[None, :]
    x = x0 * np.sin(omega * tt)
    v = x0 * omega * np.cos(omega * tt)
    force = absorber_force(x, v, zs, current, p)
    rng = np.random.default_rng(seed)
    out = []
    for j in range(cond.shape[0]):
        f = force[:, j].copy()
        if noise:
            f = f + rng.normal(0.0, noise * float(np.sqrt(np.mean(f ** 2))), n)
        name = f'{prefix}_{x0[j] * 1e3:g}mm_{freq[j]:g}Hz_{current[j]:g}A'
        out.append(Record(name, tt[:, j].copy(), x[:, j].copy(), f,
                          np.full(n, current[j])))
    return out


def grid(amplitudes: Sequence[float], freqs: Sequence[float],
         currents: Sequence[float]) -> list[tuple[float, float, float]]:
    """Every (amplitude [m], frequency [Hz], current [A]) combination."""
    return [(float(a), float(f), float(i))
            for a, f, i in itertools.product(amplitudes, freqs, currents)]


def _floats(text: str) -> list[float]:
    return [float(s) for s in text.split(',') if s.strip()]


def main(argv: Sequence[str] | None = None) -> int:
    """Write synthetic records as CSV files (one per record, displacement in mm)."""
    ap = argparse.ArgumentParser(prog='python -m mre_control.identify.synthetic',
                                 description=__doc__.split('\n\n')[0])
    ap.add_argument('--out', required=True, help='output directory')
    ap.add_argument('--amplitudes', default='0.4,0.8', help='shear amplitudes [mm]')
    ap.add_argument('--freqs', default='1,15', help='frequencies [Hz]')
    ap.add_argument('--currents', default='0,1,2,3,4', help='coil currents [A]')
    ap.add_argument('--cycles', type=float, default=3.0)
    ap.add_argument('--per-cycle', type=int, default=200, help='samples per cycle')
    ap.add_argument('--noise', type=float, default=0.01, help='force noise / force RMS')
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--set', action='append', default=[], metavar='FIELD=VALUE',
                    help='change a field of the Table 1 (mm reading) model, SI')
    args = ap.parse_args(argv)
    p = TABLE1_MM.with_values(**{k: float(v) for k, v in (s.split('=', 1) for s in args.set)})
    conds = grid([a * 1e-3 for a in _floats(args.amplitudes)], _floats(args.freqs),
                 _floats(args.currents))
    recs = sine_records(p, conds, args.cycles, args.per_cycle, noise=args.noise,
                        seed=args.seed)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for rec in recs:
        write_csv(out / f'{rec.name}.csv', [rec])
    print(f'{len(recs)} records in {out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
