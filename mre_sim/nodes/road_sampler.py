"""Road displacement at the RK4 nodes of one control step, exactly as the offline loop
computes them (no rclpy here).

:func:`mre_sim.simulation.road_nodes` evaluates the road at
``t_i = i * (dt / (2 m))`` for ``i = 0 .. 2 m steps`` in one call
(``roads.displacement_on_grid``). A node that
steps forever cannot do that up front, so :class:`RoadSampler` evaluates the same times
in blocks; with a finite run the block is the whole run, which makes the values
bit-identical to ``road_nodes`` (numpy's vectorised transcendental functions may round
differently for different array lengths, so the block layout matters for exactness).
"""
from __future__ import annotations

import numpy as np

from mre_sim.roads import Road, displacement_on_grid


class RoadSampler:
    """The ``2 m + 1`` road nodes of control step k for RK4 with ``m`` substeps.

    Parameters
    ----------
    road : Road
        The road profile.
    dt : float
        Control period [s].
    substeps : int
        RK4 substeps per period (m).
    steps : int
        Steps of a finite run (the whole run is evaluated at once, as offline);
        0 for an endless run, evaluated in blocks of ``block`` steps.
    """

    def __init__(self, road: Road, dt: float, substeps: int, steps: int = 0,
                 block: int = 1000):
        self.road = road
        self.m2 = 2 * int(substeps)
        self.h = dt / self.m2
        self.block = int(steps) if steps > 0 else int(block)
        self._start = -1
        # numpy, not lists: 8 bytes a value instead of a float object and its pointer
        # (a 30-minute run's road took the plant to 348 MB as lists)
        self._values = np.empty(0)
        self._velocity = np.empty(0)

    def _load(self, k: int) -> None:
        start = (k // self.block) * self.block
        count = self.block * self.m2 + 1
        self._values = displacement_on_grid(self.road, self.h, start * self.m2, count)
        # The velocity only goes into the state message (zr_dot), not into the dynamics.
        t = (start * self.m2 + np.arange(0, count, self.m2)) * self.h
        self._velocity = np.asarray(self.road.velocity(t), float)
        self._start = start

    def _offset(self, k: int) -> int:
        """Index of step k's first node in the loaded block (loading it if needed)."""
        if not (self._start <= k < self._start + self.block) or self._start < 0:
            self._load(k)
        return (k - self._start) * self.m2

    def nodes(self, k: int) -> list[float]:
        """Road [m] at ``(2 m k + j) * dt / (2 m)`` for ``j = 0 .. 2 m``."""
        j = self._offset(k)
        return self._values[j:j + self.m2 + 1].tolist()

    def displacement(self, k: int) -> float:
        """Road displacement [m] at sample k."""
        return float(self._values[self._offset(k)])

    def velocity(self, k: int) -> float:
        """Road velocity [m/s] at sample k."""
        self._offset(k)
        return float(self._velocity[k - self._start])


def _coerce(text: str):
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def parse_options(text: str) -> dict:
    """``'height=0.01,start=0'`` -> ``{'height': 0.01, 'start': 0}`` (numbers coerced as
    ``mre simulate --set road.<option>=...`` coerces them)."""
    from mre_control.core.errors import ParameterError
    out = {}
    for item in (p.strip() for p in text.split(',')):
        if not item:
            continue
        if '=' not in item:
            raise ParameterError('road', text, 'key=value pairs separated by commas')
        key, value = item.split('=', 1)
        out[key.strip()] = _coerce(value.strip())
    return out


def format_options(options: dict) -> str:
    """Inverse of :func:`parse_options` (sorted keys)."""
    return ','.join(f'{k}={options[k]}' for k in sorted(options))
