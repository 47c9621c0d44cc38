"""Velocity Verlet on whole scenes: conservation laws, drives, recovery, errors."""

import jax.numpy as jnp
import numpy as np
import pytest

import jaxwave as jw
from conftest import jittered_lattice


def _gas(seed=1, shape=(5, 8, 5), speed=0.1):
    pos, rad = jittered_lattice(shape=shape, seed=seed)
    vel = np.random.default_rng(seed).uniform(-speed, speed, pos.shape)
    return pos, rad, vel


def test_nve_energy_is_conserved(material):
    """200 polydisperse spheres (r 11.5-12.02 mm) with initial overlaps up to
    4e-6 m, random velocities up to 1 cm/s, frictionless and undamped,
    dt = 1e-6 s, 10,000 steps. Measured: drift (mean of the last tenth of
    the records minus the first tenth) 4.4e-8 of E; largest excursion
    (Verlet's bounded O(dt^2) wobble during contacts) 2.7e-6 of E."""
    pos, rad = jittered_lattice(radius_range=(0.0115, 0.01202), jitter=1e-6, seed=1)
    vel = np.random.default_rng(1).uniform(-0.01, 0.01, pos.shape)
    scene = jw.Scene(pos, rad, vel, lateral_width=0.12)
    res = jw.run(scene, material, 1e-6, 10_000, record_every=50)
    assert len(pos) == 200 and res.pair_energy[0] > 0
    te = res.total_energy
    tenth = len(te) // 10
    drift = abs(te[-tenth:].mean() - te[:tenth].mean()) / te[0]
    excursion = np.max(np.abs(te - te[0])) / te[0]
    assert drift <= 1e-6, drift
    assert excursion <= 1e-5, excursion
    # Energy really moved between kinetic and potential.
    assert np.ptp(res.pair_energy) > 1e-2 * te[0]


@pytest.mark.slow
def test_momentum_is_conserved_in_a_periodic_frictionless_scene(material):
    pos, rad, vel = _gas(seed=2, speed=0.5)
    scene = jw.Scene(pos, rad, vel, lateral_width=0.12)
    res = jw.run(scene, material, 1e-6, 2000, record_every=2000, trajectory=True)
    m = material.density * 4 / 3 * np.pi * rad**3
    p = np.einsum("n,tnd->td", m, res.velocity)
    scale = np.sum(m[:, None] * np.abs(vel))
    np.testing.assert_allclose(p[-1], p[0], atol=1e-12 * scale)


def test_frictionless_scene_compiles_no_rotation_or_history(material):
    pos, rad, vel = _gas()
    res = jw.run(jw.Scene(pos, rad, vel, lateral_width=0.12), material, 1e-6, 10)
    st = res.state
    assert st.rotation is None and st.contacts.history is None
    assert st.contacts.wall_history is None and st.contacts.body_history is None
    assert np.all(res.rotational_energy == 0)


@pytest.mark.slow
def test_tiny_neighbour_capacity_is_recovered_to_the_same_final_state(material):
    pos, rad, vel = _gas(seed=4, speed=2.0)
    scene = jw.Scene(pos, rad, vel, lateral_width=0.12, wall=True)
    scene = scene.replace(position=scene.position + np.array([0, 0.02, 0]))
    ample = jw.run(scene, material, 1e-6, 3000, record_every=10, chunk_steps=500)
    tiny = jw.run(scene, material, 1e-6, 3000, record_every=10, chunk_steps=500, neighbor_capacity=1)
    assert tiny.reallocations >= 1
    np.testing.assert_allclose(tiny.scene.position, ample.scene.position, rtol=0, atol=1e-13)
    np.testing.assert_allclose(tiny.total_energy, ample.total_energy, rtol=1e-12)


def test_free_fall_is_exact_under_velocity_verlet(material):
    g, dt, n = 9.81, 2e-6, 5000
    scene = jw.Scene(np.array([[0.0, 1.0, 0.0]]), np.array([0.01]), gravity=g)
    res = jw.run(scene, material, dt, n, record_every=100, trajectory=True)
    t = res.time
    np.testing.assert_allclose(res.position[:, 0, 1], 1.0 - 0.5 * g * t**2, rtol=0, atol=1e-12)
    np.testing.assert_allclose(res.total_energy, res.total_energy[0], rtol=1e-12)


@pytest.mark.slow
def test_rigid_kinematic_piston_reflects_a_grain_at_twice_its_speed(material):
    """A rigid body moving at u hits a grain at rest: the grain leaves at 2u."""
    u = 0.5
    piston = np.stack(np.meshgrid(np.arange(-2, 3) * 0.005, [0.0], np.arange(-2, 3) * 0.005,
                                  indexing="ij"), -1).reshape(-1, 3)
    grain = np.array([[0.0, -0.0126 - 0.0025, 0.0]])
    pos = np.concatenate([grain, piston])
    rad = np.concatenate([[0.0125], np.full(len(piston), 0.0025)])
    group = np.r_[0, np.ones(len(piston), int)]
    drive = jw.Kinematic(lambda t: np.array([0.0, -u, 0.0]) * t, rigid=True)
    scene = jw.Scene(pos, rad, group=group, groups=(drive,))
    res = jw.run(scene, material, 1e-7, 5000, record_every=50)
    v = res.scene.velocity
    assert v[0, 1] == pytest.approx(-2 * u, rel=1e-3)
    assert np.abs(v[0, [0, 2]]).max() < 1e-9
    np.testing.assert_allclose(v[1:], np.tile([0.0, -u, 0.0], (len(piston), 1)), atol=1e-15)
    assert res.body_force.shape == (len(res.time), 1) and res.body_force.max() > 0


@pytest.mark.parametrize("dashpot_mass", ["member", "infinite"])
def test_damped_contact_with_a_kinematic_body_uses_the_members_own_mass(dashpot_mass):
    """A grain moving at v into a held piston sphere, overlapping by delta:
    the force on the piston is Hertz + c a m_eff v (LAMMPS viscoelastic),
    with m_eff = m_g m_p / (m_g + m_p) (LAMMPS, fix move) or m_g ("infinite")."""
    c, v, delta, r_g, r_p = 3e6, 0.2, 1e-6, 0.0125, 0.0025
    mat = jw.Material(2.1e10, 0.25, 3200.0, damping="viscoelastic", damping_coefficient=c)
    pos = np.array([[0.0, 0.0, 0.0], [0.0, r_g + r_p - delta, 0.0]])
    drive = jw.Kinematic(lambda t: jnp.zeros(3) * t, rigid=True, dashpot_mass=dashpot_mass)
    scene = jw.Scene(pos, np.array([r_g, r_p]), velocity=np.array([[0.0, v, 0.0], [0.0, 0.0, 0.0]]),
                     group=np.array([0, 1]), groups=(drive,))
    m_g, m_p = (3200.0 * 4 / 3 * np.pi * r**3 for r in (r_g, r_p))
    m_eff = m_g * m_p / (m_g + m_p) if dashpot_mass == "member" else m_g
    r_eff = r_g * r_p / (r_g + r_p)
    hertz = 4 / 3 * float(jw.effective_modulus(mat)) * np.sqrt(r_eff) * delta**1.5
    expected = hertz + c * np.sqrt(r_eff * delta) * m_eff * v
    assert jw.run(scene, mat, 1e-7, 0).body_force[0, 0] == pytest.approx(expected, rel=1e-9)


@pytest.mark.slow
def test_force_controlled_slab_settles_where_wall_and_slab_forces_balance():
    """A slab pressed with F onto a grain on the wall: at rest both contacts carry F."""
    mat = jw.Material(2.1e10, 0.25, 3200.0, damping="coeff_restitution", damping_coefficient=0.3)
    force = 50.0
    r, rp = 0.0125, 0.004
    members = np.array([[dx, 2 * r + rp + 1e-5, dz] for dx in (-0.004, 0.004) for dz in (-0.004, 0.004)])
    pos = np.concatenate([[[0.0, r + 1e-6, 0.0]], members])
    rad = np.r_[r, np.full(4, rp)]
    group = np.r_[0, 1, 1, 1, 1]
    scene = jw.Scene(pos, rad, group=group, wall=True, groups=(jw.Slab(force=-force, mass=0.05),))
    res = jw.run(scene, mat, 1e-6, 40_000, record_every=100, impact_speed=1.0)
    assert res.wall_force[-1] == pytest.approx(force, rel=1e-3)
    assert res.body_force[-1, 0] == pytest.approx(force, rel=1e-3)
    assert abs(res.scene.velocity[0, 1]) < 1e-4


def test_driven_axis_follows_its_path_while_the_others_stay_free(material):
    a, f = 1e-3, 1000.0
    drive = jw.Kinematic(lambda t: jnp.array([a, 0.0, 0.0]) * jnp.sin(2 * np.pi * f * t), axes="x")
    scene = jw.Scene(np.array([[0.05, 0.5, 0.05]]), np.array([0.01]), velocity=np.array([[0.0, 0.0, 0.3]]),
                     group=np.array([1]), groups=(drive,), gravity=9.81)
    res = jw.run(scene, material, 1e-6, 500, record_every=50, trajectory=True)
    t = res.time
    np.testing.assert_allclose(res.position[:, 0, 0], 0.05 + a * np.sin(2 * np.pi * f * t), atol=1e-14)
    np.testing.assert_allclose(res.velocity[:, 0, 0], a * 2 * np.pi * f * np.cos(2 * np.pi * f * t), atol=1e-12)
    np.testing.assert_allclose(res.position[:, 0, 1], 0.5 - 0.5 * 9.81 * t**2, atol=1e-12)
    np.testing.assert_allclose(res.position[:, 0, 2], 0.05 + 0.3 * t, atol=1e-12)


def test_escaped_grain_is_reported_with_its_step(material):
    scene = jw.Scene(np.array([[0.0, 0.02, 0.0], [0.1, 0.02, 0.0]]), np.full(2, 0.01),
                     velocity=np.array([[0.0, 0.0, 0.0], [0.0, 1.0, 0.0]]), wall=True, height=0.05)
    with pytest.raises(jw.SimulationError, match="particle 1 left the domain at step") as err:
        jw.run(scene, material, 5e-6, 10_000, record_every=10)
    assert err.value.particle == 1
    assert err.value.step == pytest.approx(0.03 / 1.0 / 5e-6, abs=2)


def test_nan_is_reported_with_its_step(material):
    scene = jw.Scene(np.array([[0.0, 0.5, 0.0]]), np.array([0.01]),
                     group=np.array([1]),
                     groups=(jw.Kinematic(lambda t: jnp.zeros(3) + jnp.log(0.003 - t), axes="y"),))
    with pytest.raises(jw.SimulationError, match="non-finite") as err:
        jw.run(scene, material, 1e-5, 1000, record_every=10)
    assert err.value.step == 300


@pytest.mark.slow
def test_float32_is_selectable_per_run(material):
    pos, rad = jittered_lattice(radius_range=(0.0115, 0.01202), jitter=1e-6, seed=1)
    vel = np.random.default_rng(1).uniform(-0.01, 0.01, pos.shape)
    scene = jw.Scene(pos, rad, vel, lateral_width=0.12)
    f64 = jw.run(scene, material, 1e-6, 2000, record_every=50)     # the NVE test's compiled engine
    f32 = jw.run(scene, material, 1e-6, 2000, record_every=50, precision="f32")
    assert f32.state.position.dtype == np.float32 and f64.state.position.dtype == np.float64
    # Kinetic energy agrees to f32's resolution of the contact forces.
    np.testing.assert_allclose(f32.kinetic_energy, f64.kinetic_energy, rtol=1e-3)
