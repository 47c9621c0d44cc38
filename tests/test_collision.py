"""Binary collisions against analytic Hertz contact (paper eq. 1)."""

import numpy as np
import pytest

import jaxwave as jw
from jaxwave.demo import contact_duration

R = 0.01


def _head_on(material, v0, n_tc=1.4, steps_per_tc=400):
    t_c = float(jw.hertz_collision_time(material, 2 * R, v0))
    dt = t_c / steps_per_tc
    gap0 = 0.05 * v0 * t_c
    pos = np.array([[0.0, 0.0, 0.0], [2 * R + gap0, 0.0, 0.0]])
    vel = np.array([[v0 / 2, 0, 0], [-v0 / 2, 0, 0]])
    n = int(n_tc * steps_per_tc)
    res = jw.run(jw.Scene(pos, np.full(2, R), vel), material, dt, n, trajectory=True)
    gap = res.position[:, 1, 0] - res.position[:, 0, 0] - 2 * R
    rel_out = res.velocity[-1, 1, 0] - res.velocity[-1, 0, 0]
    return t_c, contact_duration(res.time, gap), rel_out / v0, res


@pytest.mark.parametrize("v0", [0.1, 1.0, 10.0])
def test_head_on_contact_duration_is_eq1_and_elastic(material, v0):
    t_c, duration, e, res = _head_on(material, v0)
    assert duration == pytest.approx(t_c, rel=0.01)
    assert e >= 0.999
    # Energy: the only loss is Verlet's O(dt^2) wobble during contact.
    te = res.total_energy
    assert np.ptp(te) / te[0] < 1e-4


@pytest.mark.parametrize("model, e_req", [("coeff_restitution", 0.9), ("coeff_restitution", 0.5),
                                          ("tsuji", 0.8)])
def test_damped_restitution_matches_the_requested_one(model, e_req):
    mat = jw.Material(2.1e10, 0.25, 3200.0, damping=model, damping_coefficient=e_req)
    _, _, e, _ = _head_on(mat, 1.0, n_tc=1.6)
    assert e == pytest.approx(e_req, rel=0.02)


def test_sphere_dropped_on_the_wall_bounces_as_hertz_predicts(material):
    """Wall: R_eff = R, m_eff = m. Free fall from h, Hertz contact, back to h."""
    g, h = 9.81, 0.01
    v0 = np.sqrt(2 * g * h)
    m = material.density * 4 / 3 * np.pi * R**3
    e_eff = float(jw.effective_modulus(material))
    k = (4 / 3) * e_eff * np.sqrt(R)
    delta_max = (2.5 * m * v0**2 / (2 * k)) ** 0.4          # (15 m v^2 / (16 E sqrt R))^(2/5)
    duration = 2.94325 * delta_max / v0
    dt = duration / 400
    t_fall = np.sqrt(2 * h / g)
    n = int(round((2.2 * t_fall) / dt))
    scene = jw.Scene(np.array([[0.0, R + h, 0.0]]), np.array([R]), wall=True, gravity=g)
    res = jw.run(scene, material, dt, n, trajectory=True)
    y = res.position[:, 0, 1]
    gap = y - R
    assert contact_duration(res.time, gap) == pytest.approx(duration, rel=0.01)
    assert (R - y.min()) == pytest.approx(delta_max, rel=0.01)
    after = res.time > t_fall + duration
    assert y[after].max() - R == pytest.approx(h, rel=1e-3)


def _pair(v, gap):
    """Two grains of radius R, ``gap`` m apart along x, meeting head-on at ``v`` m/s each."""
    return jw.Scene(np.array([[0.0, 0.0, 0.0], [2 * R + gap, 0.0, 0.0]]), np.full(2, R),
                    np.array([[v, 0, 0], [-v, 0, 0]]))


@pytest.mark.parametrize("v, dt, impact_speed, source", [
    (1e4, 1e-6, None, "grains closing at 2e\\+04 m/s \\(twice the fastest initial grain speed\\) travel 0.02 m"),
    (2e4, 1e-6, None, "grains closing at 4e\\+04 m/s \\(twice the fastest initial grain speed\\) travel 0.04 m"),
    (1e4, 1e-5, 1.0, "grains closing at 2e\\+04 m/s \\(twice the fastest initial grain speed\\) travel 0.2 m")])
def test_grains_that_would_tunnel_are_refused_before_the_run(material, v, dt, impact_speed, source):
    with pytest.raises(ValueError, match=f"dt must be <= 0.5 R_min / v = .* s: {source} per step of .*, more than "
                                         "0.5 x the smallest radius 0.01 m, so they can pass through each other"):
        jw.run(_pair(v, 0.01), material, dt, 100, impact_speed=impact_speed)


def test_an_under_resolved_collision_is_reported_in_the_run_warnings(material):
    # impact_speed understated: 4.6 steps per collision at 100 m/s closing speed (eq. 1), overlap 0.3 R_eff.
    v, dt = 50.0, 1.05e-5
    t_c = float(jw.hertz_collision_time(material, 2 * R, 2 * v))
    res = jw.run(_pair(v, 6 * v * dt), material, dt, int(3 * t_c / dt), impact_speed=1.0)
    energy = res.kinetic_energy[-1] / res.kinetic_energy[0] - 1       # the grains leave faster than they came
    assert energy > 0.02
    text = " | ".join(res.warnings)
    assert "Hertz contact holds for overlaps below 0.1 R_eff" in text
    assert "under-resolved; reduce dt" in text
    assert "total energy drifted by" in text and "in a scene that conserves it" in text


def test_a_resolved_collision_has_no_warnings(material):
    v = 0.5
    dt = float(jw.hertz_collision_time(material, 2 * R, 2 * v)) / 50
    res = jw.run(_pair(v, 6 * v * dt), material, dt, 150)
    assert res.warnings == ()
    assert abs(res.kinetic_energy[-1] / res.kinetic_energy[0] - 1) < 1e-4


def test_a_grain_leaving_a_free_scene_sideways_is_flagged(material):
    scene = jw.Scene(np.array([[0.0, 0.1, 0.0], [0.05, 0.1, 0.0]]), np.full(2, R), np.array([[-30.0, 0, 0],
                                                                                             [0, 0, 0]]))
    assert scene.lateral_bounds == ((-0.2, 0.25), (-0.2, 0.2))
    with pytest.raises(jw.SimulationError, match=r"particle 0 left the domain at step 1667 .* x in \[-0.2, 0.25\] m "
                                                 r"and z in \[-0.2, 0.2\] m \(Scene.lateral_bounds\)"):
        jw.run(scene, material, 4e-6, 2000, 100)
