"""All contact forces of a scene at one instant, as explicit reductions.

Grain-grain contacts are evaluated over each grain's Dense neighbour row and
reduced along the row (every pair is seen from both sides, so there is no
scatter). Wall contacts are per grain. Rigid-body contacts go over the short
member rows and are scattered onto the few grains they touch. Which terms
exist (damping, friction and rotation) is decided by the static
:class:`Terms`, so a frictionless undamped scene compiles to a pure Hertz
gradient.

The force function: :func:`contact_forces_fn` closes the contact kernel of :mod:`jaxwave.engine.forces`
over the scene's static :class:`~jaxwave.engine.forces.Terms`; :func:`force_fn`
adds what the scene declares on top (gravity along -y, a viscous
background damping on the free grains) and sums each rigid body's members.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from ..material import Material, effective_modulus
from . import vec
from .contact_law import hertz_energy, mindlin_force, normal_force
from .layout import Layout, Particles, member_inverse_mass
from .space import column_space, minimum_image

class Contacts(NamedTuple):
    """Contact forces (N), torques (N m) and per-grain energies (J)."""

    force: jax.Array             # (N, 3) on every particle (members: their share of the body force)
    torque: jax.Array | None     # (N, 3) with friction
    history: jax.Array | None    # (n_grains, K, 3) Mindlin xi of the grain rows
    wall_history: jax.Array | None
    body_history: jax.Array | None
    pair_energy: jax.Array | None   # (N,) each contact's U split equally between its two particles
    wall_energy: jax.Array | None   # (n_grains,)
    virial: jax.Array | None        # (N,) each contact's f_y l_y (N m) split equally between its particles
    wall_force: jax.Array           # () total normal force of the grains on the wall, N
    max_strain: jax.Array | None = None   # () largest overlap / R_eff of any contact (with energies)


def _add_all(a, b):
    return tuple(x + y for x, y in zip(a, b))


@jax.custom_jvp
def row_sums(xs: tuple) -> tuple:
    """Sums along axis 1 of (R, K) arrays as one variadic reduction: XLA
    then evaluates the shared per-slot work once, where separate sums
    evaluate it again for every output."""
    return tuple(jax.lax.reduce(tuple(xs), tuple(jnp.zeros((), x.dtype) for x in xs), _add_all, (1,)))


@row_sums.defjvp
def _row_sums_jvp(primals, tangents):
    (xs,), (ts,) = primals, tangents
    return row_sums(xs), tuple(jnp.sum(t, 1) for t in ts)   # plain sums: reverse mode transposes them


def _pair_terms(material, dt, terms, dr, r_i, r_j, m_eff, v_rel, w_i, w_j, history, with_energy):
    """Force on i, moment, new history (component tuples, :mod:`jaxwave.engine.vec`),
    energy, strain and overlap of a batch of contacts given from i's side
    (``dr = r_i - r_j``). The torque of the tangential force on either
    partner is its lever arm (R - delta / 2) times ``moment`` = -n x F_t."""
    dist = jnp.sqrt(vec.dot(dr, dr))
    inv_dist = 1.0 / dist
    normal = vec.scale(inv_dist, dr)
    overlap = r_i + r_j - dist
    r_eff = r_i * r_j / (r_i + r_j)
    v_n = vec.dot(v_rel, normal) if terms.damped else None
    f_n = normal_force(material, overlap, r_eff, m_eff, v_n)
    force = vec.scale(f_n * inv_dist, dr)
    moment = new_history = None
    if terms.frictional:
        spin = vec.add(vec.scale(r_i, w_i), vec.scale(r_j, w_j))
        contact_velocity = vec.sub(v_rel, vec.cross(spin, normal))
        f_t, new_history = mindlin_force(material, overlap, r_eff, m_eff, normal, contact_velocity,
                                         f_n, history, dt)
        force = vec.add(force, f_t)
        moment = vec.scale(-1.0, vec.cross(normal, f_t))
    energy = hertz_energy(overlap, r_eff, effective_modulus(material)) if with_energy else None
    strain = _max_strain(overlap, r_eff) if with_energy else None
    return force, moment, new_history, energy, strain, overlap


def _lever(radius, overlap):
    return jnp.where(overlap > 0, radius - 0.5 * overlap, 0.0)


def _frictional_pairs(material, dt, terms, rows, gpos, gvel, gw, grad, gmass, history, lateral_width,
                      with_energy):
    """The grain rows of a frictional scene, each contact evaluated once (on
    the pair list of :func:`jaxwave.engine.neighbors.pair_layout`) and gathered back
    into both rows, which are then reduced as in the frictionless kernel.

    Returns force, torque (n, 3), the history (n, K, 3) (kept in the slots of
    the pairs' lower-index grains, zero in their mirror slots), pair energy
    and virial (n,) and the largest strain (None without energies)."""
    n, k = rows.idx.shape
    real = rows.pair_slot < n * k
    slot = jnp.minimum(rows.pair_slot, n * k - 1)
    i = jnp.where(real, slot // k, 0)
    j = jnp.where(real, rows.idx.reshape(-1)[slot], n)
    dx, dy, dz = vec.sub(vec.gathered(gpos, i), vec.gathered(gpos, j))
    dr = (minimum_image(dx, lateral_width), dy, minimum_image(dz, lateral_width))
    r_i, r_j = grad[i], grad[j]
    f, moment, xi, u, strain, overlap = _pair_terms(
        material, dt, terms, dr, r_i, r_j, 1.0 / (1.0 / gmass[i] + 1.0 / gmass[j]),
        vec.sub(vec.gathered(gvel, i), vec.gathered(gvel, j)), vec.gathered(gw, i), vec.gathered(gw, j),
        vec.gathered(history.reshape(-1, 3), slot), with_energy)
    zero = jnp.zeros((1,), dr[1].dtype)

    def both_sides(on_i, on_j):
        """(n, K) values of each slot, from the pair's values on i and on j."""
        return jnp.concatenate([on_i, on_j, zero])[rows.slot_pair]

    lever_i, lever_j = _lever(r_i, overlap), _lever(r_j, overlap)
    sums = [both_sides(c, -c) for c in f] + [both_sides(lever_i * c, lever_j * c) for c in moment]
    if with_energy:
        half_u, half_virial = 0.5 * u, 0.5 * f[1] * dr[1]
        sums += [both_sides(half_u, half_u), both_sides(half_virial, half_virial)]
    sums = row_sums(tuple(sums))
    own = vec.stacked(tuple(jnp.concatenate([c, jnp.zeros((c.shape[0] + 1,), c.dtype)])[rows.slot_pair]
                            for c in xi))
    pair_energy, virial = (sums[6], sums[7]) if with_energy else (None, None)
    return vec.stacked(sums[:3]), vec.stacked(sums[3:6]), own, pair_energy, virial, strain


def _frictionless_rows(material, terms, position, velocity, radius, mass, gpos, gvel, grad, gmass, j,
                       lateral_width, with_energy):
    """The grain rows of a frictionless scene: force (n, 3), pair energy and
    virial (n,) (None without energies) and the largest strain.

    The same contacts as :func:`_pair_terms`, on components (:mod:`jaxwave.engine.vec`)
    and reduced by one :func:`row_sums`: XLA's CPU backend then evaluates
    each contact once, in one loop with its gathers, where the (..., 3) form
    materialises the gathered rows and evaluates a contact again for each
    force component (1.1x faster steps, 1.5x faster grain forces; the longer
    Mindlin chain is faster in the (..., 3) form)."""
    n = j.shape[0]
    dx, dy, dz = vec.sub(vec.of(position[:n, None, :]), vec.gathered(gpos, j))
    dr = (minimum_image(dx, lateral_width), dy, minimum_image(dz, lateral_width))
    dist = jnp.sqrt(vec.dot(dr, dr))
    inv_dist = 1.0 / dist
    r_i, r_j = radius[:n, None], grad[j]
    overlap = r_i + r_j - dist
    r_eff = r_i * r_j / (r_i + r_j)
    v_n = None
    if terms.damped:
        m_eff = 1.0 / (1.0 / mass[:n, None] + 1.0 / gmass[j])
        v_n = inv_dist * vec.dot(vec.sub(vec.of(velocity[:n, None, :]), vec.gathered(gvel, j)), dr)
    else:
        m_eff = None
    f = vec.scale(normal_force(material, overlap, r_eff, m_eff, v_n) * inv_dist, dr)
    if not with_energy:
        return vec.stacked(row_sums(f)), None, None, None
    u = hertz_energy(overlap, r_eff, effective_modulus(material))
    fx, fy, fz, pair_energy, virial = row_sums(f + (0.5 * u, 0.5 * f[1] * dr[1]))
    return vec.stacked((fx, fy, fz)), pair_energy, virial, _max_strain(overlap, r_eff)


def _max_strain(overlap, r_eff):
    """() largest overlap / R_eff (0 if nothing touches); a diagnostic, without gradient."""
    overlap, r_eff = jax.lax.stop_gradient(overlap), jax.lax.stop_gradient(r_eff)
    touching = overlap > 0
    return jnp.max(jnp.where(touching, overlap, 0.0) / jnp.where(touching, r_eff, 1.0), initial=0.0)


def _wall_contacts(material, dt, terms: Terms, position, velocity, angular_velocity, radius, mass, wall_history,
                   with_energy: bool):
    """The floor y = 0 on the grains (all (n, ...)): the limit R_j, m_j -> inf,
    so R_eff = R_i and m_eff = m_i. Returns (force (n, 3), torque (n, 3) or
    None, wall history, total normal force N, energy (n,) or None, max strain)."""
    y = position[:, 1]
    overlap = radius - y
    f_n = normal_force(material, overlap, radius, mass, velocity[:, 1])
    force = vec.stacked((jnp.zeros_like(f_n), f_n, jnp.zeros_like(f_n)))
    torque = None
    if terms.frictional:
        normal = (jnp.zeros_like(y), jnp.ones_like(y), jnp.zeros_like(y))
        spin = vec.scale(radius, vec.of(angular_velocity))
        contact_velocity = vec.sub(vec.of(velocity), vec.cross(spin, normal))
        f_t, wall_history = mindlin_force(material, overlap, radius, mass, normal, contact_velocity,
                                          f_n, vec.of(wall_history), dt)
        force = force + vec.stacked(f_t)
        torque = -jnp.where(overlap > 0, radius, 0.0)[:, None] * vec.stacked(vec.cross(normal, f_t))
        wall_history = vec.stacked(wall_history)
    energy = hertz_energy(overlap, radius, effective_modulus(material)) if with_energy else None
    strain = _max_strain(overlap, radius) if with_energy else None
    return force, torque, wall_history, jnp.sum(f_n), energy, strain


def _member_contacts(material, dt, terms: Terms, members, member_velocity, member_radius, gpos, gvel, gw, grad,
                     gmass, body_idx, body_history, member_inverse_mass, displacement, with_energy: bool):
    """Member rows (M, K_b): grain ``body_idx`` against each body member (members
    do not spin). Returns per pair (M, K_b, ...): force on the grain, torque on
    the grain (or None), the new history, energy, half the y virial; and the
    largest strain."""
    k = body_idx
    dr_b = displacement(gpos[k], members[:, None, :])
    fb, moment_b, body_history, ub, strain, overlap_b = _pair_terms(
        material, dt, terms, vec.of(dr_b), grad[k], member_radius[:, None],
        1.0 / (1.0 / gmass[k] + member_inverse_mass[:, None]), vec.of(gvel[k] - member_velocity[:, None, :]),
        vec.of(gw[k]) if terms.frictional else None,
        (0.0, 0.0, 0.0) if terms.frictional else None,
        vec.of(body_history) if terms.frictional else None, with_energy)
    fb = vec.stacked(fb)
    torque = None
    if terms.frictional:
        body_history = vec.stacked(body_history)
        torque = _lever(grad[k], overlap_b)[..., None] * vec.stacked(moment_b)
    half_virial = 0.5 * fb[..., 1] * dr_b[..., 1] if with_energy else None
    return fb, torque, body_history, ub, half_virial, strain


def contact_forces(material: Material, dt, terms: Terms, position, velocity, angular_velocity,
                   radius, mass, rows, history, wall_history, body_idx, body_history,
                   member_inverse_mass, lateral_width, with_energy: bool) -> Contacts:
    """Contact forces on all particles at positions ``position`` (N, 3).

    ``velocity`` is the (half-step) velocity used by dashpots and friction.
    ``member_inverse_mass`` (M,) is 1 / the mass each member brings to the
    m_eff of its damped contacts (its body's for a Slab, its own for a
    Kinematic body, 0 for an immovable one: ``Kinematic.dashpot_mass``).
    Rows: ``rows``, the grains' :class:`jaxwave.engine.neighbors.GrainRows` (idx
    (n_grains, K)), and ``body_idx`` (M, K_b), both padded with ``n_grains``. ``lateral_width``: the period of
    x and z, m (None: not periodic).
    """
    n = terms.n_grains
    displacement, _ = column_space(lateral_width)
    dtype = position.dtype
    far = jnp.asarray([[0.0, -1e6, 0.0]], dtype)
    gpos = jnp.concatenate([position[:n], far])
    grad = jnp.concatenate([radius[:n], jnp.zeros((1,), dtype)])
    gmass = jnp.concatenate([mass[:n], jnp.ones((1,), dtype)])
    gvel = jnp.concatenate([velocity[:n], jnp.zeros((1, 3), dtype)])
    gw = (jnp.concatenate([angular_velocity[:n], jnp.zeros((1, 3), dtype)])
          if terms.frictional else None)

    # Grain rows: gather the partners, reduce along the row.
    if terms.frictional:
        force, torque, history, pair_energy, virial, strain = _frictional_pairs(
            material, dt, terms, rows, gpos, gvel, gw, grad, gmass, history, lateral_width, with_energy)
    else:
        torque = None
        force, pair_energy, virial, strain = _frictionless_rows(
            material, terms, position, velocity, radius, mass, gpos, gvel, grad, gmass, rows.idx,
            lateral_width, with_energy)

    wall_energy = None
    wall_force = jnp.zeros((), dtype)
    if terms.wall:
        fw, tw, wall_history, wall_force, wall_energy, wall_strain = _wall_contacts(
            material, dt, terms, position[:n], velocity[:n], angular_velocity[:n] if terms.frictional else None,
            radius[:n], mass[:n], wall_history, with_energy)
        force = force + fw
        torque = torque + tw if terms.frictional else torque
        strain = jnp.maximum(strain, wall_strain) if with_energy else strain

    if terms.n_bodies:
        fb, tqb, body_history, ub, virial_b, body_strain = _member_contacts(
            material, dt, terms, position[n:], velocity[n:], radius[n:], gpos, gvel, gw, grad, gmass, body_idx,
            body_history, member_inverse_mass, displacement, with_energy)
        flat = body_idx.reshape(-1)

        def onto_grains(per_pair):   # (M, K_b, ...) summed onto each row's grain
            return jax.ops.segment_sum(per_pair.reshape((-1,) + per_pair.shape[2:]), flat, num_segments=n + 1)[:n]

        force = jnp.concatenate([force + onto_grains(fb), -jnp.sum(fb, 1)])
        if terms.frictional:
            torque = jnp.concatenate([torque + onto_grains(tqb), jnp.zeros_like(position[n:])])
        if with_energy:
            strain = jnp.maximum(strain, body_strain)
            pair_energy = jnp.concatenate([pair_energy + onto_grains(0.5 * ub), jnp.sum(0.5 * ub, 1)])
            virial = jnp.concatenate([virial + onto_grains(virial_b), jnp.sum(virial_b, 1)])
    return Contacts(force, torque, history, wall_history, body_history, pair_energy, wall_energy, virial,
                    wall_force, strain)


class ContactInputs(NamedTuple):
    """What the contacts see at one instant (internal order).

    position, velocity: (N, 3) m, m/s (the half-step velocity in a step);
    angular_velocity (N, 3) rad/s and the Mindlin histories (m): None without
    friction. grain_rows: the grains' :class:`~jaxwave.engine.neighbors.GrainRows`
    (idx (n_grains, K)); body_idx: (M, K_b)
    member rows (None without bodies).
    """

    position: jax.Array
    velocity: jax.Array
    angular_velocity: jax.Array | None
    history: jax.Array | None
    wall_history: jax.Array | None
    body_history: jax.Array | None
    grain_rows: object
    body_idx: jax.Array | None


def contact_forces_fn(terms: Terms, dt: float, lateral_width: float | None) -> Callable:
    """``contacts(material, inputs, radius, mass, member_inverse_mass,
    with_energy) -> Contacts`` for scenes of ``terms``."""
    def contacts(material, inputs: ContactInputs, radius, mass, member_inverse_mass, with_energy: bool):
        x = ContactInputs(*inputs)
        return contact_forces(material, dt, terms, x.position, x.velocity, x.angular_velocity, radius, mass,
                              x.grain_rows, x.history, x.wall_history, x.body_idx, x.body_history,
                              member_inverse_mass, lateral_width, with_energy)

    return contacts


def force_fn(layout: Layout, dt: float) -> Callable:
    """``forces(material, p, m, inputs, with_energy) -> (Contacts, force (N, 3)
    N, body_force (B, 3) N)``: the contacts, and the total force on every
    particle and on every body (its members' sum, before external loads)."""
    terms = layout.terms
    contacts = contact_forces_fn(terms, dt, layout.lateral_width)
    n_grains, gravity, gamma = layout.n_grains, layout.gravity, layout.background_damping
    free = jnp.asarray((layout.group == 0)[:, None])
    member_body = jnp.asarray(layout.body_of_member)

    def forces(material, p: Particles, m, inputs: ContactInputs, with_energy: bool):
        inputs = ContactInputs(*inputs)
        c = contacts(material, inputs, p.radius, m, member_inverse_mass(layout, m) if terms.n_bodies else None,
                     with_energy)
        f = c.force
        if gravity:
            f = f - (m * gravity)[:, None] * jnp.asarray([0.0, 1.0, 0.0], layout.dtype)
        if gamma:
            f = f - jnp.where(free, gamma * m[:, None] * inputs.velocity, 0.0)
        body_f = (jax.ops.segment_sum(f[n_grains:], member_body, num_segments=terms.n_bodies) if terms.n_bodies
                  else jnp.zeros((0, 3), layout.dtype))
        return c, f, body_f

    return forces
