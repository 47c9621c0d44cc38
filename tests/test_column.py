"""The preparation protocol's pieces: the lattice bed and the piston layer (paper §2.1)."""

import numpy as np
import pytest

from jaxwave.column import lattice_bed, piston_layer


def test_lattice_bed_is_reproducible_and_follows_the_paper(tmp_path):
    a = lattice_bed(height=0.3, seed=7)
    b = lattice_bed(height=0.3, seed=7)
    c = lattice_bed(height=0.3, seed=8)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a[2], c[2])
    pos, vel, rad = a
    assert rad.min() >= 0.01 and rad.max() <= 0.015
    assert np.linalg.norm(vel, axis=1).max() <= 1.0
    layers = np.unique(np.round(pos[:, 1], 9))
    np.testing.assert_allclose(np.diff(layers), 1.01 * 0.03, rtol=1e-12)
    # N fills a 0.3 m bed at packing fraction 0.64.
    volume = np.sum(4 / 3 * np.pi * rad**3)
    assert volume / (0.15**2 * 0.3) == pytest.approx(0.64, rel=0.03)
    mono = lattice_bed(height=0.3, radii="mono")[2]
    assert np.all(mono == 0.015)
    bi = lattice_bed(height=0.3, radii="bi", fraction=0.3)[2]
    assert set(np.unique(bi)) == {0.01, 0.015} and np.mean(bi == 0.01) == pytest.approx(0.3, abs=0.08)
    with pytest.raises(ValueError, match="radii must be 'uniform', 'mono' or 'bi'"):
        lattice_bed(radii="gaussian")


def test_piston_is_one_dense_layer_of_quarter_radius_spheres():
    layer, rp = piston_layer(1.0, 0.01, 0.15)
    assert np.all(rp == 0.0025) and len(rp) == 30 * 30
    assert np.all(layer[:, 1] == 1.0 + 0.0025 + 1e-4)
    xs = np.unique(layer[:, 0])
    np.testing.assert_allclose(np.diff(xs), 0.005, rtol=1e-12)
