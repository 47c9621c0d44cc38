"""Column preparation (paper §2.1) on a short column, resume, shipped seeds."""

import numpy as np
import pytest

import jaxwave as jw
from jaxwave.column import REST_FORCE
from jaxwave.prepare import compression_schedule


@pytest.fixture(scope="module")
def prepared():
    return jw.prepare_column(1000.0, height=0.06, progress=False)


@pytest.mark.slow
def test_short_column_is_at_rest_at_its_pressure(prepared):
    c = prepared
    assert c.confining_pressure == 1000.0
    assert c.wall_pressure == pytest.approx(1000.0, rel=0.05)
    assert c.piston_pressure == pytest.approx(1000.0, rel=0.05)
    assert c.residual_force < REST_FORCE
    assert 0.55 < c.packing_fraction < 0.67            # a short column: the wall and piston loosen it
    assert 3.5 < c.coordination < 7.0
    assert set(np.unique(c.group)) == {0, 1}
    piston = c.group == 1
    np.testing.assert_allclose(c.radius[piston], 0.01 / 4)


@pytest.mark.slow
def test_recompressing_a_column_lowers_its_pressure(prepared):
    low = jw.prepare_column(300.0, start=prepared, progress=False)
    assert low.wall_pressure == pytest.approx(300.0, rel=0.05)
    assert low.piston_pressure == pytest.approx(300.0, rel=0.05)
    assert low.n_particles == prepared.n_particles
    assert low.bed_height > prepared.bed_height        # unloaded: the bed expands a little


def _checkpoint_state(path):
    with np.load(path) as f:
        return {k: f[k] for k in ("stage", "segment", "position", "velocity", "radius", "group")}


@pytest.mark.slow
def test_an_interrupted_recompression_resumes_to_the_same_column(chains, tmp_path):
    """The Hertz chains re-compressed from 1 kPa to 300 Pa (two FIRE
    segments): interrupted after the first segment and resumed, or run
    straight through, the same column bit for bit."""
    options = dict(start=chains, progress=False)
    straight = jw.prepare_column(300.0, checkpoint=tmp_path / "straight.npz", **options)
    with pytest.raises(jw.PreparationInterrupted):
        jw.prepare_column(300.0, checkpoint=tmp_path / "resumed.npz", max_segments=1, **options)
    resumed = jw.prepare_column(300.0, checkpoint=tmp_path / "resumed.npz", **options)
    assert straight.wall_pressure == pytest.approx(300.0, rel=0.05)
    for key in ("position", "radius", "group"):
        np.testing.assert_array_equal(getattr(resumed, key), getattr(straight, key), err_msg=key)
    a, b = _checkpoint_state(tmp_path / "straight.npz"), _checkpoint_state(tmp_path / "resumed.npz")
    for key in a:
        np.testing.assert_array_equal(b[key], a[key], err_msg=key)


@pytest.mark.slow
def test_an_interrupted_preparation_resumes_to_the_same_state(tmp_path):
    """Interrupted twice (once in each stage) and resumed, or run straight
    through: the same segments from the same saved states, bit for bit."""
    kwargs = dict(height=0.06, progress=False)
    for name, budgets in [("straight", [9]), ("resumed", [2, 4, 3])]:
        for budget in budgets:
            with pytest.raises(jw.PreparationInterrupted):
                jw.prepare_column(1000.0, checkpoint=tmp_path / f"{name}.npz", max_segments=budget, **kwargs)
    straight, resumed = _checkpoint_state(tmp_path / "straight.npz"), _checkpoint_state(tmp_path / "resumed.npz")
    assert str(straight["stage"]) == "compress" and int(straight["segment"]) == 9
    for key in straight:
        np.testing.assert_array_equal(resumed[key], straight[key], err_msg=key)
    with pytest.raises(ValueError, match="other arguments"):
        jw.prepare_column(100.0, checkpoint=tmp_path / "straight.npz", **kwargs)


def test_compression_schedule_and_bad_pressure():
    assert compression_schedule(5e4, 100.0) == [5e4, 5e3, 500.0, 100.0]
    assert compression_schedule(5e4, 5e4) == [5e4]
    assert compression_schedule(1e3, 1e4) == [1e4]
    with pytest.raises(ValueError, match="pressure must be in"):
        jw.prepare_column(0.0)
    with pytest.raises(ValueError, match="radii must be"):
        jw.prepare_column(100.0, radii="gaussian")


@pytest.mark.parametrize("name", ["seed-0.1Pa", "seed-100Pa", "seed-1000Pa", "seed-10000Pa", "seed-50000Pa"])
def test_shipped_seed_columns(name):
    if name not in jw.shipped_columns():
        pytest.fail(f"{name} is not shipped")
    c = jw.load_column(name)
    p = c.confining_pressure
    assert name == f"seed-{p:g}Pa"
    assert c.wall_pressure == pytest.approx(p, rel=0.05) and c.piston_pressure == pytest.approx(p, rel=0.05)
    assert 0.60 < c.packing_fraction < 0.67
    assert 1.7 < c.bed_height < 1.95
    assert c.n_grains > 2500 and (c.group == 1).sum() == 900
    assert c.residual_force < REST_FORCE


def test_unknown_column_name_is_a_clear_error():
    with pytest.raises(ValueError, match="not a shipped name"):
        jw.load_column("seed-7Pa")
