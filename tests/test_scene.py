"""Bad input is a clear ValueError raised before anything compiles."""

import numpy as np
import pytest

import jaxwave as jw


def _ok():
    return dict(position=np.array([[0.0, 0.05, 0.0], [0.0, 0.08, 0.0]]), radius=np.array([0.01, 0.01]))


@pytest.mark.parametrize("changes, words", [
    (dict(radius=np.array([0.01, -0.01])), "radius must be > 0"),
    (dict(radius=np.array([0.01, 0.01, 0.01])), r"radius must have shape \(2,\)"),
    (dict(velocity=np.zeros((3, 3))), r"velocity must have shape \(2, 3\)"),
    (dict(position=np.zeros((2, 2))), r"position must have shape \(N, 3\)"),
    (dict(position=np.array([[0.0, np.nan, 0.0], [0.0, 0.08, 0.0]])), "position must be finite"),
    (dict(group=np.array([0, 1])), r"group ids must be in \[0, 0\]"),
    (dict(position=np.array([[0.0, 0.05, 0.0], [0.0, 0.069, 0.0]])), "Hertz contact holds for overlap/R_eff <= 0.1"),
    (dict(wall=True, position=np.array([[0.0, -0.05, 0.0], [0.0, 0.08, 0.0]])), "must start above y = 0"),
    (dict(lateral_width=0.03), "lateral_width must be at least 3 max diameters"),
    (dict(gravity=-9.81), "gravity must be >= 0"),
    (dict(background_damping=-1.0), "background_damping must be >= 0"),
])
def test_bad_scene_is_a_clear_error(changes, words):
    with pytest.raises(ValueError, match=words):
        jw.Scene(**{**_ok(), **changes})


def test_bad_groups_are_clear_errors():
    with pytest.raises(ValueError, match="axes must be a non-empty subset of 'xyz'"):
        jw.Kinematic(lambda t: t, axes="w")
    with pytest.raises(ValueError, match="rigid Kinematic group must prescribe axes='xyz'"):
        jw.Kinematic(lambda t: t, axes="x", rigid=True)
    with pytest.raises(ValueError, match="group 1 \\(Slab\\) has no members"):
        jw.Scene(**_ok(), groups=(jw.Slab(-1.0),))
    with pytest.raises(ValueError, match="Slab mass must be > 0"):
        jw.Slab(-1.0, mass=0.0)


def test_bad_run_arguments_are_clear_errors(monkeypatch):
    mat = jw.Material(2.1e10, 0.25, 3200.0)
    scene = jw.Scene(**_ok())
    import jaxwave.engine.runs as sim
    monkeypatch.setattr(sim, "make_engine", lambda *a, **k: pytest.fail("compiled before validating"))
    t_c = float(jw.hertz_collision_time(mat, 0.02, 1.0))
    with pytest.raises(ValueError, match=r"dt must be <= t_c/10 = .* got"):
        jw.run(scene, mat, t_c / 5, 10)
    with pytest.raises(ValueError, match="dt must be > 0"):
        jw.run(scene, mat, -1e-6, 10)
    with pytest.raises(ValueError, match="must be a multiple of record_every"):
        jw.run(scene, mat, 1e-6, 10, record_every=4)
    with pytest.raises(ValueError, match="precision must be one of"):
        jw.run(scene, mat, 1e-6, 10, precision="f16")
    with pytest.raises(ValueError, match="n_steps must be a non-negative integer"):
        jw.run(scene, mat, 1e-6, 10.5)


def test_timestep_check_uses_the_impact_speed_and_smallest_grain():
    mat = jw.Material(2.1e10, 0.25, 3200.0)
    scene = jw.Scene(**_ok())
    t_c = jw.check_timestep(scene, mat, 1e-7, impact_speed=1500.0)
    assert t_c == pytest.approx(float(jw.hertz_collision_time(mat, 0.02, 1500.0)), rel=1e-12)
    with pytest.raises(ValueError, match="at 1.5e\\+03 m/s"):
        jw.check_timestep(scene, mat, 1e-5, impact_speed=1500.0)
