"""Arrivals of the coherent motion (``method="momentum"``) on real runs:
the Hertz chain's sound speed, the peak-KE arrival of a strong pulse, the
drive axis, and the traced (differentiable) arrival."""

import dataclasses

import jax
import numpy as np
import pytest

import jaxwave as jw
from jaxwave.column import chain_column, chain_sound_speed
from jaxwave.differentiable import differentiable_pulse, wave_speed_fn
from jaxwave.engine.observers import Bins
from jaxwave.material import effective_modulus
from jaxwave.pulse import PulseResult
from jaxwave.wavespeed import speed_over
from conftest import assert_e_over_rho_scaling_and_difference


def linear_chain_speed(pressure, radius, material):
    """The long-wavelength sound speed of a chain of equal Hertz spheres under
    force F = P a^2 (a = 2.2 r, the chain column's spacing across), m/s.

    Hertz: F = 4/3 E* sqrt(R*) delta^(3/2) with R* = r / 2, so the static
    overlap is delta = (3 F / (4 E* sqrt(R*)))^(2/3) and the linearised
    contact stiffness k = dF/d delta = 2 E* sqrt(R*) delta^(1/2) = 3 F / (2 delta).
    A chain of masses m spaced d = 2 r - delta with springs k has
    omega = 2 sqrt(k / m) sin(q d / 2): for q d << 1, c = d sqrt(k / m)."""
    e_star = float(effective_modulus(material))
    force = pressure * (2.2 * radius) ** 2
    delta = (3 * force / (4 * e_star * np.sqrt(radius / 2))) ** (2 / 3)
    k = 2 * e_star * np.sqrt(radius / 2) * np.sqrt(delta)
    m = float(material.density) * 4 / 3 * np.pi * radius**3
    return (2 * radius - delta) * np.sqrt(k / m), 2 * np.sqrt(k / m)


@pytest.mark.slow
def test_a_weak_long_pulse_on_hertz_chains_arrives_at_the_linear_sound_speed():
    # A = 1e-9 m << the 6e-7 m static overlap (linear); f = 500 Hz is 0.17 of
    # the chain's cut-off omega_max = 2 sqrt(k / m), where the group velocity
    # is c sqrt(1 - 0.17^2) = 0.986 c. 6.5 ms: the front reaches bin 3 before
    # the last 5 % of the record, and the bins at the wall (where the
    # reflection overlaps the lobe) arrive after it, so they do not count.
    chains = chain_column(1000.0, n_layers=60)
    c, omega_max = linear_chain_speed(1000.0, 0.01, chains.material)
    assert c == pytest.approx(chain_sound_speed(1000.0), rel=1e-12)
    assert 2 * np.pi * 500.0 / omega_max == pytest.approx(0.165, abs=0.005)
    res = jw.pulse(chains, "P", 1e-9, period=2e-3, duration=6.5e-3, dt=5e-6, record_every=2, n_bins=20,
                   method="momentum", progress=False)
    arrivals = res.arrival_times()
    assert np.isfinite(arrivals[2:]).all() and np.isnan(arrivals[:2]).all()
    assert res.wave_speed_fit() == pytest.approx(c, rel=0.025)
    assert res.wave_speed((16, 7)) == pytest.approx(c, rel=0.025)
    assert res.speed_below_top == pytest.approx(c, rel=0.025)


@pytest.mark.slow   # a physics validation: a long pulse on the top of a seed column
def test_a_strong_pulse_arrives_with_its_coherent_motion_where_its_energy_peaks(seed_top):
    # A 1 mm P pulse on a small granular column, bins of ~1.3 grain diameters:
    # where the peak-KE rule reaches a bin, the momentum lobe arrives within
    # two records (4 us each) of the KE peak, and the two speeds agree.
    res = jw.pulse(seed_top, "P", 1e-3, duration=1.5e-3, n_bins=8, progress=False)
    momentum, peak = res.arrival_times("momentum"), res.arrival_times("peak")
    both = np.isfinite(momentum) & np.isfinite(peak)
    assert both.sum() >= 4 and np.all(np.isfinite(momentum[np.isfinite(peak)]))
    record = res.time[1] - res.time[0]
    assert np.max(np.abs(momentum[both] - peak[both])) <= 2 * record
    below = tuple(int(k) for k in np.flatnonzero(both[:-1]) + 1)         # below the driven top bin
    speeds = [float(speed_over(t, res.bed_height, below)) for t in (momentum, peak)]
    assert speeds[0] == pytest.approx(speeds[1], rel=0.05)


def fake_result(kind, velocity, axis):
    """A PulseResult of hand-built bins (no run) whose grains move along
    ``axis`` only, with bin-mean velocity ``velocity`` (T, n_bins) m/s."""
    chains = chain_column(1000.0, n_layers=12)
    n_records, n_bins = velocity.shape
    zeros = np.zeros((n_records, n_bins))
    spec = jw.PulseSpec(kind=kind, n_bins=n_bins, method="momentum")
    still = Bins(zeros, zeros, zeros, zeros, zeros, np.zeros((n_records, n_bins, 3)), np.zeros((n_records, n_bins, 3)))
    result = PulseResult(kind, 1e-5, 42e-6, 1, chains, np.arange(n_records) * 1e-5, still, zeros[:, 0], zeros[:, 0],
                         chains.bed_height, chains.material, None, spec)
    momentum = np.zeros((n_records, n_bins, 3))
    momentum[..., axis] = velocity * result.bin_mass
    return dataclasses.replace(result, bins=dataclasses.replace(still, momentum=momentum))


@pytest.mark.parametrize("kind, axis", [("P", 1), ("S", 0)])
def test_momentum_times_the_motion_along_the_drive(kind, axis):
    # three bins, lobes descending from the top 10 records apart; the same
    # motion across the drive axis is not timed
    r = np.arange(100)
    velocity = np.stack([np.exp(-0.5 * ((r - c) / 2.0) ** 2) for c in (60, 50, 40)], 1)
    along = fake_result(kind, velocity, axis)
    np.testing.assert_allclose(along.arrival_times(), [6e-4, 5e-4, 4e-4], rtol=1e-12)
    assert along.method == "momentum"
    across = fake_result(kind, velocity, 1 - axis)
    assert np.isnan(across.arrival_times()).all()


@pytest.mark.slow
def test_traced_momentum_speed_is_the_forward_one_and_follows_the_scaling_law():
    # The short chains of tests/test_differentiable.py: the traced arrivals at
    # the construction material are the forward run's, and by forward mode
    # d v / d ln E = -d v / d ln rho (only E / rho sets the motion) and
    # matches a central difference.
    column = chain_column(1000.0, n_layers=24)
    f = wave_speed_fn(column, "P", 1e-5, duration=1.5e-3, n_bins=8, bins="fit", arrival="momentum")
    m = column.material
    forward = f.program.reference.arrival_times("momentum")
    assert np.isfinite(forward).sum() >= 5
    np.testing.assert_allclose(np.asarray(jax.jit(f.program.arrival_times)(m)), forward, rtol=1e-9)

    assert_e_over_rho_scaling_and_difference(f, m)

def test_momentum_is_for_pulses():
    with pytest.raises(ValueError, match=r"method \(of a compression pulse\) must be one of \('front',\)"):
        jw.PulseSpec(kind="compression", amplitude=1.0, method="momentum")
    with pytest.raises(ValueError, match="method .* must be one of"):
        jw.PulseSpec(method="median")
    with pytest.raises(ValueError, match='arrival="momentum" times a P or S pulse'):
        differentiable_pulse(chain_column(1000.0, n_layers=12), "compression", 1.0, arrival="momentum")
