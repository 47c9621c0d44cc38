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
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np


def grain_neighbor_fns(displacement, box, cutoff: float, skin: float, capacity_multiplier: float):
    """jax-md Dense neighbour list of grains within ``cutoff`` (m; includes
    the skin), rebuilt when a grain has moved more than ``skin / 2``."""
    from jax_md import partition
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
    too narrow at some rebuild since allocation. pair_slot, slot_pair: the
    rows as a list of pairs, each pair once (see :func:`pair_layout`).
    """

    idx: jax.Array
    neighbors: "jax_md.partition.NeighborList"
    overflow: jax.Array
    pair_slot: jax.Array
    slot_pair: jax.Array

    @property
    def did_overflow(self):
        return self.overflow | self.neighbors.did_buffer_overflow


def pair_layout(idx):
    """The rows ``idx`` (n, K) as a list of P = n K // 2 pairs, each pair once.

    Returns ``(pair_slot, slot_pair)``. pair_slot (P,): the flat slot
    ``i K + k`` of each pair (i, j = idx[i, k]) with i < j, in row order;
    unused pairs hold n K. slot_pair (n, K): for each slot, where its contact
    is in a pair-side list ``[P values from i's side, P from j's side, 0]``:
    p for the slot of pair p, P + p for its mirror slot in j's row, 2 P for
    padding. Symmetric rows hold at most n K / 2 pairs, so P never overflows.
    """
    n, k = idx.shape
    p = n * k // 2
    row = jnp.arange(n)[:, None]
    upper = (idx > row) & (idx < n)
    pair = (jnp.cumsum(upper.reshape(-1)) - 1).reshape(n, k)
    pair_slot = jnp.full((p,), n * k, jnp.int32).at[jnp.where(upper, pair, p).reshape(-1)].set(
        jnp.arange(n * k, dtype=jnp.int32), mode="drop")
    partner = jnp.where(idx < n, idx, 0)
    mirror = idx[partner] == row[..., None]                  # (n, K, K): i in the partner's row
    mirror_pair = jnp.take_along_axis(pair[partner], jnp.argmax(mirror, -1)[..., None], -1)[..., 0]
    lower = (idx < row) & jnp.any(mirror, -1)
    slot_pair = jnp.where(upper, pair, jnp.where(lower, p + mirror_pair, 2 * p))
    return pair_slot, slot_pair.astype(jnp.int32)


def _rows(idx, neighbors, overflow) -> "GrainRows":
    return GrainRows(idx, neighbors, overflow, *pair_layout(idx))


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
    # where the running count of near partners reaches s + 1 (5x faster
    # than a stable argsort of each row on CPU).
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
    from jax_md import partition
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
    return jnp.einsum("rnk,rkd->rnd", match.astype(history.dtype), history)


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
