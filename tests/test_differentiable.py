"""Derivatives of the wave speed through whole pulse runs, against central
finite differences of the same simulator and the E/rho scaling law."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxwave as jw
from jaxwave.column import chain_column
from jaxwave.differentiable import arrival_times_fn, differentiable_pulse, wave_speed_fn
from jaxwave.slopes import forward_gradient
from jaxwave.engine.build import allocate_neighbors
from jaxwave.wavespeed import rise_times
from conftest import assert_e_over_rho_scaling_and_difference

FIELDS = ("youngs_modulus", "poisson_ratio", "density", "friction", "damping_coefficient")
OPTIONS = dict(duration=6e-4, n_bins=10, bins=(9, 6))


@pytest.fixture(scope="module")
def column(seed_top):
    return seed_top


def central_difference(f, material, name, h):
    value = getattr(material, name)
    up = f(dataclasses.replace(material, **{name: value * (1 + h)}))
    down = f(dataclasses.replace(material, **{name: value * (1 - h)}))
    return float((up - down) / (2 * h * value))


@pytest.fixture(scope="module")
def frictionless(column):
    f = wave_speed_fn(column, "P", 1e-4, **OPTIONS)
    return f, jax.jit(f), jax.jit(jax.grad(f))(column.material)


@pytest.mark.slow
def test_gradient_matches_finite_differences_frictionless(column, frictionless):
    f, forward, grad = frictionless
    material = column.material
    # in the pulse's second half the piston retreats 1e-4 m, far beyond the
    # 1e-6 m overlaps: its contacts open, and close again when it returns
    force = f.program.reference.piston_force
    assert force[0] > 0 and force.min() == 0.0 and force[-1] > 0
    for name in ("youngs_modulus", "poisson_ratio", "density"):
        exact = float(getattr(grad, name))
        assert np.isfinite(exact) and exact != 0.0
        assert central_difference(forward, material, name, 1e-4) == pytest.approx(exact, rel=1e-4), name


@pytest.fixture(scope="module")
def short_chains():
    """9 Hertz chains of 24 grains at 1 kPa: a short column keeps the
    reverse-mode program small (the members of tests/test_ensemble.py have
    its structure)."""
    return chain_column(1000.0, n_layers=24)


@pytest.fixture(scope="module")
def fitted_speed(short_chains):
    """The fitted P speed of a 1.5 ms, 1e-5 m pulse on :func:`short_chains`, traceable."""
    return wave_speed_fn(short_chains, "P", 1e-5, duration=1.5e-3, n_bins=8, bins="fit")


@pytest.mark.slow
def test_only_e_over_rho_matters(short_chains, fitted_speed):
    # Scaling E and rho together scales every force and mass alike: the
    # motion is unchanged, so d ln v / d ln E = -d ln v / d ln rho exactly.
    m = short_chains.material
    grad = jax.jit(jax.grad(fitted_speed))(m)
    assert float(grad.youngs_modulus) > 0
    assert float(grad.youngs_modulus) * m.youngs_modulus == pytest.approx(-float(grad.density) * m.density,
                                                                          rel=1e-9)


def test_forward_gradient_of_a_closed_form():
    def f(z):
        return jnp.sum(jnp.sin(z) * z**2) + z[0] * z[2]

    z = jnp.asarray([0.3, -1.2, 2.0])
    value, grad = jax.value_and_grad(forward_gradient(f))(z)
    exact = np.cos(z) * z**2 + 2 * z * np.sin(z) + np.asarray([z[2], 0.0, z[0]])
    assert float(value) == pytest.approx(float(f(z)), rel=1e-15)
    np.testing.assert_allclose(grad, exact, rtol=1e-13)


def test_forward_gradient_of_a_pulse_follows_the_scaling_law_and_finite_differences(short_chains, fitted_speed):
    # the pulse of the test above, derivatives in ln E and ln rho by forward mode
    m = short_chains.material

    assert_e_over_rho_scaling_and_difference(fitted_speed, m)


def test_fixed_bins_time_exactly_the_listed_bins_from_any_construction_material(short_chains):
    # "rise-fixed" over listed bins: a program built at 0.8 E gives, at E, the
    # speed of one built at E, and its arrivals are the rises through half the
    # peak energy of a forward pulse's bins at E (jaxwave.wavespeed.rise_times).
    column = short_chains
    m = column.material
    options = dict(duration=1.5e-3, n_bins=8, arrival="rise-fixed")
    bins = (7, 6, 5, 4)
    at_truth = wave_speed_fn(column, "P", 1e-5, bins=bins, **options)
    start = dataclasses.replace(m, youngs_modulus=0.8 * m.youngs_modulus)
    from_start = wave_speed_fn(column, "P", 1e-5, bins=bins, material=start, **options)
    times = np.asarray(from_start.program.arrival_times(m))
    speed = float(from_start.program.speed_of(jnp.asarray(times), bins))     # = from_start(m), from its run
    assert speed == pytest.approx(float(at_truth(m)), rel=1e-12)
    forward = jw.pulse(column, "P", 1e-5, duration=1.5e-3, n_bins=8, progress=False)
    rises = np.asarray(rise_times(forward.time, forward.bin_kinetic_energy))
    listed = np.isin(np.arange(1, 9), bins)
    np.testing.assert_allclose(times[listed], rises[listed], rtol=1e-6)
    assert np.all(np.isnan(times[~listed]))
    with pytest.raises(ValueError, match="fixed_bins is an option of"):
        differentiable_pulse(column, "P", 1e-5, arrival="rise", fixed_bins=bins, duration=1.5e-3, n_bins=8)
    with pytest.raises(ValueError, match=r"fixed_bins must be bin numbers in 1\.\.8"):
        differentiable_pulse(column, "P", 1e-5, arrival="rise-fixed", fixed_bins=(9, 4), duration=1.5e-3, n_bins=8)
    with pytest.raises(ValueError, match=r"fixed_bins \[1, 2\] have no rise"):
        differentiable_pulse(column, "P", 1e-5, arrival="rise-fixed", fixed_bins=(1, 2, 7), duration=2e-4, n_bins=8)


@pytest.mark.slow
def test_drive_derivatives_and_jvp(column, frictionless):
    f, forward, grad = frictionless
    m = column.material
    amplitude, frequency = 1e-4, 1 / 42e-6
    d_amplitude = float(jax.grad(lambda a: f(m, amplitude=a))(amplitude))
    d_frequency = float(jax.grad(lambda q: f(m, frequency=q))(frequency))
    fd_amplitude = float(forward(m, amplitude=amplitude * (1 + 1e-4)) - forward(m, amplitude=amplitude * (1 - 1e-4))) \
        / (2e-4 * amplitude)
    fd_frequency = float(forward(m, frequency=frequency * (1 + 1e-4)) - forward(m, frequency=frequency * (1 - 1e-4))) \
        / (2e-4 * frequency)
    assert d_amplitude == pytest.approx(fd_amplitude, rel=1e-4)
    assert d_frequency == pytest.approx(fd_frequency, rel=1e-4)
    # forward mode along a tangent equals the gradient's projection
    tangent = jax.tree_util.tree_map(jnp.zeros_like, m.astype(jnp.float64))
    tangent = dataclasses.replace(tangent, youngs_modulus=jnp.asarray(1e9), density=jnp.asarray(10.0))
    _, along = jax.jvp(f, (m.astype(jnp.float64),), (tangent,))
    assert float(along) == pytest.approx(1e9 * float(grad.youngs_modulus) + 10.0 * float(grad.density), rel=1e-9)


@pytest.mark.slow
def test_gradient_matches_finite_differences_with_friction_and_damping(column):
    # Mindlin's stick-slip switch and the dashpot (eta ~ delta^(1/4) as a
    # contact opens) make the speed only piecewise smooth in the parameters:
    # central differences converge to the derivative as h -> 0 (measured
    # relative errors 0.1-3 % at h = 1e-4, 0.06-1 % at 1e-5, at most 2.5e-4 at
    # 1e-6 and 1e-4 at 1e-7; round-off takes over at 1e-8). Both of the two
    # smallest steps must agree, each to 5e-4.
    material = jw.Material(2.1e10, 0.25, 3200.0, friction=0.5, damping="coeff_restitution",
                           damping_coefficient=0.9)
    f = jax.jit(wave_speed_fn(column, "P", 1e-4, material=material, **OPTIONS))
    grad = jax.jit(jax.grad(f))(material)
    for name in FIELDS:
        exact = float(getattr(grad, name))
        assert np.isfinite(exact) and exact != 0.0, name
        for h in (1e-6, 1e-7):
            assert central_difference(f, material, name, h) == pytest.approx(exact, rel=5e-4), (name, h)


@pytest.mark.slow
def test_arrival_times_are_differentiable_and_failed_runs_are_nan(column):
    f = arrival_times_fn(column, "P", 1e-4, duration=6e-4, n_bins=10)
    m = column.material
    t = np.asarray(f(m))
    reached = ~np.isnan(t)
    assert reached.sum() >= 4
    np.testing.assert_allclose(t[reached], f.program.reference.arrival_times("soft")[reached], rtol=1e-12)
    jac = np.asarray(jax.jacfwd(lambda e: f(dataclasses.replace(m, youngs_modulus=e)))(m.youngs_modulus))
    assert np.all(np.isfinite(jac[reached])) and np.all(jac[reached][:-1] < 0)   # stiffer: earlier
    # rows too narrow for the packing overflow: the result is NaN, not a number
    program = f.program
    narrow = allocate_neighbors(program.engine, program.particles.reference, program.particles.radius, capacity=2)
    assert np.isnan(np.asarray(dataclasses.replace(program, rows=narrow).arrival_times(m))).all()


@pytest.mark.slow
def test_gradient_on_a_seed_column_matches_finite_differences():
    # 1 mm P pulse on seed-1000Pa (3980 particles, 2000 steps), speed fitted
    # over the reached bins. The soft arrivals of weak, double-peaked bins
    # curve sharply, so the step is h = 1e-6 (examples/gradient_check.py:
    # at h = 1e-4 one bin is off by 87 %, at 1e-6 all agree to 2e-5).
    column = jw.load_column("seed-1000Pa")
    f = jax.jit(wave_speed_fn(column, "P", 1e-3, duration=2e-3, bins="fit"))
    grad = jax.jit(jax.grad(f))(column.material)
    for name in ("youngs_modulus", "poisson_ratio"):
        exact = float(getattr(grad, name))
        assert np.isfinite(exact) and exact != 0.0
        assert central_difference(f, column.material, name, 1e-6) == pytest.approx(exact, rel=1e-4), name


def _elasticity(f, material, step=1e-2):
    """(exact, central-difference at ``step``) d ln v / d ln E of the speed ``f``."""
    e = material.youngs_modulus
    v = float(f(material))
    exact = float(jax.grad(f)(material).youngs_modulus) * e / v
    up, down = (float(f(dataclasses.replace(material, youngs_modulus=e * (1 + s)))) for s in (step, -step))
    return exact, (up - down) / (2 * step * v)


@pytest.mark.slow
def test_fixed_bin_rises_give_derivatives_that_follow_the_trend_where_soft_peaks_do_not():
    # 1 mm P pulses on the tops (0.25 m) of the four 1 kPa packings. The
    # large-step (1 %) central difference sees the trend of the speed in E,
    # not its wiggles. With soft peaks, packing 0's exact derivative is 38 %
    # below it (measured: 0.456 against 0.738). Timed by the rise through half
    # each bin's peak energy over the bins the forward run reached, packings
    # 0, 1 and 3 follow it to 1.4 % (packing 2 to 18 %), and the ensemble
    # mean to 3.1 % (0.516 against 0.533).
    from jaxwave.column import top_of
    members = [top_of(c, 0.25) for c in jw.load_ensemble("seed-1000Pa", 4)]
    material = members[0].material
    options = dict(duration=6e-4, n_bins=10, bins="fit")
    exact, trend = _elasticity(wave_speed_fn(members[0], "P", 1e-3, arrival="soft", **options), material)
    assert abs(exact / trend - 1) > 0.2
    ensemble = wave_speed_fn(members, "P", 1e-3, arrival="rise-fixed", **options)
    exact, trend = _elasticity(ensemble, material)
    assert exact == pytest.approx(trend, rel=0.05)
    exact, trend = _elasticity(lambda m: ensemble.programs[0].wave_speed(m, bins="fit"), material)
    assert exact == pytest.approx(trend, rel=0.03)
