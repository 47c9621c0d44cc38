"""Shared scenes and columns for the tests (small, deterministic, built in numpy)."""

import dataclasses

import numpy as np
import pytest

import jaxwave as jw
from jaxwave.column import chain_column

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
    """The top ``depth`` m of seed-1000Pa (grains and piston), lowered onto
    the wall: about 420 grains, not at rest at its bottom (which does not
    matter for derivatives of the simulator)."""
    c = jw.load_column("seed-1000Pa")
    keep = (c.group == 1) | (c.position[:, 1] > c.bed_height - depth)
    grains = keep & (c.group == 0)
    shift = (c.position[grains, 1] - c.radius[grains]).min()
    return dataclasses.replace(c, position=c.position[keep] - np.array([0.0, shift, 0.0]),
                               radius=c.radius[keep], group=c.group[keep], bed_height=float(c.bed_height - shift))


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
