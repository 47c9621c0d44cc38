"""Velocity Verlet (as LAMMPS ``nve/sphere``) as a pair of pure functions.

:func:`verlet` composes a force function (:mod:`jaxwave.engine.forces`), the
group drives (:mod:`jaxwave.engine.groups`), the neighbour rows
(:mod:`jaxwave.engine.neighbors`) and, optionally, a velocity steering (FIRE,
:mod:`jaxwave.engine.fire`) into ``init_fn, step_fn`` in the manner of
``jax_md.simulate.nve``. One step, with F(t) known from the previous step:

    v(t + dt/2) = v(t) + dt/2 F(t)/m;  x(t + dt) = x(t) + dt v(t + dt/2)
    drives and bodies set their members; the neighbour rows update
    F(t + dt) from x(t + dt) and v(t + dt/2) (dashpots, friction)
    v(t + dt) = v(t + dt/2) + dt/2 F(t + dt)/m

A NaN, or a grain that leaves the domain, is recorded in ``State.error``
(the first one: step, particle, kind) for the host to report.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from .fire import Fire
from .forces import ContactInputs
from .groups import Drives
from .layout import Layout, Particles, body_masses
from .neighbors import ContactMemory, RowSpec, update_rows
from .space import column_space

ERROR_NAN, ERROR_ESCAPED = 1, 2   # State.error kinds (0: none)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Rotation:
    """Grain spin, frictional scenes only: ``angular_velocity`` (N, 3) rad/s
    and ``torque`` (N, 3) N m."""

    angular_velocity: jax.Array
    torque: jax.Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Bodies:
    """The rigid bodies: ``offset`` (B, 3) m, each body's displacement from
    its start; ``velocity`` (B, 3) m/s; ``force`` (B, 3) N, the total on each."""

    offset: jax.Array
    velocity: jax.Array
    force: jax.Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class State:
    """Everything that evolves, in the engine's internal particle order.

    position, velocity, force: (N, 3) m, m/s, N. rotation: :class:`Rotation`
    (None without friction). bodies: :class:`Bodies`. contacts: the
    neighbour rows and Mindlin histories (:class:`jaxwave.engine.neighbors.ContactMemory`).
    fire: (2,) FIRE state (None without minimisation). step: steps taken.
    error: (3,) int32 ``[first bad step or -1, particle, kind]``.
    """

    position: jax.Array
    velocity: jax.Array
    force: jax.Array
    rotation: Rotation | None
    bodies: Bodies
    contacts: ContactMemory
    fire: jax.Array | None
    step: jax.Array
    error: jax.Array

    @property
    def angular_velocity(self):
        """(N, 3) rad/s, or None without friction."""
        return None if self.rotation is None else self.rotation.angular_velocity


def contact_inputs(position, velocity, omega, memory: ContactMemory) -> ContactInputs:
    """What the force function reads of a state: positions, velocities (at
    the half step), spins and the rows with their histories."""
    return ContactInputs(position, velocity, omega, memory.history, memory.wall_history, memory.body_history,
                         memory.grains, None if memory.bodies is None else memory.bodies.idx)


def domain_error(layout: Layout, error, position, step):
    """``error`` with the first NaN or escaped grain of ``position`` at
    ``step`` recorded, if none was before. A NaN anywhere reaches y within a
    step (forces couple the axes); a comparison with NaN is False, so one
    test catches both faults. A free scene also bounds x and z."""
    y = position[:, 1]
    inside = (y <= layout.height) & ((y >= 0) if layout.terms.wall else True)
    if layout.lateral_bounds is not None:
        (x_lo, x_hi), (z_lo, z_hi) = layout.lateral_bounds
        x, z = position[:, 0], position[:, 2]
        inside = inside & (x >= x_lo) & (x <= x_hi) & (z >= z_lo) & (z <= z_hi)
    bad = ~inside
    first = jnp.argmax(bad)
    kind = jnp.where(jnp.isnan(y[first]), ERROR_NAN, ERROR_ESCAPED)
    new_error = jnp.stack([step, first, kind])
    return jnp.where((error[0] < 0) & jnp.any(bad), new_error.astype(jnp.int32), error)


def verlet(layout: Layout, forces, drives: Drives, rows: RowSpec, dt: float, steer: Fire | None = None):
    """``init_fn(material, p, m, grain_rows, body_rows) -> (State, Contacts)``
    at t = 0, and ``step_fn(state, material, p, m, with_energy, axis_name=None)
    -> (State, Contacts)``; ``m``: (N,) kg, ``axis_name``: the vmap axis of a
    batch (its members rebuild their rows together)."""
    dtype, terms = layout.dtype, layout.terms
    _, shift = column_space(layout.lateral_width)
    slab_mask = drives.slab_mask

    def body_kick(body_velocity, body_force, mb):
        return body_velocity + slab_mask * (0.5 * dt) * body_force / (mb[:, None] if terms.n_bodies else 1.0)

    def init_fn(material, p: Particles, m, grain_rows, body_rows):
        zero = jnp.zeros((), dtype)
        body_offset = jnp.zeros((terms.n_bodies, 3), dtype)
        body_velocity = drives.start_velocity(p.velocity)
        position, velocity = drives.place(p, p.reference, p.velocity, body_offset, body_velocity, zero)
        omega = history = wall_history = body_history = None
        if terms.frictional:
            omega = drives.hold_spin(p, p.angular_velocity, zero)
            history = jnp.zeros((terms.n_grains, grain_rows.idx.shape[1], 3), dtype)
            wall_history = jnp.zeros((terms.n_grains, 3), dtype)
            if terms.n_bodies:
                body_history = jnp.zeros(body_rows.idx.shape + (3,), dtype)
        # Contacts start with no tangential history: the increment is not kept.
        memory = ContactMemory(grain_rows, body_rows, history, wall_history, body_history)
        c, f, body_f = forces(material, p, m, contact_inputs(position, velocity, omega, memory), True)
        c = c._replace(history=history, wall_history=wall_history, body_history=body_history)
        state = State(position, velocity, f, None if omega is None else Rotation(omega, c.torque),
                      Bodies(body_offset, body_velocity, body_f + drives.body_load(zero)), memory,
                      None if steer is None else steer.init(), jnp.zeros((), jnp.int32),
                      jnp.asarray([-1, 0, 0], jnp.int32))
        return state, c

    def step_fn(state: State, material, p: Particles, m, with_energy: bool, axis_name=None):
        t = (state.step + 1).astype(dtype) * dt
        inertia = 0.4 * m * p.radius**2
        mb = body_masses(layout, m) if terms.n_bodies else None
        v_half = state.velocity + (0.5 * dt) * state.force / m[:, None]
        position = shift(state.position, v_half * dt)
        omega = None
        if terms.frictional:
            spin = state.rotation
            omega = drives.hold_spin(p, spin.angular_velocity + (0.5 * dt) * spin.torque / inertia[:, None], t)
        body_v_half = body_kick(state.bodies.velocity, state.bodies.force, mb)
        body_offset = state.bodies.offset + slab_mask * body_v_half * dt
        position, v_half = drives.place(p, position, v_half, body_offset, body_v_half, t)

        memory = update_rows(rows, state.contacts, position, p.radius, axis_name)
        c, f, body_f = forces(material, p, m, contact_inputs(position, v_half, omega, memory), with_energy)
        body_f = body_f + drives.body_load(t)
        velocity = v_half + (0.5 * dt) * f / m[:, None]
        body_velocity = body_kick(body_v_half, body_f, mb)
        fire = None
        if steer is not None:
            velocity, body_velocity, fire = steer.steer(state.fire, velocity, f, body_velocity, body_f, m, mb)
        position, velocity = drives.place(p, position, velocity, body_offset, body_velocity, t)
        rotation = None
        if terms.frictional:
            rotation = Rotation(drives.hold_spin(p, omega + (0.5 * dt) * c.torque / inertia[:, None], t), c.torque)
        memory = dataclasses.replace(memory, history=c.history, wall_history=c.wall_history,
                                     body_history=c.body_history)
        new = State(position, velocity, f, rotation, Bodies(body_offset, body_velocity, body_f), memory, fire,
                    state.step + 1, domain_error(layout, state.error, position, state.step + 1))
        return new, c

    return init_fn, step_fn
