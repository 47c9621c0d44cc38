"""The force function of a scene: contacts, gravity, background damping, body sums.

:func:`contact_forces_fn` closes the contact kernel of :mod:`jaxwave.engine.forces`
over the scene's static :class:`~jaxwave.engine.forces.Terms`; :func:`force_fn`
adds what the scene declares on top (gravity along -y, a viscous
background damping on the free grains) and sums each rigid body's members.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from .forces import Terms, contact_forces
from .layout import Layout, Particles, member_inverse_mass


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

