"""The contact law and the kernel: the closed-form Hertz force against the gradient of the
per-contact energy, and the kernel's row reduction against plain sums."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxwave as jw
from jaxwave.engine.contact_law import hertz_energy, hertz_force
from jaxwave.engine.build import EngineSpec, allocate_neighbors, make_engine
from jaxwave.engine.forces import ContactInputs, force_fn, row_sums
from conftest import jittered_lattice


def _cluster(material, wall=True):
    # The bottom layer's larger grains press on the wall (overlap <= 0.06 R).
    pos, rad = jittered_lattice(shape=(5, 4, 5), lift=-0.0005 if wall else 0.0, seed=3)
    scene = jw.Scene(pos, rad, lateral_width=0.12, wall=wall)
    engine = make_engine(scene, material, EngineSpec(1e-6))
    particles = engine.particles(scene)
    x = particles.reference
    rows = allocate_neighbors(engine, x, particles.radius)
    return scene, engine, particles, x, rows


def _contacts(engine, particles, material, x, rows, with_energy=True):
    mass = material.density * particles.volume
    inputs = ContactInputs(x, jnp.zeros_like(x), None, None, None, None, rows, None)
    return force_fn(engine.layout, engine.dt)(material, particles, mass, inputs, with_energy)[0]


def test_hertz_energy_and_force_are_eq7_and_eq4():
    e, r, d = 1.12e10, 0.006, 2e-5
    assert float(hertz_energy(d, r, e)) == pytest.approx(0.4 * (4 / 3) * e * r**0.5 * d**2.5, rel=1e-14)
    assert float(hertz_force(d, r, e)) == pytest.approx((4 / 3) * e * r**0.5 * d**1.5, rel=1e-14)
    assert float(jax.grad(hertz_energy)(d, r, e)) == pytest.approx(float(hertz_force(d, r, e)), rel=1e-13)
    assert float(hertz_energy(-1e-6, r, e)) == 0.0 and float(hertz_force(-1e-6, r, e)) == 0.0


def test_closed_form_force_equals_autodiff_gradient_of_energy(material):
    scene, engine, particles, x, rows = _cluster(material)
    c = _contacts(engine, particles, material, x, rows)
    n_touch = int(np.sum(np.asarray(c.pair_energy) > 0))
    assert n_touch > 20 and float(jnp.sum(c.wall_energy)) > 0

    def energy(x):
        c = _contacts(engine, particles, material, x, rows)
        return jnp.sum(c.pair_energy) + jnp.sum(c.wall_energy)

    grad = jax.jit(jax.grad(energy))(x)
    force = c.force
    scale = float(jnp.max(jnp.abs(force)))
    assert float(jnp.max(jnp.abs(force + grad))) <= 1e-10 * scale


def test_force_matches_central_finite_differences(material):
    scene, engine, particles, x, rows = _cluster(material)
    energy = jax.jit(lambda x: jnp.sum(_contacts(engine, particles, material, x, rows).pair_energy)
                     + jnp.sum(_contacts(engine, particles, material, x, rows).wall_energy))
    force = np.asarray(_contacts(engine, particles, material, x, rows).force)
    i = int(np.argmax(np.linalg.norm(force, axis=1)))
    h = 1e-9   # m; overlaps are ~1e-4 m
    for axis in range(3):
        e = jnp.zeros_like(x).at[i, axis].set(h)
        fd = -(float(energy(x + e)) - float(energy(x - e))) / (2 * h)
        assert fd == pytest.approx(force[i, axis], rel=1e-5, abs=1e-6 * np.abs(force[i]).max())


def test_newtons_third_law_in_a_periodic_scene(material):
    scene, engine, particles, x, rows = _cluster(material, wall=False)
    force = np.asarray(_contacts(engine, particles, material, x, rows).force)
    assert np.abs(force).max() > 1.0
    np.testing.assert_allclose(force.sum(0), 0.0, atol=1e-11 * np.abs(force).sum())


def test_reverse_mode_has_no_nan_where_contacts_open_and_close(material):
    """delta = 0 exactly and delta < 0 give zero gradients, not NaN."""
    for d in (0.0, -1e-6, 1e-6):
        g = jax.grad(lambda d, r, e: hertz_energy(d, r, e) + hertz_force(d, r, e), argnums=(0, 1, 2))(
            jnp.asarray(d), jnp.asarray(0.006), jnp.asarray(1e10))
        assert all(np.isfinite(float(v)) for v in g)
    scene, engine, particles, x, rows = _cluster(material)

    def loss(mat, x):
        return jnp.sum(_contacts(engine, particles, mat, x, rows).force ** 2)

    g_mat, g_x = jax.grad(loss, argnums=(0, 1))(material.astype(jnp.float64), x)
    assert np.all(np.isfinite(np.asarray(g_x)))
    assert all(np.isfinite(float(v)) for v in jax.tree_util.tree_leaves(g_mat))


def test_row_sums_are_sums_under_jit_vmap_jvp_and_grad():
    rng = np.random.default_rng(0)
    a, b = (jnp.asarray(rng.normal(size=(7, 5))) for _ in range(2))

    def f(a, b):
        s = jnp.sin(a) * b
        return row_sums((s * a, s + b))

    def reference(a, b):
        s = jnp.sin(a) * b
        return jnp.sum(s * a, 1), jnp.sum(s + b, 1)

    for got, want in zip(jax.jit(f)(a, b), reference(a, b)):
        np.testing.assert_allclose(got, want, rtol=1e-14)
    batched = jax.vmap(f)(jnp.stack([a, 2 * a]), jnp.stack([b, b]))
    np.testing.assert_allclose(batched[0][1], reference(2 * a, b)[0], rtol=1e-14)
    tangent = jnp.asarray(rng.normal(size=a.shape))
    _, jvp_got = jax.jvp(lambda a: f(a, b), (a,), (tangent,))
    _, jvp_want = jax.jvp(lambda a: reference(a, b), (a,), (tangent,))
    for got, want in zip(jvp_got, jvp_want):
        np.testing.assert_allclose(got, want, rtol=1e-12)
    weights = jnp.arange(7.0)
    grad_got = jax.grad(lambda a: weights @ f(a, b)[0] + jnp.sum(f(a, b)[1] ** 2))(a)
    grad_want = jax.grad(lambda a: weights @ reference(a, b)[0] + jnp.sum(reference(a, b)[1] ** 2))(a)
    np.testing.assert_allclose(grad_got, grad_want, rtol=1e-12)
