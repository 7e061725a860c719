"""Tests of the road profiles (mre_sim.roads): shapes, exact velocities, ISO 8608 spectra."""
from __future__ import annotations

import math

import numpy as np
import pytest

from mre_control.core.errors import ParameterError
from mre_sim.roads import (
    ISO_N0,
    Bump,
    Chirp,
    Flat,
    Sine,
    SumOfSines,
    displacement_on_grid,
    iso8608,
    iso_gd_n0,
    make_road,
    paper_random,
)

# ISO 8608, Table 1: geometric-mean displacement PSD Gd(n0) at n0 = 0.1 cycle/m [1e-6 m^3].
ISO_TABLE = {'A': 16, 'B': 64, 'C': 256, 'D': 1024, 'E': 4096, 'F': 16384, 'G': 65536,
             'H': 262144}


# --------------------------------------------------------------------------- bump


def test_bump_shape():
    bump = Bump(height=0.006, length=0.4, speed=4.0, start=0.3)   # on the bump for 0.1 s
    t0, dur = 0.3, 0.1
    outside = np.concatenate((np.linspace(-1.0, t0 - 1e-9, 500),
                              np.linspace(t0 + dur + 1e-9, 3.0, 500)))
    np.testing.assert_array_equal(bump.displacement(outside), 0.0)
    np.testing.assert_array_equal(bump.velocity(outside), 0.0)
    # raised cosine: h/2 at the quarter points, h at the centre, 0 at both ends
    np.testing.assert_allclose(
        bump.displacement(np.array([t0, t0 + dur / 4, t0 + dur / 2, t0 + 3 * dur / 4, t0 + dur])),
        [0.0, 0.003, 0.006, 0.003, 0.0], rtol=1e-12, atol=1e-15)
    t = np.linspace(t0 - 0.05, t0 + dur + 0.05, 200_001)
    zr = bump.displacement(t)
    assert np.max(zr) == pytest.approx(0.006, rel=1e-9)
    assert t[np.argmax(zr)] == pytest.approx(t0 + dur / 2, abs=2e-6)
    assert np.all(zr >= 0.0)
    # continuous: no step larger than the peak slope (pi h / T) times the grid spacing
    step = t[1] - t[0]
    assert np.max(np.abs(np.diff(zr))) <= math.pi * 0.006 / dur * step * (1 + 1e-9)
    assert bump.duration == pytest.approx(dur, rel=1e-15)


def test_bump_defaults_and_scalar_input():
    bump = Bump()
    assert (bump.height, bump.length, bump.speed, bump.start) == (0.005, 0.5, 5.0, 0.5)
    assert float(bump.displacement(0.55)) == pytest.approx(0.005, rel=1e-12)


# --------------------------------------------------------------------------- velocity


ROADS = {
    'bump': make_road('bump', start=0.2),
    'sine': make_road('sine', amplitude=0.004, frequency=3.0),
    'chirp': make_road('chirp'),
    'iso': make_road('iso', road_class='D', seed=4),
    'random': make_road('random', duration=4.0, seed=5),
    'flat': make_road('flat'),
}


@pytest.mark.parametrize('kind', sorted(ROADS))
def test_velocity_is_derivative_of_displacement(kind):
    """velocity(t) == (d(t+h) - d(t-h)) / 2h at 400 seeded random times.

    h = 1e-6 s: truncation h² |d'''| / 6 <= 1e-12 * 4e3 m/s³ and round-off
    eps |d| / h ~ 1e-12 m/s, both far below the tolerance 1e-6 * peak |v| + 1e-9 m/s.
    Times avoid the chirp's start and end (0 and 10 s), where the chirp's velocity steps.
    """
    road = ROADS[kind]
    rng = np.random.default_rng(11)
    t = rng.uniform(1e-3, 9.9, 400)
    h = 1e-6
    fd = (road.displacement(t + h) - road.displacement(t - h)) / (2 * h)
    v = road.velocity(t)
    peak = np.max(np.abs(v))
    if kind != 'flat':
        assert peak > 1e-3   # the check is not vacuous [m/s]
    np.testing.assert_allclose(v, fd, rtol=0, atol=1e-6 * peak + 1e-9)


def test_velocity_shapes_follow_input():
    for road in ROADS.values():
        assert np.shape(road.velocity(np.zeros((3, 4)))) == (3, 4)
        assert np.shape(road.displacement(np.zeros((3, 4)))) == (3, 4)


def test_sine_and_chirp_values():
    s = Sine(amplitude=0.002, frequency=4.0)
    np.testing.assert_allclose(s.displacement(np.array([0.0, 1 / 16, 1 / 8])),
                               [0.0, 0.002, 0.0], atol=1e-15)
    np.testing.assert_allclose(s.velocity(0.0), 0.002 * 2 * math.pi * 4.0, rtol=1e-15)
    c = Chirp(amplitude=0.001, f0=1.0, f1=3.0, sweep_time=2.0)
    # instantaneous frequency f0 + (f1-f0) t / T: the phase at t = 1 s is 2 pi (1 + 0.5)
    np.testing.assert_allclose(c.displacement(1.0), 0.001 * math.sin(3 * math.pi), atol=1e-15)
    np.testing.assert_array_equal(c.displacement(np.array([-0.1, 2.1])), 0.0)
    np.testing.assert_array_equal(Flat().displacement(np.ones(5)), 0.0)


# --------------------------------------------------------------------------- ISO 8608


@pytest.mark.parametrize('road_class', list(ISO_TABLE))
def test_iso_gd_n0_table(road_class):
    np.testing.assert_allclose(iso_gd_n0(road_class), ISO_TABLE[road_class] * 1e-6,
                               rtol=1e-15)


def _band_integral(gd0, waviness, lo, hi):
    """int_lo^hi Gd0 (n/n0)^-w dn, in closed form [m²]."""
    if waviness == 1.0:
        return gd0 * ISO_N0 * math.log(hi / lo)
    return gd0 * ISO_N0**waviness * (lo**(1 - waviness) - hi**(1 - waviness)) / (waviness - 1)


@pytest.mark.parametrize('road_class,waviness,speed', [
    ('A', 2.0, 10.0), ('C', 2.0, 20.0), ('E', 2.0, 30.0), ('C', 3.0, 20.0), ('D', 1.5, 15.0),
])
def test_iso_variance_matches_psd_integral(road_class, waviness, speed):
    """Variance sum a_i²/2 == int Gd(n) dn over [n_min, n_max] within 2 %, overall and in
    each of five log-spaced sub-bands (so the spectrum's shape is checked, not only its
    area). Also a midpoint-rule integral of Gd on a fine grid as a second, numeric check."""
    n_min, n_max = 0.011, 2.83
    road = iso8608(road_class, speed=speed, seed=2, n_min=n_min, n_max=n_max,
                   harmonics=200, waviness=waviness)
    a = np.asarray(road.amplitudes)
    n = np.asarray(road.frequencies) / speed   # spatial frequency [cycle/m]
    assert np.all((n > n_min) & (n < n_max))
    gd0 = ISO_TABLE[road_class] * 1e-6
    total = _band_integral(gd0, waviness, n_min, n_max)
    np.testing.assert_allclose(np.sum(a**2) / 2, total, rtol=0.02)
    fine = np.geomspace(n_min, n_max, 200_001)
    mid = np.sqrt(fine[1:] * fine[:-1])
    numeric = np.sum(gd0 * (mid / ISO_N0) ** -waviness * np.diff(fine))
    np.testing.assert_allclose(numeric, total, rtol=1e-6)
    edges = np.geomspace(n_min, n_max, 6)
    for lo, hi in zip(edges[:-1], edges[1:]):
        inside = (n >= lo) & (n < hi)
        np.testing.assert_allclose(np.sum(a[inside] ** 2) / 2,
                                   _band_integral(gd0, waviness, lo, hi), rtol=0.02)


def test_iso_class_scales_variance_by_four():
    """One class up quadruples Gd(n0), hence the variance, for the same seed."""
    a_c = np.asarray(iso8608('C', seed=1).amplitudes)
    a_d = np.asarray(iso8608('D', seed=1).amplitudes)
    np.testing.assert_allclose(np.sum(a_d**2), 4.0 * np.sum(a_c**2), rtol=1e-12)


def test_iso_speed_maps_space_to_time():
    slow, fast = iso8608('C', speed=10.0, seed=1), iso8608('C', speed=20.0, seed=1)
    np.testing.assert_allclose(np.asarray(fast.frequencies), 2 * np.asarray(slow.frequencies),
                               rtol=1e-15)
    # the same profile in space: the fast car sees at t what the slow one sees at 2t
    t = np.linspace(0.6, 3.0, 50)
    np.testing.assert_allclose(fast.displacement(t), slow.displacement(2 * t), atol=1e-13)


def test_seed_reproducible_and_distinct():
    t = np.linspace(0.0, 5.0, 2001)
    a1, a2, b = iso8608('C', seed=9), iso8608('C', seed=9), iso8608('C', seed=10)
    np.testing.assert_array_equal(a1.displacement(t), a2.displacement(t))
    assert a1 == a2
    assert np.max(np.abs(a1.displacement(t) - b.displacement(t))) > 1e-4
    np.testing.assert_array_equal(paper_random(seed=3).displacement(t),
                                  paper_random(seed=3).displacement(t))
    assert np.max(np.abs(paper_random(seed=3).displacement(t)
                         - paper_random(seed=4).displacement(t))) > 1e-4


# --------------------------------------------------------------------------- paper road


@pytest.mark.parametrize('amplitude,duration,seed', [(0.005, 10.0, 0), (0.003, 4.0, 7)])
def test_paper_random_peak_is_amplitude(amplitude, duration, seed):
    """max |zr| over [0, duration] is the amplitude: exactly on the 2 kHz normalising grid,
    and within 1e-4 relative on a 20 kHz grid (between samples the road can only peak
    higher by ~(2 pi f dt)²/8 of its dominant ~1 Hz content)."""
    road = paper_random(amplitude=amplitude, duration=duration, seed=seed)
    coarse = np.linspace(0.0, duration, int(duration * 2000) + 1)
    np.testing.assert_allclose(np.max(np.abs(road.displacement(coarse))), amplitude,
                               rtol=1e-12)
    fine = np.linspace(0.0, duration, int(duration * 20000) + 1)
    peak = np.max(np.abs(road.displacement(fine)))
    assert amplitude * (1 - 1e-12) <= peak <= amplitude * (1 + 1e-4)
    # a rescaled ISO road: same phases and frequencies, amplitudes in a fixed ratio
    base = iso8608('C', 20.0, seed)
    assert road.phases == base.phases and road.frequencies == base.frequencies
    ratio = np.asarray(road.amplitudes) / np.asarray(base.amplitudes)
    np.testing.assert_allclose(ratio, ratio[0], rtol=1e-12)


@pytest.mark.parametrize('h,first,count', [
    (5e-4, 0, 20001),      # a 10 s run's RK4 nodes at 1 kHz
    (2.5e-4, 12000, 2001),  # a block of the plant node's endless sampler
    (1e-3, 7, 5), (1e-3, 0, 1), (1e-3, 3, 2), (1e-4, 0, 1000)])
@pytest.mark.parametrize('road', [paper_random(), iso8608('E', seed=3, fade_in=1.2),
                                  iso8608('B', seed=1, fade_in=0.0)])
def test_sum_of_sines_on_grid_equals_displacement(road, h, first, count):
    """The blocked evaluation is the direct sum at t = i h, to round-off (1e-12 of the
    road's amplitude; it differs by about 1e-14 here), fade-in included."""
    t = (first + np.arange(count)) * h
    direct = road.displacement(t)
    grid = displacement_on_grid(road, h, first, count)
    assert grid.shape == (count,)
    scale = float(np.sum(np.abs(road.amplitudes)))
    np.testing.assert_allclose(grid, direct, rtol=0, atol=1e-12 * scale)


def test_roads_without_a_grid_method_are_sampled_directly():
    bump = Bump(start=0.01, height=0.004)
    t = (40 + np.arange(30)) * 1e-3
    np.testing.assert_array_equal(displacement_on_grid(bump, 1e-3, 40, 30),
                                  bump.displacement(t))


@pytest.mark.parametrize('road', [paper_random(), iso8608('E', seed=3),
                                  iso8608('B', seed=1, fade_in=1.2)])
def test_fade_in_starts_at_rest(road):
    assert float(road.displacement(0.0)) == 0.0
    assert float(road.velocity(0.0)) == 0.0
    # after the fade-in the road is the raw sum of harmonics
    raw = SumOfSines(road.amplitudes, road.frequencies, road.phases, fade_in=0.0)
    t = np.linspace(road.fade_in, road.fade_in + 2.0, 301)
    np.testing.assert_allclose(road.displacement(t), raw.displacement(t), rtol=1e-12,
                               atol=1e-15)
    np.testing.assert_allclose(road.velocity(t), raw.velocity(t), rtol=1e-12, atol=1e-15)
    # the ramp sin²(pi t / 2T) <= (pi t / 2T)² bounds |zr| by sum |a_i| (pi t / 2T)²
    small = np.array([1e-4, 1e-3, 1e-2])
    bound = np.sum(np.abs(road.amplitudes)) * (math.pi * small / (2 * road.fade_in)) ** 2
    assert np.all(np.abs(road.displacement(small)) <= bound)


# --------------------------------------------------------------------------- errors


@pytest.mark.parametrize('build', [
    lambda: Bump(length=-1.0),
    lambda: Bump(speed=0.0),
    lambda: Bump(start=-0.1),
    lambda: Bump(height=float('nan')),
    lambda: Sine(frequency=-1.0),
    lambda: Chirp(sweep_time=0.0),
    lambda: iso_gd_n0('Z'),
    lambda: iso8608('Z'),
    lambda: iso8608('C', speed=-1.0),
    lambda: iso8608('C', n_min=1.0, n_max=0.5),
    lambda: paper_random(amplitude=0.0),
    lambda: make_road('cobblestones'),
    lambda: make_road('bump', length=-1.0),
    lambda: make_road('bump', colour='red'),
    lambda: make_road('iso', road_class='Z'),
    lambda: SumOfSines((1.0,), (1.0, 2.0), (0.0,)),
], ids=['bump-length', 'bump-speed', 'bump-start', 'bump-nan', 'sine-f', 'chirp-T',
        'gd-class', 'iso-class', 'iso-speed', 'iso-band', 'random-amp', 'unknown-kind',
        'make-bump-length', 'unknown-option', 'make-iso-class', 'sos-lengths'])
def test_invalid_parameters_raise(build):
    with pytest.raises(ParameterError):
        build()


def test_parameter_error_names_the_parameter():
    with pytest.raises(ParameterError) as info:
        Bump(length=-1.0)
    assert info.value.name == 'length' and info.value.value == -1.0
