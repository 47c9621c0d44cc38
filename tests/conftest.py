"""Shared scenes for the tests (small, deterministic, built in numpy)."""

import numpy as np
import pytest

import jaxwave as jw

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


@pytest.fixture
def material():
    return jw.Material(**LL)


@pytest.fixture
def lammps():
    """The ``lammps`` class of the PyPI module (skips the test without it)."""
    import importlib.util
    import sys
    from pathlib import Path
    if importlib.util.find_spec("lammps") is None:
        pytest.skip("lammps is not installed")
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))
    from validate_lammps import load_lammps
    return load_lammps()
