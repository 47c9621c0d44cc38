"""The same P pulse in LAMMPS and in jaxwave (jaxwave.lammps, an independent code as the reference)."""

import importlib.util

import numpy as np
import pytest

from jaxwave.column import chain_column
from jaxwave.lammps import compare
from jaxwave.io import load_column

pytestmark = [pytest.mark.slow, pytest.mark.lammps,
              pytest.mark.skipif(importlib.util.find_spec("lammps") is None, reason="lammps is not installed")]


@pytest.mark.parametrize("friction", [0.0, 0.5])
def test_chain_column_pulse_matches_lammps(friction):
    r = compare(chain_column(1000.0, n_layers=60), 1e-5, 42e-6, 2e-3, friction=friction)
    reached = np.isfinite(r["arrival_lammps"])
    assert reached.sum() >= 6
    np.testing.assert_array_equal(np.isfinite(r["arrival_jaxwave"]), reached)
    np.testing.assert_allclose(r["arrival_jaxwave"][reached], r["arrival_lammps"][reached], rtol=1e-3)
    np.testing.assert_allclose(r["peak_ke_jaxwave"], r["peak_ke_lammps"], rtol=1e-4)
    assert r["fit_jaxwave"] == pytest.approx(r["fit_lammps"], rel=1e-3)


@pytest.mark.parametrize("friction", [0.0, 0.5])
def test_damped_pulse_bed_energy_matches_lammps(friction):
    """Viscoelastic damping (eta_n0 = 3e6 1/(m s)), frictionless and Mindlin,
    on a packed seed column: the piston's spheres (LAMMPS ``fix move``) bring
    their own mass to the dashpots' m_eff in both codes."""
    r = compare(load_column("seed-1000Pa"), 1e-3, 42e-6, 1e-3, friction=friction, damping=3e6)
    assert len(r["time"]) == 251
    assert r["bed_ke_error"] < 1e-3
