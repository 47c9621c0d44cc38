"""Arrival times and wave speeds on synthetic per-bin kinetic energy."""

import jax
import numpy as np
import pytest

from jaxwave.wavespeed import arrival_times, speed_between, speed_fit


def synthetic_field(speed=180.0, height=1.8, n_bins=25, dt=4e-6, n=3000, width=60e-6):
    """Gaussian KE pulses travelling from the piston (top) to the wall at
    ``speed``, each peak on a record (arrival times on the time grid)."""
    time = np.arange(n) * dt
    centre = (np.arange(n_bins) + 0.5) * height / n_bins
    arrival = np.round((height - centre) / speed / dt) * dt + 20 * dt
    energy = np.exp(-0.5 * ((time[:, None] - arrival[None]) / width) ** 2) * (1 + 0.1 * np.arange(n_bins))
    return time, energy, arrival


def test_peak_and_soft_arrivals_recover_synthetic_times():
    time, energy, arrival = synthetic_field()
    np.testing.assert_allclose(arrival_times(time, energy, "peak"), arrival, rtol=0, atol=1e-15)
    # a symmetric peak sampled symmetrically: the soft centroid is the peak
    np.testing.assert_allclose(arrival_times(time, energy, "soft"), arrival, rtol=0, atol=1e-12)


def test_wave_speed_from_bins_16_and_7_and_fit():
    height, n_bins, dt = 1.8, 25, 4e-6
    speed = 9 * (height / n_bins) / (125 * dt)         # nine bins in exactly 125 records
    time, energy, arrival = synthetic_field(speed=speed, height=height)
    arrivals = arrival_times(time, energy)
    assert float(speed_between(arrivals, height, (16, 7))) == pytest.approx(speed, rel=1e-12)
    # the rounded grid arrivals scatter around the line: the fit is within rounding of the speed
    assert float(speed_fit(arrivals, height)) == pytest.approx(speed, rel=1e-2)
    exact = (height - (np.arange(n_bins) + 0.5) * height / n_bins) / 200.0
    assert float(speed_fit(exact, height)) == pytest.approx(200.0, rel=1e-12)


def test_unreached_bins_are_nan():
    # Ten bins, hand-built: a front from the piston (bin 10) down to bin 5,
    # one record of 4 us per 5 records per bin; bin 4 peaks below 1e-3 of the
    # largest bin, bin 3 is still rising on the last record, bins 1-2 see nothing.
    time = np.arange(50) * 4e-6
    energy = np.zeros((50, 10))
    peaks = {9: 5, 8: 10, 7: 15, 6: 20, 5: 25, 4: 30}            # bin index: record of its peak
    for index, record in peaks.items():
        energy[:, index] = np.exp(-0.5 * ((np.arange(50) - record) / 1.5) ** 2)
    energy[:, 3] = 5e-4 * np.exp(-0.5 * ((np.arange(50) - 35) / 1.5) ** 2)
    energy[:, 2] = np.linspace(0.0, 0.5, 50)
    arrivals = np.asarray(arrival_times(time, energy))
    expected = np.full(10, np.nan)
    for index, record in peaks.items():
        expected[index] = time[record]
    np.testing.assert_array_equal(arrivals, expected)
    assert float(speed_between(arrivals, 1.0, (10, 5))) == pytest.approx(0.5 / (25 * 4e-6), rel=1e-12)
    assert np.isnan(float(speed_between(arrivals, 1.0, (10, 2))))


def test_soft_arrival_is_differentiable():
    time, energy, _ = synthetic_field()
    grad = jax.grad(lambda e: arrival_times(time, e, "soft")[12])(energy)
    assert np.isfinite(np.asarray(grad)).all() and np.abs(np.asarray(grad)).sum() > 0


def test_bad_arguments():
    time, energy, _ = synthetic_field()
    with pytest.raises(ValueError, match="method"):
        arrival_times(time, energy, "median")
    with pytest.raises(ValueError, match="numbered 1..25"):
        speed_between(arrival_times(time, energy), 1.8, (26, 7))


def test_speed_over_listed_bins_fits_only_those():
    import jax.numpy as jnp
    from jaxwave.wavespeed import speed_over
    height, n = 1.0, 10
    t = (n - 0.5 - np.arange(n)) * (height / n) / 200.0       # 200 m/s from the top down
    t[[0, 1]] = [5.0, 9.0]                                    # two bins far off the line
    assert float(speed_over(jnp.asarray(t), height, (3, 4, 5, 6, 7))) == pytest.approx(200.0, rel=1e-12)
    assert float(speed_over(jnp.asarray(t), height, (9, 3))) == pytest.approx(200.0, rel=1e-12)
    assert abs(float(speed_over(jnp.asarray(t), height, "fit")) - 200.0) > 1.0   # the off bins count
    with pytest.raises(ValueError, match="bins must be two or more different bin numbers in 1..10"):
        speed_over(jnp.asarray(t), height, (3, 3, 4))


def lobes(n_records, centre, scale, width=1.5):
    """A bin's velocity (n_records,): a precursor lobe at 0.3, the leading
    lobe at 0.8 (negative) and a larger trailing lobe at 1.0, times ``scale``,
    8 records apart, the leading one centred on record ``centre``."""
    r = np.arange(n_records)
    g = lambda c: np.exp(-0.5 * ((r - c) / width) ** 2)      # noqa: E731
    return scale * (0.3 * g(centre - 8) - 0.8 * g(centre) + 1.0 * g(centre + 8))


def test_momentum_arrival_is_the_leading_lobe_of_each_bin_from_the_top_down():
    # Ten bins; the front descends from bin 10, one bin per 10 records, with
    # bin 6's lobe between two records (60.5: its parabola's vertex there).
    # Bin 4's lobe comes before bin 5's: it and every bin below are not reached.
    dt = 1e-5
    time = np.arange(200) * dt
    velocity = np.zeros((200, 10))
    centres = {9: 20, 8: 30, 7: 40, 6: 50, 5: 60.5, 4: 70}          # bin index: its leading lobe's record
    for index, centre in centres.items():
        velocity[:, index] = lobes(200, centre, 10.0 ** -index)     # arrivals do not depend on a bin's scale
    velocity[:, 3] = lobes(200, 65, 1.0)
    velocity[:, 2] = lobes(200, 90, 1.0)
    arrivals = np.asarray(arrival_times(time, None, "momentum", velocity=velocity))
    expected = np.full(10, np.nan)
    for index, centre in centres.items():
        expected[index] = centre * dt
    np.testing.assert_allclose(arrivals, expected, rtol=0, atol=1e-4 * dt)
    assert np.isnan(arrivals[:4]).all()


def test_momentum_lobes_in_the_last_five_percent_or_below_half_the_largest_do_not_count():
    dt, n = 1e-5, 200
    time = np.arange(n) * dt
    late = lobes(n, 192, 1.0)                 # the leading lobe after 0.95 of the record
    early = lobes(n, 180, 1.0)
    quiet = np.zeros(n)                       # nothing moved
    velocity = np.stack([quiet, late, early], 1)
    arrivals = np.asarray(arrival_times(time, None, "momentum", velocity=velocity))
    assert arrivals[2] == pytest.approx(180 * dt, abs=1e-4 * dt)
    assert np.isnan(arrivals[:2]).all()
    # a leading lobe below half the trailing one's is skipped: the trailing one arrives
    r = np.arange(n)
    weak = 0.4 * np.exp(-0.5 * ((r - 50) / 1.5) ** 2) - np.exp(-0.5 * ((r - 60) / 1.5) ** 2)
    assert float(arrival_times(time, None, "momentum", velocity=weak[:, None])[0]) == pytest.approx(60 * dt, abs=1e-9)


def test_momentum_arrival_is_differentiable_and_needs_the_velocity():
    dt = 1e-5
    time = np.arange(100) * dt
    velocity = np.stack([lobes(100, 40.3, 1.0), lobes(100, 30.7, 1.0)], 1)
    grad = jax.grad(lambda v: arrival_times(time, None, "momentum", velocity=v)[0])(velocity)
    assert np.isfinite(np.asarray(grad)).all() and np.abs(np.asarray(grad)).sum() > 0
    with pytest.raises(ValueError, match='method="momentum" needs velocity'):
        arrival_times(time, velocity, "momentum")
