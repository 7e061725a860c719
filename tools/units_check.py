"""Hysteresis loops of the absorber at the paper's test conditions, under both readings
of Table 1's units (docs/units.md). Prints a table; writes docs/figures/loops_*.png.

    .venv/bin/python tools/units_check.py
"""
from __future__ import annotations

import math
from pathlib import Path
import sys

import numpy as np

from mre_control.core.absorber import absorber_force, z_rate
from mre_control.core.params import TABLE1_LITERAL_SI, TABLE1_MM, PlantParams


def loop(p: PlantParams, amplitude: float, freq: float, current: float, cycles: int = 3,
         per_cycle: int = 4000):
    """Integrate z (RK4) under x = X0 sin(2 pi f t); return the last cycle's x, F, z."""
    dt = 1.0 / (freq * per_cycle)
    w = 2.0 * math.pi * freq
    z, xs, fs, zs = 0.0, [], [], []
    for k in range(cycles * per_cycle):
        t = k * dt
        v = lambda tt: amplitude * w * math.cos(w * tt)  # noqa: E731
        k1 = z_rate(v(t), z, current, p)
        k2 = z_rate(v(t + dt / 2), z + dt / 2 * k1, current, p)
        k3 = z_rate(v(t + dt / 2), z + dt / 2 * k2, current, p)
        k4 = z_rate(v(t + dt), z + dt * k3, current, p)
        z += dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        if k >= (cycles - 1) * per_cycle:
            x = amplitude * math.sin(w * (t + dt))
            xs.append(x)
            fs.append(absorber_force(x, v(t + dt), z, current, p))
            zs.append(z)
    return np.array(xs), np.array(fs), np.array(zs)


def main() -> int:
    out = Path(__file__).resolve().parents[1] / 'docs' / 'figures'
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for name, p in (('table1_mm', TABLE1_MM), ('table1_literal_si', TABLE1_LITERAL_SI)):
        import matplotlib
        matplotlib.use('Agg')
        import matplotlib.pyplot as plt
        fig, axes = plt.subplots(1, 2, figsize=(10, 4))
        for ax, freq in zip(axes, (1.0, 15.0)):
            for amplitude in (0.4e-3, 0.8e-3):
                for current in (0.0, 1.0, 2.0, 3.0, 4.0):
                    x, f, z = loop(p, amplitude, freq, current)
                    energy = float(np.sum(0.5 * (f[1:] + f[:-1]) * np.diff(x)))
                    # how non-linear is z: 1 - |z| / |A x| at the loop's turning point
                    a = p.A_a + p.A_b * current
                    saturation = float(np.max(np.abs(z)) / p.z_bound(current))
                    linear_z = a * amplitude
                    rows.append((name, amplitude * 1e3, freq, current, float(np.ptp(f) / 2),
                                 energy * 1e3, saturation,
                                 float(np.max(np.abs(z)) / linear_z)))
                    if amplitude == 0.8e-3 or current in (0.0, 2.0):
                        ax.plot(x * 1e3, f, lw=1.0,
                                label=f'{amplitude*1e3:.1f} mm, {current:.0f} A')
            ax.set_title(f'{name}: {freq:g} Hz')
            ax.set_xlabel('deflection [mm]')
            ax.set_ylabel('absorber force [N]')
            ax.grid(alpha=0.3)
        axes[1].legend(fontsize=6, ncol=2)
        fig.tight_layout()
        fig.savefig(out / f'loops_{name}.png', dpi=100)
        plt.close(fig)
    print(f'{"reading":18s} {"X0[mm]":>6s} {"f[Hz]":>6s} {"I[A]":>5s} {"F_amp[N]":>9s} '
          f'{"loop[mJ]":>9s} {"|z|max/zb":>9s} {"|z|/(A X0)":>10s}')
    for r in rows:
        print(f'{r[0]:18s} {r[1]:6.1f} {r[2]:6.0f} {r[3]:5.0f} {r[4]:9.4g} {r[5]:9.4g} '
              f'{r[6]:9.3f} {r[7]:10.3f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
