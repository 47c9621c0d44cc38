"""Bin conventions (Eulerian, Lagrangian) and the control-subtracted pulse."""

import dataclasses

import numpy as np
import pytest

import jaxwave as jw
from jaxwave.column import chain_column
from jaxwave.pulse_drive import pulse_scene
from jaxwave.engine.observers import BinSpec


@pytest.mark.parametrize("binning", ["eulerian", "lagrangian"])
def test_a_grain_crossing_a_bin_edge_is_counted_where_each_convention_says(material, binning):
    """y(t) = 0.1525 m + 100 m/s t crosses the edge y = 0.2 m of 0.1 m bins at
    t = 0.475 ms: Eulerian bins follow its centre, Lagrangian ones keep bin 2."""
    scene = jw.Scene(np.array([[0.0, 0.1525, 0.0], [1.0, 0.05, 0.0]]), np.full(2, 0.01),
                     velocity=np.array([[0.0, 100.0, 0.0], [0.0, 0.0, 0.0]]))
    bins = BinSpec(4, 0.4, np.array([True, False]), binning)
    res = jw.run(scene, material, 1e-6, 1000, 100, bins=bins, impact_speed=1.0)
    centre = 0.1525 + 100.0 * res.time
    expected = np.floor(centre / 0.1).astype(int) if binning == "eulerian" else np.full(len(res.time), 1)
    assert set(expected) == ({1, 2} if binning == "eulerian" else {1})
    np.testing.assert_array_equal(np.argmax(res.bins.tke, 1), expected)
    mass = 3200.0 * 4 / 3 * np.pi * 0.01**3
    np.testing.assert_allclose(res.bins.tke.sum(1), 0.5 * mass * 100.0**2, rtol=1e-12)
    # the bin's momentum: m v along y, in the same bin
    np.testing.assert_array_equal(np.argmax(res.bins.momentum[..., 1], 1), expected)
    np.testing.assert_allclose(res.bins.momentum.sum(1), np.outer(np.ones(len(res.time)), [0.0, mass * 100.0, 0.0]),
                               rtol=1e-12, atol=0)


@pytest.fixture(scope="module")
def restless():
    """Hertz chains whose grains are shifted by up to 1e-8 m: forces are out
    of balance, so the undriven column moves by itself."""
    chains = chain_column(1000.0, n_layers=12)
    grains = chains.group == 0
    shift = np.where(grains, np.random.default_rng(0).uniform(-1e-8, 1e-8, len(grains)), 0.0)
    return dataclasses.replace(chains, position=chains.position + np.outer(shift, [0.0, 1.0, 0.0]))


@pytest.mark.slow
def test_subtract_control_measures_the_pulse_minus_the_undriven_column(restless):
    """The bins of ``subtract_control`` equal those of v - v_control per grain
    from two separate runs' trajectories (binned here, in numpy)."""
    amplitude, duration, n_bins = 1e-7, 3e-4, 6
    res = jw.pulse(restless, "P", amplitude, duration=duration, n_bins=n_bins, subtract_control=True)
    runs = [jw.run(pulse_scene(restless, "P", a), restless.material, 1e-6, 300, 4, trajectory=True)
            for a in (amplitude, 0.0)]
    grains = restless.group == 0
    mass = restless.material.density * 4 / 3 * np.pi * restless.radius[grains] ** 3
    dv = runs[0].velocity[:, grains] - runs[1].velocity[:, grains]
    width = restless.bed_height / n_bins
    index = np.clip(np.floor(runs[0].position[:, grains, 1] / width), 0, n_bins - 1).astype(int)
    expected = np.stack([np.bincount(i, 0.5 * mass * np.sum(v**2, -1), n_bins) for i, v in zip(index, dv)])
    scale = expected.max()
    np.testing.assert_allclose(res.bins.tke, expected, rtol=0, atol=1e-9 * scale)
    momentum = np.stack([[np.bincount(i, mass * v[:, axis], n_bins) for axis in range(3)] for i, v in zip(index, dv)])
    np.testing.assert_allclose(res.bins.momentum, momentum.transpose(0, 2, 1), rtol=0,
                               atol=1e-9 * np.abs(momentum).max())
    control_ke = 0.5 * np.sum(mass * np.sum(runs[1].velocity[:, grains] ** 2, -1), -1)
    assert control_ke.max() > 0.1 * scale            # the column's own motion is not negligible here
