"""How a scene's groups move: drives set their members, bodies carry theirs.

A :class:`~jaxwave.scene.Kinematic` group's members follow their start
position plus the drive's displacement on the prescribed axes (its
velocity is the displacement's time derivative, by ``jax.jvp``), until the
drive's release time. A rigid body (kinematic, or a force-controlled
:class:`~jaxwave.scene.Slab`) moves its members by the body's offset from
its start; only slabs integrate their motion, along y. Driven and rigid
members do not rotate.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from ..scene import Kinematic, Slab
from .layout import Layout, Particles
from .space import wrap


class Drives(NamedTuple):
    """The group motion of a layout, as pure functions (see :func:`drives_fn`).

    place(p, position, velocity, body_offset, body_velocity, t) -> (position,
    velocity): the members of every group set at time t (s). hold_spin(p,
    angular_velocity, t): zero spin for the held members. body_load(t) ->
    (B, 3) N: the external force on each body. start_velocity(velocity) ->
    (B, 3) m/s: each body's velocity at t = 0. slab_mask: (B, 3), 1 on the
    axes a body integrates (y of a slab).
    """

    place: Callable
    hold_spin: Callable
    body_load: Callable
    start_velocity: Callable
    slab_mask: jax.Array


def _drive_path(spec: Kinematic, params, t, dtype):
    """Displacement (3,) m and velocity (3,) m/s of a Kinematic drive at t."""
    path = (lambda s: spec.displacement(s, params)) if spec.takes_params else spec.displacement
    return jax.jvp(lambda s: jnp.asarray(path(s), dtype), (t,), (jnp.ones_like(t),))


def drives_fn(layout: Layout) -> Drives:
    """The :class:`Drives` of ``layout``."""
    dtype, n_free, width = layout.dtype, layout.n_free, layout.lateral_width
    tail_group = jnp.asarray(layout.group[n_free:])
    tail_prescribed = jnp.asarray(layout.prescribed[n_free:])
    body_index = {g: b for b, g in enumerate(layout.body_ids)}
    slab_mask = jnp.asarray([[0.0, 1.0, 0.0] if g in layout.slab_ids else [0.0, 0.0, 0.0]
                             for g in layout.body_ids], dtype).reshape(-1, 3)

    def anchors(p: Particles, body_offset, body_velocity, t):
        """Offsets and velocities (G + 1, 3) of every group at time t (row 0: none)."""
        offs, vels = [jnp.zeros(3, dtype)], [jnp.zeros(3, dtype)]
        for g, spec in enumerate(layout.groups, start=1):
            if isinstance(spec, Kinematic):
                d, v = _drive_path(spec, p.drives[g - 1][0], t, dtype)
            else:
                d, v = body_offset[body_index[g]], body_velocity[body_index[g]]
            offs.append(d)
            vels.append(v)
        return jnp.stack(offs), jnp.stack(vels)

    def held(p: Particles, t):
        """(N - n_free, 3) bool: the prescribed axes of the anchored tail at t
        (drives end at their release)."""
        holding = jnp.stack([jnp.asarray(True)] + [t <= release for _, release in p.drives])
        return tail_prescribed & holding[tail_group][:, None]

    def on_tail(x, update):
        """``x`` (N, ...) with its anchored tail replaced by ``update(tail)``."""
        # An update of the tail in place (a concatenation copies the whole array).
        return x.at[n_free:].set(update(x[n_free:])) if n_free < layout.n_particles else x

    def place(p: Particles, position, velocity, body_offset, body_velocity, t):
        offs, vels = anchors(p, body_offset, body_velocity, t)
        now = held(p, t)
        anchored = wrap(p.reference[n_free:] + offs[tail_group], width)
        return (on_tail(position, lambda x: jnp.where(now, anchored, x)),
                on_tail(velocity, lambda v: jnp.where(now, vels[tail_group], v)))

    def hold_spin(p: Particles, omega, t):
        stopped = held(p, t).any(-1, keepdims=True)
        return on_tail(omega, lambda w: jnp.where(stopped, 0.0, w))

    def body_load(t):
        loads = [jnp.asarray([0.0, spec.force(t) if callable(spec.force) else spec.force, 0.0], dtype)
                 if isinstance(spec, Slab) else jnp.zeros(3, dtype)
                 for spec in (layout.groups[g - 1] for g in layout.body_ids)]
        return jnp.stack(loads) if loads else jnp.zeros((0, 3), dtype)

    def start_velocity(velocity):
        """Slabs start with their members' mean velocity along y; kinematic bodies at rest."""
        body_velocity = jnp.zeros((layout.n_bodies, 3), dtype)
        for b, g in enumerate(layout.body_ids):
            if g in layout.slab_ids:
                members = jnp.asarray(layout.group == g)
                body_velocity = body_velocity.at[b, 1].set(jnp.sum(jnp.where(members, velocity[:, 1], 0.0))
                                                           / members.sum())
        return body_velocity

    return Drives(place, hold_spin, body_load, start_velocity, slab_mask)
