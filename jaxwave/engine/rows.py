"""The neighbour rows of a run: sized, rebuilt, updated and grown explicitly.

Row widths change the order of the force sums, so a run's numbers depend on
them bit for bit. They are therefore an input and an output of a run, never
a cache: a run starts from rows sized for its own start
(:func:`start_rows`), or from the rows another run ended with (rebuilt at
the new positions with their shapes, so nothing recompiles); when a chunk
overflows them the driver grows them (:func:`grow`) and re-runs the chunk.
"""

from __future__ import annotations

import math

import dataclasses
from typing import Callable

import jax
import numpy as np

from .layout import Layout
from .neighbors import (BodyPairs, GrainRows, allocate_body_pairs, allocate_grain_rows, grain_neighbor_fns,
                        rebuild_body_pairs, rebuild_grain_rows, remap_history, update_body_pairs,
                        update_grain_rows)
from ..scene import Scene
from .space import column_space


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ContactMemory:
    """The neighbour rows of a state and the Mindlin tangential
    displacements (m) kept with them, None without friction: ``history``
    (n_grains, K, 3) on the grain rows, ``wall_history`` (n_grains, 3),
    ``body_history`` (M, K_b, 3) on the body rows (``bodies``: None without
    rigid bodies)."""

    grains: GrainRows
    bodies: BodyPairs | None
    history: jax.Array | None
    wall_history: jax.Array | None
    body_history: jax.Array | None


@dataclasses.dataclass(frozen=True, eq=False)
class RowSpec:
    """How a scene's rows are built: reach (m), the jax-md neighbour
    functions, and the jitted rebuilds at fixed shapes (compiled functions,
    the only thing kept between runs). ``*_batch`` rebuild a batch (leading
    axis) with one shared template."""

    n_grains: int
    n_bodies: int
    cutoff: float
    skin: float
    body_reach: float
    neighbor_fns: object
    displacement: Callable
    rebuild_grains: Callable      # (template, position (N, 3), radius (N,)) -> GrainRows
    rebuild_bodies: Callable      # (template, position (N, 3)) -> BodyPairs
    rebuild_grains_batch: Callable
    rebuild_bodies_batch: Callable


def bound(value: float) -> float:
    """``value`` (> 0) rounded up to 3 significant digits: the radii an engine
    is built for, so that packings with nearly the same largest grain share
    one compiled engine (a slightly longer reach than each needs)."""
    step = 10.0 ** (math.floor(math.log10(value)) - 2)
    return math.ceil(value / step - 1e-9) * step


def row_spec(layout: Layout, scene: Scene, skin: float | None, capacity_multiplier: float) -> RowSpec:
    """Rows for ``scene``: grains within 2 r_max + skin (default skin 0.2
    r_max), rigid-body members within their radius + r_max + skin; r_max and
    the members' radius are :func:`bound` of the scene's largest."""
    n = layout.n_grains
    radius = scene.radius[layout.order]
    r_max = bound(float(radius[:n].max()) if n else float(radius.max()))
    skin = 0.1 * 2 * r_max if skin is None else float(skin)
    cutoff = 2 * r_max + skin
    body_reach = (bound(float(radius[n:].max())) + r_max + skin) if layout.n_bodies else 0.0
    displacement, _ = column_space(scene.lateral_width)
    lo = min(0.0, float(scene.position[:, 1].min()))
    if scene.lateral_width is None:
        span = np.ptp(scene.position, axis=0) + 2 * cutoff
        box = np.array([span[0], scene.height - lo, span[2]])
    else:
        box = np.array([scene.lateral_width, scene.height - lo, scene.lateral_width])

    def grains(template, x, r):
        return rebuild_grain_rows(template, x[:n], r[:n], skin, displacement)

    def bodies(template, x):
        return rebuild_body_pairs(template, displacement, x[:n], x[n:], body_reach)

    return RowSpec(n, layout.n_bodies, cutoff, skin, body_reach,
                   grain_neighbor_fns(displacement, box, cutoff, skin, capacity_multiplier), displacement,
                   jax.jit(grains), jax.jit(bodies), jax.jit(jax.vmap(grains, in_axes=(None, 0, 0))),
                   jax.jit(jax.vmap(bodies, in_axes=(None, 0))))


def allocate_grains(spec: RowSpec, position, radius, capacity: int | None = None, extra: int = 0) -> GrainRows:
    """Grain rows sized for ``position`` (N, 3); ``capacity`` forces the row
    width (too small a width flags overflow), ``extra`` adds room."""
    n = spec.n_grains
    return allocate_grain_rows(spec.neighbor_fns, position[:n], radius[:n], spec.skin, spec.displacement,
                               width=capacity, extra=extra)


def allocate_bodies(spec: RowSpec, position, pool: int | None = None, width: int | None = None):
    """Rigid-body member rows sized for ``position`` (None without bodies)."""
    if not spec.n_bodies:
        return None
    n = spec.n_grains
    return allocate_body_pairs(spec.displacement, position[:n], position[n:], spec.body_reach, pool=pool,
                               width=width)


def start_rows(spec: RowSpec, position, radius, rows=None, capacity: int | None = None):
    """``(grain rows, body rows)`` at ``position``: with ``rows`` (a run's
    ``RunResult.rows``) rebuilt with their shapes, else sized here
    (``capacity``: the grain row width)."""
    if rows is None:
        return allocate_grains(spec, position, radius, capacity), allocate_bodies(spec, position)
    grains, bodies = rows
    return (spec.rebuild_grains(grains, position, radius),
            None if bodies is None else spec.rebuild_bodies(bodies, position))


def update_rows(spec: RowSpec, memory: ContactMemory, position, radius, axis_name=None) -> ContactMemory:
    """Rebuild the rows where something moved more than skin / 2 (inside a
    step), carrying the contact histories over."""
    n, old, bodies = spec.n_grains, memory.grains, memory.bodies
    grains, rebuilt = update_grain_rows(old, position[:n], radius[:n], spec.skin, spec.displacement, axis_name)
    history, body_history = memory.history, memory.body_history
    if history is not None:
        history = jax.lax.cond(rebuilt, lambda h: remap_history(old.idx, grains.idx, h, n), lambda h: h, history)
    if bodies is not None:
        new_bodies, rebuilt = update_body_pairs(bodies, spec.displacement, position[:n], position[n:],
                                                spec.body_reach, spec.skin, axis_name)
        if body_history is not None:
            body_history = jax.lax.cond(rebuilt, lambda h: remap_history(bodies.idx, new_bodies.idx, h, n),
                                        lambda h: h, body_history)
        bodies = new_bodies
    return ContactMemory(grains, bodies, history, memory.wall_history, body_history)


def overflowed(state) -> tuple[bool, bool]:
    """Did the grain rows / body rows of ``state`` overflow (in any member of a batch)?"""
    rows = state.contacts
    grains = bool(np.any(np.asarray(rows.grains.did_overflow)))
    bodies = bool(np.any(np.asarray(rows.bodies.overflow))) if rows.bodies is not None else False
    return grains, bodies


def _wider(width: int) -> int:
    """Half as wide again, at least 4 more: repeated overflows always grow."""
    return width + max(4, width // 2)


def grow(spec: RowSpec, state, overflowed_state, radius, grains: bool, bodies: bool):
    """``state`` with larger rows where they overflowed (histories carried
    over): sized for the denser of ``state`` and ``overflowed_state`` (where
    the chunk from ``state`` ran out of room)."""
    changes, n, memory = {}, spec.n_grains, state.contacts
    if grains:
        old = memory.grains
        width = _wider(old.idx.shape[1])
        finite = bool(np.all(np.isfinite(np.asarray(overflowed_state.position))))
        where = overflowed_state.position if finite else state.position
        template = allocate_grains(spec, where, radius, capacity=width, extra=width)
        rows = rebuild_grain_rows(template, state.position[:n], radius[:n], spec.skin, spec.displacement)
        if bool(rows.did_overflow):       # denser at the start than where it overflowed
            rows = allocate_grains(spec, state.position, radius, capacity=width, extra=width)
        changes["grains"] = rows
        if memory.history is not None:
            changes["history"] = remap_history(old.idx, rows.idx, memory.history, n)
    if bodies:
        old = memory.bodies
        pairs = allocate_bodies(spec, state.position, pool=2 * old.pool, width=2 * old.idx.shape[1])
        changes["bodies"] = pairs
        if memory.body_history is not None:
            changes["body_history"] = remap_history(old.idx, pairs.idx, memory.body_history, n)
    return dataclasses.replace(state, contacts=dataclasses.replace(memory, **changes))


def start_batch_rows(spec: RowSpec, position, radius):
    """Rows of a batch (leading axis) with shapes shared by all members,
    sized at member 0: ``(grain rows, body rows)``."""
    grains = spec.rebuild_grains_batch(allocate_grains(spec, position[0], radius[0]), position, radius)
    bodies = None
    if spec.n_bodies:
        bodies = spec.rebuild_bodies_batch(allocate_bodies(spec, position[0]), position)
    return grains, bodies


def grow_batch(spec: RowSpec, state, overflowed_state, radius, grains: bool, bodies: bool):
    """A batched ``state`` with its overflowing rows regrown (sized at the
    first member that overflowed, as :func:`grow`) and rebuilt at each
    member's positions, contact histories carried over."""
    flags = np.asarray(overflowed_state.contacts.grains.did_overflow) if grains else np.zeros(1, bool)
    first = int(np.argmax(flags)) if flags.any() else 0
    changes, n, memory = {}, spec.n_grains, state.contacts
    remap = jax.vmap(lambda old, new, h: remap_history(old, new, h, n))
    if grains:
        width = _wider(memory.grains.idx.shape[-1])
        where = np.asarray(overflowed_state.position[first])
        where = where if np.all(np.isfinite(where)) else np.asarray(state.position[first])
        template = allocate_grains(spec, where, radius[first], capacity=width, extra=width)
        changes["grains"] = spec.rebuild_grains_batch(template, state.position, radius)
        if memory.history is not None:
            changes["history"] = remap(memory.grains.idx, changes["grains"].idx, memory.history)
    if bodies:
        old = memory.bodies
        template = allocate_bodies(spec, state.position[first], pool=2 * old.pool, width=2 * old.idx.shape[-1])
        changes["bodies"] = spec.rebuild_bodies_batch(template, state.position)
        if memory.body_history is not None:
            changes["body_history"] = remap(old.idx, changes["bodies"].idx, memory.body_history)
    return dataclasses.replace(state, contacts=dataclasses.replace(memory, **changes))
