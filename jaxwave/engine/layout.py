"""The static layout of a scene in the engine's particle order, and its traced inputs.

Internal order: free grains, driven grains, rigid-body members. The grains
(free or driven) come first, as the force kernel expects
(:class:`Terms`), and the anchored particles (the members
of every group) are one contiguous tail. A :class:`Layout` holds what the
compiled step needs to know about a scene's structure; :class:`Particles`
the per-particle numbers, traced, so one compiled engine serves every
scene of the same structure.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ..material import Material
from ..scene import Scene, Slab


@dataclasses.dataclass(frozen=True)
class Terms:
    """The static shape of a scene's step."""

    n_grains: int           # grains (free or driven) come first in the internal order
    n_bodies: int           # rigid bodies; their members follow the grains
    wall: bool
    frictional: bool
    damped: bool


@dataclasses.dataclass(frozen=True, eq=False)
class Layout:
    """A scene's structure (numpy and Python values, never traced).

    order: (N,) internal index -> user index. group: (N,) group id of each
    particle, internal order; prescribed: (N, 3) bool, the axes its group
    prescribes. body_ids / slab_ids: the group ids of the rigid bodies (one
    per body, in body order) and of the slabs. body_of_member: (M,) int32,
    the body of each rigid-body member.
    """

    terms: Terms
    order: np.ndarray
    n_free: int
    group: np.ndarray
    prescribed: np.ndarray
    groups: tuple
    body_ids: tuple
    slab_ids: tuple
    body_of_member: np.ndarray
    lateral_width: float | None
    gravity: float
    background_damping: float
    height: float
    lateral_bounds: tuple | None
    minimize: bool
    dtype: object

    @property
    def n_particles(self) -> int:
        return len(self.order)

    @property
    def n_grains(self) -> int:
        return self.terms.n_grains

    @property
    def n_bodies(self) -> int:
        return self.terms.n_bodies


def layout_of(scene: Scene, material: Material, dtype) -> Layout:
    """The layout of ``scene`` with the model terms of ``material``."""
    rigid = scene.rigid_member
    order = np.argsort(np.where(rigid, 2, np.where(scene.group != 0, 1, 0)), kind="stable")
    group = scene.group[order]
    prescribed = np.zeros((len(order), 3), bool)
    for g, spec in enumerate(scene.groups, start=1):
        prescribed[np.ix_(group == g, ["xyz".index(a) for a in spec.axes])] = True
    body_ids = tuple(g for g, s in enumerate(scene.groups, start=1) if s.rigid)
    n_grains = int(np.sum(~rigid))
    terms = Terms(n_grains=n_grains, n_bodies=len(body_ids), wall=scene.wall,
                  frictional=material.frictional, damped=material.damping is not None)
    return Layout(terms, order, int(np.sum(scene.group == 0)), group, prescribed, scene.groups, body_ids,
                  tuple(g for g, s in enumerate(scene.groups, start=1) if isinstance(s, Slab)),
                  np.array([body_ids.index(g) for g in group[n_grains:]], dtype=np.int32),
                  scene.lateral_width, float(scene.gravity), float(scene.background_damping), float(scene.height),
                  scene.lateral_bounds, bool(scene.minimize), dtype)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Particles:
    """Per-particle inputs of a scene in the engine's order (traced)."""

    radius: jax.Array            # (N,) m
    volume: jax.Array            # (N,) m^3
    reference: jax.Array         # (N, 3) m: start positions (drives and bodies move from here)
    velocity: jax.Array          # (N, 3) m/s at the start
    angular_velocity: jax.Array  # (N, 3) rad/s at the start
    drives: tuple                # per group: (params, release time s) of its Kinematic drive
    binned: jax.Array            # (N,) bool: counted in the observation bins
    bin_width: jax.Array         # () m


def particles_of(layout: Layout, scene: Scene, binned=None, bin_width: float = 1.0) -> Particles:
    """``scene``'s per-particle arrays in ``layout``'s order and dtype;
    ``binned``: (N,) bool, the particles the bins count (default none)."""
    o, d = layout.order, layout.dtype
    drives = tuple((jnp.asarray(spec.params if spec.takes_params else (), d),
                    jnp.asarray(np.inf if spec.release is None else spec.release, d)) for spec in scene.groups)
    binned = np.zeros(len(o), bool) if binned is None else np.asarray(binned, bool)
    return Particles(jnp.asarray(scene.radius[o], d), jnp.asarray(4.0 / 3.0 * np.pi * scene.radius[o] ** 3, d),
                     jnp.asarray(scene.position[o], d), jnp.asarray(scene.velocity[o], d),
                     jnp.asarray(scene.angular_velocity[o], d), drives,
                     jnp.asarray(binned[o]), jnp.asarray(bin_width, d))


def masses(layout: Layout, material: Material, p: Particles):
    """(N,) kg: rho V, or a slab's given mass shared equally by its members."""
    m = material.density * p.volume
    for g in layout.slab_ids:
        given = layout.groups[g - 1].mass
        if given is not None:
            members = layout.group == g
            m = jnp.where(jnp.asarray(members), given / members.sum(), m)
    return m


def body_masses(layout: Layout, m):
    """(B,) kg: the total mass of each rigid body."""
    return jax.ops.segment_sum(m[layout.n_grains:], jnp.asarray(layout.body_of_member),
                               num_segments=layout.n_bodies)


def member_inverse_mass(layout: Layout, m):
    """(M,) 1/kg: 1 / the mass each member brings to the m_eff of its damped
    contacts (``Kinematic.dashpot_mass``, docs/design.md §9): its body's for a
    Slab (LAMMPS fix rigid), its own for a Kinematic body (LAMMPS fix move),
    none (0) for a Kinematic body with ``dashpot_mass="infinite"``."""
    member_body = jnp.asarray(layout.body_of_member)
    dashpot_mass = np.array([layout.groups[g - 1].dashpot_mass for g in layout.body_ids])
    of_body = (jnp.asarray(dashpot_mass == "body", layout.dtype)[member_body]
               / body_masses(layout, m)[member_body])
    return jnp.where(jnp.asarray(dashpot_mass == "member")[member_body], 1.0 / m[layout.n_grains:], of_body)
