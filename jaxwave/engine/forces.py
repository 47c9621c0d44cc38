"""All contact forces of a scene at one instant, as explicit reductions.

Grain-grain contacts are evaluated over each grain's Dense neighbour row and
reduced along the row: every pair is seen from both sides, each side keeping
its own Mindlin history in its own slot, so there is no pair list and no
scatter. Wall contacts are per grain. Rigid-body contacts go over the short
member rows and are scattered onto the few grains they touch. Which terms
exist (damping, friction and rotation) is decided by the static
:class:`Terms`, so a frictionless undamped scene compiles to a pure Hertz
gradient.

The force function: :func:`contact_forces_fn` closes the contact kernel
over the scene's static :class:`KernelShape`; :func:`force_fn`
adds what the scene declares on top (gravity along -y, a viscous
background damping on the free grains) and sums each rigid body's members.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from ..material import Material, effective_modulus
from . import native, vec
from .contact_law import Contact, hertz_energy, mindlin_force, normal_force
from .layout import Layout, Particles, Terms, member_inverse_mass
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


class KernelShape(NamedTuple):
    """The static shape of the contact kernel: the scene's :class:`Terms`,
    the step dt (s) of the Mindlin increments, and the period L (m) of x
    and z (None: not periodic)."""

    terms: Terms
    dt: float
    lateral_width: float | None


class Grains(NamedTuple):
    """The grains' arrays with one pad grain appended at index n_grains (far
    below the wall, radius 0, mass 1, at rest), the partner of every padded
    row slot: position, velocity (n + 1, 3) m, m/s; spin (n + 1, 3) m/s,
    R omega (None without friction); radius, mass, inverse_mass (n + 1,) m,
    kg, 1/kg."""

    position: jax.Array
    velocity: jax.Array
    spin: jax.Array | None
    radius: jax.Array
    mass: jax.Array
    inverse_mass: jax.Array


class Members(NamedTuple):
    """The rigid-body members: position, velocity (M, 3) m, m/s; radius (M,)
    m; inverse_mass (M,) 1/kg, see :func:`contact_forces`."""

    position: jax.Array
    velocity: jax.Array
    radius: jax.Array
    inverse_mass: jax.Array


class Pairs(NamedTuple):
    """A batch of contacts seen from i's side: ``dr = r_i - r_j`` and the
    relative velocity ``v_i - v_j`` (component tuples), the radii, m_eff and
    the spins R omega (m/s) of both sides, all broadcastable to one shape."""

    dr: tuple
    r_i: jax.Array
    r_j: jax.Array
    m_eff: jax.Array
    v_rel: tuple
    spin_i: tuple | None
    spin_j: tuple | None


def _pair_terms(material, kernel: KernelShape, pairs: Pairs, history, with_energy):
    """Force on i, moment, new history (component tuples, :mod:`jaxwave.engine.vec`),
    energy, strain and overlap of ``pairs``. The torque of the tangential
    force on either partner is its lever arm (R - delta / 2) times
    ``moment`` = -n x F_t."""
    dr, r_i, r_j = pairs.dr, pairs.r_i, pairs.r_j
    dist = jnp.sqrt(vec.dot(dr, dr))
    inv_dist = 1.0 / dist
    normal = vec.scale(inv_dist, dr)
    overlap = r_i + r_j - dist
    r_eff = r_i * r_j / (r_i + r_j)
    v_n = vec.dot(pairs.v_rel, normal) if kernel.terms.damped else None
    f_n = normal_force(material, overlap, r_eff, pairs.m_eff, v_n)
    force = vec.scale(f_n * inv_dist, dr)
    moment = new_history = None
    if kernel.terms.frictional:
        f_t, new_history = _tangential(material, kernel.dt, pairs, Contact(overlap, r_eff, pairs.m_eff, normal),
                                       f_n, history)
        force = vec.add(force, f_t)
        moment = vec.scale(-1.0, vec.cross(normal, f_t))
    energy = hertz_energy(overlap, r_eff, effective_modulus(material)) if with_energy else None
    strain = _max_strain(overlap, r_eff) if with_energy else None
    return force, moment, new_history, energy, strain, overlap


def _tangential(material, dt, pairs: Pairs, contact: Contact, f_n, history):
    """Mindlin force on i and new history of ``pairs`` (component tuples)."""
    spin = vec.add(pairs.spin_i, pairs.spin_j)
    contact_velocity = vec.sub(pairs.v_rel, vec.cross(spin, contact.normal))
    return mindlin_force(material, contact, contact_velocity, f_n, history, dt)


def _lever(radius, overlap):
    return jnp.where(overlap > 0, radius - 0.5 * overlap, 0.0)


def _row_pairs(kernel: KernelShape, grains: Grains, j) -> Pairs:
    """The (n, K) slots of the rows ``j`` as :class:`Pairs` from each row's grain."""
    n = j.shape[0]
    terms = kernel.terms
    mine = Grains(*(None if a is None else a[:n] for a in grains))
    dx, dy, dz = vec.sub(vec.of(mine.position[:, None, :]), vec.gathered(grains.position, j))
    dr = (minimum_image(dx, kernel.lateral_width), dy, minimum_image(dz, kernel.lateral_width))
    moving = terms.damped or terms.frictional
    m_eff = 1.0 / (mine.inverse_mass[:, None] + grains.inverse_mass[j]) if terms.damped else None
    v_rel = vec.sub(vec.of(mine.velocity[:, None, :]), vec.gathered(grains.velocity, j)) if moving else None
    spin_i = spin_j = None
    if terms.frictional:
        spin_i, spin_j = vec.of(mine.spin[:, None, :]), vec.gathered(grains.spin, j)
    return Pairs(dr, mine.radius[:, None], grains.radius[j], m_eff, v_rel, spin_i, spin_j)


def _grain_rows(material, kernel: KernelShape, grains: Grains, j, history, with_energy):
    """The grain rows ``j`` (n, K), every contact evaluated from both sides
    and reduced along the row by one :func:`row_sums`. Returns force (n, 3),
    torque (n, 3) and the new history (n, K, 3) (None without friction),
    pair energy and virial (n,) and the largest strain (None without
    energies).

    Each slot keeps its own side's Mindlin history: the two slots of a pair
    see exactly negated dr, velocities and histories (the spins enter as the
    commuting sum R_i omega_i + R_j omega_j), so they hold exactly opposite
    histories and forces. On components (:mod:`jaxwave.engine.vec`), XLA's
    CPU backend evaluates a frictionless slot in one loop with its gathers
    and its sums; the Mindlin chain takes many separate passes
    (docs/performance.md)."""
    pairs = _row_pairs(kernel, grains, j)
    dr = pairs.dr
    dist = jnp.sqrt(vec.dot(dr, dr))
    inv_dist = 1.0 / dist
    overlap = pairs.r_i + pairs.r_j - dist
    r_eff = pairs.r_i * pairs.r_j / (pairs.r_i + pairs.r_j)
    v_n = inv_dist * vec.dot(pairs.v_rel, dr) if kernel.terms.damped else None
    f_n = normal_force(material, overlap, r_eff, pairs.m_eff, v_n)
    f = vec.scale(f_n * inv_dist, dr)
    sums, xi = f, None
    if kernel.terms.frictional:
        normal = vec.scale(inv_dist, dr)
        f_t, xi = _tangential(material, kernel.dt, pairs, Contact(overlap, r_eff, pairs.m_eff, normal), f_n,
                              vec.of(history))
        f = vec.add(f, f_t)
        lever = _lever(pairs.r_i, overlap)
        sums = f + vec.scale(-lever, vec.cross(normal, f_t))
        xi = vec.stacked(xi)
    if with_energy:
        u = hertz_energy(overlap, r_eff, effective_modulus(material))
        sums = sums + (0.5 * u, 0.5 * f[1] * dr[1])
    sums = row_sums(sums)
    torque = vec.stacked(sums[3:6]) if kernel.terms.frictional else None
    if not with_energy:
        return vec.stacked(sums[:3]), torque, xi, None, None, None
    return vec.stacked(sums[:3]), torque, xi, sums[-2], sums[-1], _max_strain(overlap, r_eff)


def _max_strain(overlap, r_eff):
    """() largest overlap / R_eff (0 if nothing touches); a diagnostic, without gradient."""
    overlap, r_eff = jax.lax.stop_gradient(overlap), jax.lax.stop_gradient(r_eff)
    touching = overlap > 0
    return jnp.max(jnp.where(touching, overlap, 0.0) / jnp.where(touching, r_eff, 1.0), initial=0.0)


def _wall_contacts(material, kernel: KernelShape, grains: Grains, wall_history, with_energy: bool):
    """The floor y = 0 on the grains (the first n of ``grains``): the limit
    R_j, m_j -> inf, so R_eff = R_i and m_eff = m_i. Returns (force (n, 3),
    torque (n, 3) or None, wall history, total normal force N, energy (n,)
    or None, max strain)."""
    n = kernel.terms.n_grains
    position, velocity, radius, mass = grains.position[:n], grains.velocity[:n], grains.radius[:n], grains.mass[:n]
    y = position[:, 1]
    overlap = radius - y
    f_n = normal_force(material, overlap, radius, mass, velocity[:, 1])
    force = vec.stacked((jnp.zeros_like(f_n), f_n, jnp.zeros_like(f_n)))
    torque = None
    if kernel.terms.frictional:
        normal = (jnp.zeros_like(y), jnp.ones_like(y), jnp.zeros_like(y))
        spin = vec.of(grains.spin[:n])
        contact_velocity = vec.sub(vec.of(velocity), vec.cross(spin, normal))
        f_t, wall_history = mindlin_force(material, Contact(overlap, radius, mass, normal), contact_velocity,
                                          f_n, vec.of(wall_history), kernel.dt)
        force = force + vec.stacked(f_t)
        torque = -jnp.where(overlap > 0, radius, 0.0)[:, None] * vec.stacked(vec.cross(normal, f_t))
        wall_history = vec.stacked(wall_history)
    energy = hertz_energy(overlap, radius, effective_modulus(material)) if with_energy else None
    strain = _max_strain(overlap, radius) if with_energy else None
    return force, torque, wall_history, jnp.sum(f_n), energy, strain


def _member_contacts(material, kernel: KernelShape, members: Members, grains: Grains, body_idx, body_history,
                     with_energy: bool):
    """Member rows (M, K_b): grain ``body_idx`` against each body member (members
    do not spin). Returns per pair (M, K_b, ...): force on the grain, torque on
    the grain (or None), the new history, energy, half the y virial; and the
    largest strain."""
    k, frictional = body_idx, kernel.terms.frictional
    displacement, _ = column_space(kernel.lateral_width)
    dr_b = displacement(grains.position[k], members.position[:, None, :])
    pairs = Pairs(vec.of(dr_b), grains.radius[k], members.radius[:, None],
                  1.0 / (grains.inverse_mass[k] + members.inverse_mass[:, None]),
                  vec.of(grains.velocity[k] - members.velocity[:, None, :]),
                  vec.of(grains.spin[k]) if frictional else None,
                  (0.0, 0.0, 0.0) if frictional else None)
    fb, moment_b, body_history, ub, strain, overlap_b = _pair_terms(
        material, kernel, pairs, vec.of(body_history) if frictional else None, with_energy)
    fb = vec.stacked(fb)
    torque = None
    if frictional:
        body_history = vec.stacked(body_history)
        torque = _lever(grains.radius[k], overlap_b)[..., None] * vec.stacked(moment_b)
    half_virial = 0.5 * fb[..., 1] * dr_b[..., 1] if with_energy else None
    return fb, torque, body_history, ub, half_virial, strain


def padded_grains(terms: Terms, inputs: "ContactInputs", radius, mass) -> Grains:
    """The :class:`Grains` of ``inputs`` (all particles) and the (N,) radii and masses."""
    n, position = terms.n_grains, inputs.position
    dtype = position.dtype
    spin = (jnp.concatenate([radius[:n, None] * inputs.angular_velocity[:n], jnp.zeros((1, 3), dtype)])
            if terms.frictional else None)
    mass = jnp.concatenate([mass[:n], jnp.ones((1,), dtype)])
    return Grains(jnp.concatenate([position[:n], jnp.asarray([[0.0, -1e6, 0.0]], dtype)]),
                  jnp.concatenate([inputs.velocity[:n], jnp.zeros((1, 3), dtype)]), spin,
                  jnp.concatenate([radius[:n], jnp.zeros((1,), dtype)]), mass, 1.0 / mass)


def contact_forces(material: Material, kernel: KernelShape, inputs: "ContactInputs", radius, mass,
                   member_inverse_mass, with_energy: bool) -> Contacts:
    """Contact forces on all particles of ``inputs`` (:class:`ContactInputs`);
    ``radius``, ``mass`` (N,) m, kg.

    ``inputs.velocity`` is the (half-step) velocity used by dashpots and
    friction. ``member_inverse_mass`` (M,) is 1 / the mass each member
    brings to the m_eff of its damped contacts (its body's for a Slab, its
    own for a Kinematic body, 0 for an immovable one:
    ``Kinematic.dashpot_mass``); None without bodies.
    """
    terms, n = kernel.terms, kernel.terms.n_grains
    grains = padded_grains(terms, inputs, radius, mass)
    force, torque, history, pair_energy, virial, strain = _grain_rows(
        material, kernel, grains, inputs.grain_rows.idx, inputs.history, with_energy)
    wall_history, wall_energy = inputs.wall_history, None
    wall_force = jnp.zeros((), inputs.position.dtype)
    if terms.wall:
        fw, tw, wall_history, wall_force, wall_energy, wall_strain = _wall_contacts(
            material, kernel, grains, wall_history, with_energy)
        force = force + fw
        torque = torque + tw if terms.frictional else torque
        strain = jnp.maximum(strain, wall_strain) if with_energy else strain
    c = Contacts(force, torque, history, wall_history, inputs.body_history, pair_energy, wall_energy, virial,
                 wall_force, strain)
    if terms.n_bodies:
        members = Members(inputs.position[n:], inputs.velocity[n:], radius[n:], member_inverse_mass)
        c = _with_members(material, kernel, c, members, grains, inputs, with_energy)
    return c


def _with_members(material, kernel: KernelShape, c: Contacts, members: Members, grains: Grains,
                  inputs: "ContactInputs", with_energy: bool) -> Contacts:
    """``c`` with the member rows' contacts added: scattered onto their
    grains, and each member's share of them appended."""
    n = kernel.terms.n_grains
    fb, tqb, body_history, ub, virial_b, body_strain = _member_contacts(
        material, kernel, members, grains, inputs.body_idx, inputs.body_history, with_energy)
    flat = inputs.body_idx.reshape(-1)

    def onto_grains(per_pair):   # (M, K_b, ...) summed onto each row's grain
        return jax.ops.segment_sum(per_pair.reshape((-1,) + per_pair.shape[2:]), flat, num_segments=n + 1)[:n]

    changes = dict(force=jnp.concatenate([c.force + onto_grains(fb), -jnp.sum(fb, 1)]), body_history=body_history)
    if kernel.terms.frictional:
        changes["torque"] = jnp.concatenate([c.torque + onto_grains(tqb), jnp.zeros_like(members.position)])
    if with_energy:
        changes.update(max_strain=jnp.maximum(c.max_strain, body_strain),
                       pair_energy=jnp.concatenate([c.pair_energy + onto_grains(0.5 * ub), jnp.sum(0.5 * ub, 1)]),
                       virial=jnp.concatenate([c.virial + onto_grains(virial_b), jnp.sum(virial_b, 1)]))
    return c._replace(**changes)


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
    with_energy) -> Contacts`` for scenes of ``terms`` (:func:`contact_forces`)."""
    kernel = KernelShape(terms, float(dt), lateral_width)
    kernel_fn = contact_forces
    if native.available():
        def kernel_fn(*args):
            return Contacts(*native.compiled_contacts(*args))

    def contacts(material, inputs: ContactInputs, radius, mass, member_inverse_mass, with_energy: bool):
        return kernel_fn(material, kernel, inputs, radius, mass, member_inverse_mass, with_energy)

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
