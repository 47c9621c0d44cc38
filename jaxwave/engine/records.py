"""What a record holds: observers of a state, composed into one ``Record``.

An observer is ``observe(state, contacts, p, m) -> dict`` of
:class:`Record` fields; :func:`observer` merges the ones a run asks for
(energies, contact loads and strain, bins, trajectory) and stamps the
time. The engine takes the composed observer, so what is measured is a
choice of the caller, not part of the step.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from .layout import Layout
from .observers import Bins, bin_index, bin_observables


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Record:
    """One record (a time slice); stacked over time by ``lax.scan``. Fields
    an observer did not fill are None."""

    time: jax.Array
    kinetic_energy: jax.Array | None = None
    rotational_energy: jax.Array | None = None
    pair_energy: jax.Array | None = None
    wall_energy: jax.Array | None = None
    gravitational_energy: jax.Array | None = None
    wall_force: jax.Array | None = None      # () normal force of the grains on the wall, N
    body_force: jax.Array | None = None      # (B,) y force of the grains on each rigid body, N
    max_strain: jax.Array | None = None      # () largest overlap / R_eff of any contact
    bins: Bins | None = None
    position: jax.Array | None = None
    velocity: jax.Array | None = None
    angular_velocity: jax.Array | None = None


def energies(layout: Layout) -> Callable:
    """Kinetic, rotational, pair, wall and gravitational energy (J) of the scene."""
    dtype, terms, gravity = layout.dtype, layout.terms, layout.gravity

    def observe(state, c, p, m):
        rke = (0.5 * jnp.sum(0.4 * m * p.radius**2 * jnp.sum(state.angular_velocity**2, -1))
               if terms.frictional else jnp.zeros((), dtype))
        return dict(kinetic_energy=0.5 * jnp.sum(m * jnp.sum(state.velocity**2, -1)), rotational_energy=rke,
                    pair_energy=jnp.sum(c.pair_energy),
                    wall_energy=jnp.sum(c.wall_energy) if terms.wall else jnp.zeros((), dtype),
                    gravitational_energy=(gravity * jnp.sum(m * state.position[:, 1]) if gravity
                                          else jnp.zeros((), dtype)))

    return observe


def contact_loads(layout: Layout) -> Callable:
    """The grains' force on the wall and on each rigid body (N, along y), and
    the largest contact strain overlap / R_eff."""
    n_grains, n_bodies = layout.n_grains, layout.n_bodies
    member_body = jnp.asarray(layout.body_of_member)

    def observe(state, c, p, m):
        body = (jax.ops.segment_sum(c.force[n_grains:, 1], member_body, num_segments=n_bodies) if n_bodies
                else jnp.zeros((0,), layout.dtype))
        return dict(wall_force=c.wall_force, body_force=body, max_strain=c.max_strain)

    return observe


def bins(layout: Layout, n_bins: int, binning: str = "eulerian", control_axis: str | None = None) -> Callable:
    """The per-bin observables of :mod:`jaxwave.engine.observers` over ``n_bins`` bins:
    grains at their current centres ("eulerian") or their start ones
    ("lagrangian"); with ``control_axis`` (a batch's vmap axis), of each
    particle's velocities and energies less those of the batch's member 0."""
    terms, width = layout.terms, layout.lateral_width

    def observe(state, c, p, m):
        y = p.reference[:, 1] if binning == "lagrangian" else state.position[:, 1]
        per_particle = (state.velocity, state.angular_velocity, c.pair_energy, c.wall_energy if terms.wall else None,
                        c.virial)
        if control_axis is not None:
            per_particle = tuple(None if x is None else x - jax.lax.all_gather(x, control_axis)[0]
                                 for x in per_particle)
        velocity, omega, pair_energy, wall_energy, virial = per_particle
        return dict(bins=bin_observables(
            bin_index(y, p.binned, p.bin_width, n_bins), n_bins, m, 0.4 * m * p.radius**2, velocity, omega,
            pair_energy, wall_energy, virial, p.bin_width * (width**2 if width else np.nan)))

    return observe


def trajectory(layout: Layout) -> Callable:
    """Positions, velocities and angular velocities (N, 3) (zeros without friction)."""
    def observe(state, c, p, m):
        omega = state.angular_velocity if layout.terms.frictional else jnp.zeros_like(state.velocity)
        return dict(position=state.position, velocity=state.velocity, angular_velocity=omega)

    return observe


def observer(dt: float, *observers: Callable) -> Callable:
    """``observe(state, contacts, p, m) -> Record`` at ``state.step * dt`` s,
    filled by ``observers``."""
    def observe(state, c, p, m):
        fields = {}
        for one in observers:
            fields.update(one(state, c, p, m))
        return Record(state.step.astype(state.position.dtype) * dt, **fields)

    return observe
