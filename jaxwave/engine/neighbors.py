"""Neighbour rows for the grains, and a short pair list for rigid bodies.

Grains use a jax-md Dense neighbour list (one padded row of neighbour ids per
grain; the pad id is the grain count). The members of rigid bodies (a piston
of small spheres) are kept out of it: a piston sphere has ~180 neighbours
within a grain cutoff and would pad every row to that width (docs/design.md §3).
Their contacts with grains go through :class:`BodyPairs`, one short row of
nearby grains per member, rebuilt when anything moved more than half a skin.

jax-md uses its cell list only when every axis holds >= 3 cells; otherwise it
silently falls back to an O(N^2) candidate search. :func:`neighbor_path` says
which one a list is on. jax-md is imported where a list is first built, not
with jaxwave (importing it takes seconds, and input errors come before).

The neighbour rows of a run: sized, rebuilt, updated and grown explicitly.

Row widths change the order of the force sums, so a run's numbers depend on
them bit for bit. They are therefore an input and an output of a run, never
a cache: a run starts from rows sized for its own start
(:func:`start_rows`), or from the rows another run ended with (rebuilt at
the new positions with their shapes, so nothing recompiles); when a chunk
overflows them the driver grows them (:func:`grow`) and re-runs the chunk.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from ..scene import Scene
from . import jaxmd
from .layout import Layout
from .space import column_space

def grain_neighbor_fns(displacement, box, cutoff: float, skin: float, capacity_multiplier: float):
    """jax-md Dense neighbour list of grains within ``cutoff`` (m; includes
    the skin), rebuilt when a grain has moved more than ``skin / 2``."""
    partition = jaxmd.module("partition")
    return partition.neighbor_list(
        displacement, jnp.asarray(box), cutoff, dr_threshold=skin,
        capacity_multiplier=capacity_multiplier, format=partition.NeighborListFormat.Dense)


def neighbor_path(rows: "GrainRows") -> str:
    """"cell list" or "O(N^2)": the candidate search the jax-md list uses."""
    return "cell list" if rows.neighbors.cell_list_fn is not None else "O(N^2)"


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class GrainRows:
    """The rows the force kernel walks.

    jax-md's list holds every grain within the global cutoff 2 r_max + skin;
    at each of its rebuilds the rows are compacted to the partners within
    the pair's own reach R_i + R_j + skin (a polydisperse bed has ~14 such
    partners where the global cutoff holds ~22), so the kernel's rows are
    narrower. idx: (n_grains, K) padded with n_grains. overflow: a row was
    too narrow at some rebuild since allocation. The rows are symmetric: j
    is in i's row exactly when i is in j's.
    """

    idx: jax.Array
    neighbors: "jax_md.partition.NeighborList"
    overflow: jax.Array

    @property
    def did_overflow(self):
        return self.overflow | self.neighbors.did_buffer_overflow


def _rows(idx, neighbors, overflow) -> "GrainRows":
    return GrainRows(idx, neighbors, overflow)


def _compact(neighbors, position, radius, skin, displacement, width: int):
    n = position.shape[0]
    j = neighbors.idx
    if j.shape[1] == 0:   # a single grain
        return jnp.full((n, width), n, jnp.int32), jnp.zeros((), bool)
    valid = j < n
    jj = jnp.where(valid, j, 0)
    dr = displacement(position[:, None, :], position[jj])
    reach = radius[:, None] + radius[jj] + skin
    near = valid & (jnp.sum(dr * dr, -1) < reach * reach)
    # The near partners first, in their jax-md order: slot s takes the column
    # where the running count of near partners reaches s + 1 (no sort).
    count = jnp.cumsum(near, axis=1)
    column = jnp.sum(count[:, None, :] <= jnp.arange(width)[None, :, None], axis=2)
    found = column < j.shape[1]
    idx = jnp.where(found, jnp.take_along_axis(j, jnp.minimum(column, j.shape[1] - 1), 1), n)
    return idx.astype(jnp.int32), jnp.any(count[:, -1] > width)


_CELL_LIST_FNS: dict = {}


def clear_cell_list_fns():
    """Forget the cell-list functions kept by :func:`_canonical`."""
    _CELL_LIST_FNS.clear()


def _canonical(fns, neighbors):
    """``neighbors`` with the cell-list functions of the first allocation from
    ``fns``: jax-md makes an equivalent but new object at every allocation,
    and as a static pytree field it would force a recompile each time."""
    if neighbors.cell_list_fn is None:
        return neighbors
    first = _CELL_LIST_FNS.setdefault(id(fns), (fns, neighbors.cell_list_fn))[1]
    return dataclasses.replace(neighbors, cell_list_fn=first)


def allocate_grain_rows(fns, position, radius, skin: float, displacement, width: int | None = None,
                        extra: int = 0, multiplier: float = 1.25) -> GrainRows:
    """Allocate on the host; ``width`` forces the row width (else sized from
    the current rows with ``multiplier``)."""
    neighbors = _canonical(fns, fns.allocate(position, extra_capacity=extra))
    if width is None:
        widest = _widest_row(neighbors, position, radius, skin, displacement)
        width = int(np.ceil(max(int(widest), 1) * multiplier)) + extra
    width = max(1, min(int(width), neighbors.idx.shape[1]))
    return _compacted_rows(neighbors, position, radius, skin, displacement, width)


@functools.partial(jax.jit, static_argnames=("displacement",))
def _widest_row(neighbors, position, radius, skin, displacement):
    """() the most near partners of any grain (jitted: run on the host at allocation)."""
    probe, _ = _compact(neighbors, position, radius, skin, displacement, neighbors.idx.shape[1])
    return jnp.max(jnp.sum(probe < position.shape[0], 1))


@functools.partial(jax.jit, static_argnames=("displacement", "width"))
def _compacted_rows(neighbors, position, radius, skin, displacement, width: int) -> "GrainRows":
    """The rows of ``width`` near partners from a jax-md list (jitted, as :func:`_widest_row`)."""
    idx, overflow = _compact(neighbors, position, radius, skin, displacement, width)
    return _rows(idx, neighbors, overflow)


def rebuild_grain_rows(template: GrainRows, position, radius, skin: float, displacement) -> GrainRows:
    """Rows for new positions with the widths and jax-md functions of
    ``template`` (so a jitted caller is not retraced): a forced jax-md
    rebuild, then compaction. Overflow is flagged as usual."""
    partition = jaxmd.module("partition")
    stale = dataclasses.replace(template.neighbors, reference_position=position + 1e3,
                                error=partition.PartitionError(jnp.zeros((), jnp.uint8)))
    neighbors = stale.update(position)
    idx, overflow = _compact(neighbors, position, radius, skin, displacement, template.idx.shape[1])
    return _rows(idx, neighbors, overflow)


def any_member(flag, axis_name: str | None):
    """``flag`` (a bool scalar), or-ed over the members of a ``vmap`` batch
    named ``axis_name``: one decision for the batch keeps ``lax.cond`` a real
    branch (a batched predicate would run both branches every step)."""
    if axis_name is None:
        return flag
    return jax.lax.psum(flag.astype(jnp.int32), axis_name) > 0


def update_grain_rows(rows: GrainRows, position, radius, skin: float, displacement, axis_name=None):
    """Rebuild (jax-md update, then compaction) once a grain moved more than
    ``skin / 2`` since the last build (in any member of a batch named
    ``axis_name``). Returns ``(rows, rebuilt)``."""
    d = displacement(position, rows.neighbors.reference_position)
    rebuild = any_member(jnp.max(jnp.sum(d * d, -1)) > (0.5 * skin) ** 2, axis_name)

    def build(r):
        neighbors = r.neighbors.update(position)
        idx, overflow = _compact(neighbors, position, radius, skin, displacement, r.idx.shape[1])
        return _rows(idx, neighbors, r.overflow | overflow)

    return jax.lax.cond(rebuild, build, lambda r: r, rows), rebuild


def remap_history(old_idx, new_idx, history, pad: int):
    """Carry per-slot contact history across a rebuild of the rows.

    For each new slot (i, k) holding partner j, take the history of the old
    slot of row i that held j (zero if none). ``pad`` is the padding id.
    Shapes: idx (R, K), history (R, K, 3) -> (R, K_new, 3).
    """
    match = (old_idx[:, None, :] == new_idx[:, :, None]) & (new_idx[:, :, None] < pad)
    # A select and a sum, not a one-hot product: vmapped over tangents, a
    # product with the unbatched match would put the tangent axis inside
    # each slot, a layout the contact call then copies out of every step.
    return jnp.sum(jnp.where(match[..., None], history[:, None, :, :], 0.0), axis=2)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class BodyPairs:
    """Rows of grains near each rigid-body member.

    idx: (M, K) grain ids, padded with the grain count. reference_grain /
    reference_member: positions at the last build (m). overflow: a row or the
    candidate pool was too small at some build since allocation.
    """

    idx: jax.Array
    reference_grain: jax.Array
    reference_member: jax.Array
    overflow: jax.Array
    pool: int = dataclasses.field(metadata=dict(static=True))


def _y_gap(grain_y, member_y, reach):
    lo, hi = jnp.min(member_y) - reach, jnp.max(member_y) + reach
    return jnp.maximum(lo - grain_y, 0.0) + jnp.maximum(grain_y - hi, 0.0)


def _build_body_pairs(displacement, grain, member, reach, pool: int, width: int):
    n = grain.shape[0]
    gap = _y_gap(grain[:, 1], member[:, 1], reach)
    pool = min(pool, n)
    neg_gap, cand = jax.lax.top_k(-gap, pool)
    pool_overflow = jnp.sum(gap == 0) > pool
    dr = displacement(member[:, None, :], grain[cand][None, :, :])
    d2 = jnp.sum(dr * dr, -1)
    d2 = jnp.where((neg_gap == 0)[None, :], d2, jnp.inf)
    width = min(width, pool)
    neg_d2, slot = jax.lax.top_k(-d2, width)
    within = -neg_d2 < reach**2
    row_overflow = jnp.any(jnp.sum(d2 < reach**2, -1) > width)
    idx = jnp.where(within, cand[slot], n).astype(jnp.int32)
    return idx, pool_overflow | row_overflow


def allocate_body_pairs(displacement, grain, member, reach: float, multiplier: float = 1.5,
                        pool: int | None = None, width: int | None = None) -> BodyPairs:
    """Size and build the member rows on the host (numpy counts, no jit)."""
    g, m = np.asarray(grain), np.asarray(member)
    gap = np.asarray(_y_gap(jnp.asarray(g[:, 1]), jnp.asarray(m[:, 1]), reach))
    in_slab = np.flatnonzero(gap == 0)
    if pool is None:
        pool = int(np.ceil(max(len(in_slab), 1) * multiplier)) + 8
    if width is None:
        dr = np.asarray(displacement(jnp.asarray(m[:, None, :]), jnp.asarray(g[in_slab][None, :, :])))
        counts = (np.sum(dr * dr, -1) < reach**2).sum(-1) if len(in_slab) else np.zeros(1)
        width = int(np.ceil(max(counts.max(), 1) * multiplier)) + 2
    idx, overflow = _build_body_pairs(displacement, jnp.asarray(g), jnp.asarray(m), reach, pool, width)
    return BodyPairs(idx, jnp.asarray(g), jnp.asarray(m), overflow, min(pool, len(g)))


def rebuild_body_pairs(template: BodyPairs, displacement, grain, member, reach: float) -> BodyPairs:
    """Member rows for new positions with ``template``'s pool and width."""
    idx, overflow = _build_body_pairs(displacement, grain, member, reach, template.pool, template.idx.shape[1])
    return BodyPairs(idx, grain, member, overflow, template.pool)


def update_body_pairs(pairs: BodyPairs, displacement, grain, member, reach: float, skin: float, axis_name=None):
    """Rebuild the rows if a grain or a member moved more than ``skin / 2``
    (see :func:`update_grain_rows` for ``axis_name``).

    Returns ``(pairs, rebuilt)``."""
    def moved(a, b):
        d = displacement(a, b)
        return jnp.max(jnp.sum(d * d, -1))

    rebuild = any_member(jnp.maximum(moved(grain, pairs.reference_grain),
                                     moved(member, pairs.reference_member)) > (0.5 * skin) ** 2, axis_name)

    def build(p):
        idx, overflow = _build_body_pairs(displacement, grain, member, reach, p.pool, p.idx.shape[1])
        return BodyPairs(idx, grain, member, p.overflow | overflow, p.pool)

    return jax.lax.cond(rebuild, build, lambda p: p, pairs), rebuild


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
