"""Pulses on exactly force-balanced Hertz-chain columns (fast, analytic)."""

import numpy as np
import pytest

import jaxwave as jw
from jaxwave.column import chain_sound_speed
from jaxwave.pulse_drive import pulse_scene



@pytest.mark.slow
def test_small_long_pulse_travels_at_the_chain_sound_speed(chains):
    # A << static overlap (6e-7 m) and a period long against the contact
    # time: the linear regime; the group velocity at f = 500 Hz is within
    # 1.5 % of the long-wave speed (omega / omega_max = 0.17).
    res = jw.pulse(chains, "P", amplitude=1e-9, period=2e-3, duration=9e-3, dt=5e-6, record_every=2, n_bins=20)
    c = chain_sound_speed(1000.0)
    assert res.wave_speed_fit() == pytest.approx(c, rel=0.03)
    assert res.wave_speed((16, 7)) == pytest.approx(c, rel=0.03)


def test_arrivals_increase_away_from_the_piston_and_soft_agrees(chains):
    res = jw.pulse(chains, "P", amplitude=1e-5, duration=2e-3)     # the CLI pulse test's engine (25 bins)
    peak, soft = res.arrival_times("peak"), res.arrival_times("soft")
    reached = ~np.isnan(peak)
    assert reached.sum() >= 6 and reached[-1]
    assert np.all(np.diff(peak[reached]) < 0)          # bin 1 at the wall: later arrivals at lower bins
    assert np.nanmax(np.abs(soft - peak)) <= 4 * 1e-6  # one record interval (4 steps of 1 us)
    assert res.induced_pressure > 0 and res.induced_pressure_piston > 0
    assert res.stable_pressure == pytest.approx(1000.0 + res.induced_pressure)
    assert res.vy_over_vx == np.inf                    # aligned chains: no grain moves sideways


def test_piston_work_equals_the_change_of_the_bed_energy(chains):
    amplitude, period, dt = 2e-6, 42e-6, 1e-7
    res = jw.pulse(chains, "P", amplitude=amplitude, period=period, duration=1e-4, dt=dt, record_every=1)
    t = res.time
    speed = -amplitude * 2 * np.pi / period * np.cos(2 * np.pi * t / period)
    power = -res.piston_force * speed                  # the piston pushes the grains with -F
    work = np.r_[0.0, np.cumsum(0.5 * (power[1:] + power[:-1]) * np.diff(t))]
    bed = res.bins.tke.sum(1) + res.run.pair_energy + res.run.wall_energy
    change = bed - bed[0]
    scale = work.max()
    during = t < period - dt
    assert scale > 1e-5
    assert np.max(np.abs(change[during] - work[during])) < 1e-3 * scale
    # once the piston holds, the bed's energy is conserved
    after = t > period + dt
    assert np.ptp(bed[after]) < 1e-3 * scale


def test_s_pulse_drives_the_top_layers_along_x_then_releases_them(chains):
    amplitude, period = 1e-5, 42e-6
    scene = pulse_scene(chains, "S", amplitude, period)
    driven = scene.group == 2
    assert driven.sum() == 2 * 9                         # two grains (2 diameters) under each piston sphere
    res = jw.run(scene, chains.material, 1e-6, 80, trajectory=True)
    x = res.position[:, driven, 0] - chains.position[driven, 0]
    t = res.time
    during = t <= period
    expected = amplitude * np.sin(2 * np.pi * t[during] / period)
    np.testing.assert_allclose(x[during], expected[:, None] * np.ones(driven.sum()), atol=1e-12)
    # held at x0 for one step, then released at rest (nothing in frictionless chains moves them along x)
    after = t > period + 1e-6
    assert after.sum() > 20
    np.testing.assert_allclose(res.velocity[after][:, driven, 0], 0.0, atol=1e-12)
    np.testing.assert_allclose(x[after], 0.0, atol=1e-12)


@pytest.mark.parametrize("kwargs, message", [
    ({"kind": "Q"}, "kind must be one of"),
    ({"amplitude": 0.0}, "amplitude"),
    ({"amplitude": -1e-3}, "amplitude"),
    ({"period": 5e-6}, "period must be at least 10 dt"),
    ({"duration": 0.0}, "duration"),
])
def test_bad_pulse_arguments(chains, kwargs, message):
    with pytest.raises(ValueError, match=message):
        jw.pulse(chains, **kwargs)
