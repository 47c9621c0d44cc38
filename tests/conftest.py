"""Shared scenes and columns for the tests (small, deterministic, built in numpy)."""

import numpy as np
import pytest

import jaxwave as jw
from jaxwave.column import chain_column, top_of
from jaxwave.engine.build import clear_caches

LL = dict(youngs_modulus=2.1e10, poisson_ratio=0.25, density=3200.0)


def jittered_lattice(shape=(5, 8, 5), spacing=0.024, radius_range=(0.0115, 0.0122), jitter=5e-5,
                     lift=0.0, seed=0):
    """Polydisperse spheres on a jittered cubic lattice: neighbours overlap by
    at most ~2 * (r_max + jitter) - spacing (small, well inside Hertz)."""
    rng = np.random.default_rng(seed)
    axes = [(np.arange(k) + 0.5) * spacing for k in shape]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    grid += rng.uniform(-jitter, jitter, grid.shape)
    grid[:, 1] += lift
    radius = rng.uniform(*radius_range, len(grid))
    return grid, radius


def top_of_seed(depth=0.25):
    """The top ``depth`` m of seed-1000Pa lowered onto the wall (about 420
    grains; :func:`jaxwave.column.top_of`)."""
    return top_of(jw.load_column("seed-1000Pa"), depth)


def assert_e_over_rho_scaling_and_difference(f, material, h=1e-5, rel=1e-4):
    """``f(material)``'s forward-mode derivative in (ln E, ln rho): positive in
    ln E, opposite in ln rho (only E / rho sets a speed) and equal to a central
    difference of step ``h`` to ``rel``."""
    import dataclasses

    import jax
    import jax.numpy as jnp

    from jaxwave.slopes import forward_gradient

    def of_logs(z):
        return f(dataclasses.replace(material, youngs_modulus=jnp.exp(z[0]), density=jnp.exp(z[1])))

    z = jnp.log(jnp.asarray([material.youngs_modulus, material.density]))
    grad = np.asarray(jax.jit(jax.grad(forward_gradient(of_logs)))(z))
    assert grad[0] > 0
    assert grad[0] == pytest.approx(-grad[1], rel=1e-9)
    forward = jax.jit(of_logs)
    difference = float(forward(z + jnp.asarray([h, 0.0])) - forward(z - jnp.asarray([h, 0.0]))) / (2 * h)
    assert grad[0] == pytest.approx(difference, rel=rel)


@pytest.fixture(scope="module", autouse=True)
def fresh_compilations():
    """Each test module compiles afresh: one session compiles too many programs
    for the process's memory mappings otherwise (:func:`jaxwave.engine.build.clear_caches`)."""
    yield
    clear_caches()


@pytest.fixture
def material():
    return jw.Material(**LL)


@pytest.fixture(scope="session")
def chains():
    """9 force-balanced Hertz chains of 60 grains at P_c = 1 kPa (549 particles)."""
    return chain_column(1000.0, n_layers=60)


@pytest.fixture(scope="session")
def seed_top():
    """:func:`top_of_seed` with its default depth, built once."""
    return top_of_seed()


def unmeasured_column(n_layers=60, radius=0.01):
    """A column of 3 x 3 touching vertical chains under piston spheres, built
    in numpy with no run (pressures unmeasured, NaN): for input checks."""
    across = (np.arange(3) + 0.5) * 2.2 * radius
    xs, zs = (v.reshape(-1) for v in np.meshgrid(across, across, indexing="ij"))
    y = radius + 2 * radius * np.arange(n_layers)
    grains = np.stack([np.repeat(xs, n_layers), np.tile(y, 9), np.repeat(zs, n_layers)], -1)
    piston = np.stack([xs, np.full(9, y[-1] + 1.25 * radius), zs], -1)
    nan = float("nan")
    return jw.Column(position=np.concatenate([grains, piston]), radius=np.r_[np.full(len(grains), radius),
                     np.full(9, radius / 4)], group=np.r_[np.zeros(len(grains), int), np.ones(9, int)],
                     width=6.6 * radius, confining_pressure=1000.0, wall_pressure=nan, piston_pressure=nan,
                     packing_fraction=nan, bed_height=float(y[-1] + radius), coordination=nan, residual_force=nan,
                     material=jw.Material(**LL), seed=0)


@pytest.fixture
def no_runs(monkeypatch):
    """Any pulse or run started by the code under test fails the test."""
    import importlib

    def refuse(*args, **kwargs):
        raise AssertionError("a pulse ran before the input was checked")
    for module, name in (("jaxwave.pulse", "run"), ("jaxwave.pulse", "run_batch"), ("jaxwave.sweep", "pulses")):
        monkeypatch.setattr(importlib.import_module(module), name, refuse)


@pytest.fixture
def lammps():
    """The ``lammps`` class of the PyPI module (skips the test without it)."""
    import importlib.util
    if importlib.util.find_spec("lammps") is None:
        pytest.skip("lammps is not installed")
    from jaxwave.lammps import load_lammps
    return load_lammps()


class FakePulse:
    """What a sweep reads from a pulse result, without a run."""

    def __init__(self, kind, amplitude):
        self.kind, self.amplitude = kind, amplitude

    def summary(self):
        return dict(kind=self.kind, amplitude=self.amplitude, confining_pressure=1000.0, wave_speed=100.0,
                    wave_speed_fit=101.0 + self.amplitude, induced_pressure=1.0, induced_pressure_piston=2.0,
                    stable_pressure=1001.0, n_particles=549, n_steps=1000, wall_seconds=0.1)

    def arrival_times(self):
        return np.linspace(1e-4, 2e-3, 25) * (1 + self.amplitude)
