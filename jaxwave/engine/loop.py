"""The host loop over an engine's chunks, shared by single runs and batches.

:func:`drive` starts the state, then runs jitted chunks of records. After
each call it checks the neighbour rows: on overflow it grows them and runs
the same start again, so no returned number was computed on an overflowed
list; after each chunk it lets the caller raise on a NaN or a lost grain.
:func:`scan_chunks` is the traced counterpart for differentiable runs: the
same chunks in a ``lax.scan``, with checkpoints, and overflow reported as a
flag instead of re-run.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from .neighbors import overflowed


@dataclasses.dataclass(frozen=True, eq=False)
class Drive:
    """What :func:`drive` returns: the final state, the start record, the
    chunks' records (numpy, as the chunk returned them) and the number of
    row reallocations."""

    state: object
    first: object
    records: list
    reallocations: int


def chunk_plan(n_records: int, records_per_chunk: int) -> list[int]:
    """Chunk sizes (records) covering ``n_records``: full chunks, then the rest."""
    sizes = [records_per_chunk] * (n_records // records_per_chunk)
    if n_records % records_per_chunk:
        sizes.append(n_records % records_per_chunk)
    return sizes


def drive(init: Callable, chunk: Callable, grow: Callable, check: Callable, rows, plan,
          progress: Callable = lambda n: None) -> Drive:
    """Run ``init(grain_rows, body_rows) -> (state, record)``, then
    ``chunk(state, n_records) -> (state, records)`` for each size in ``plan``.

    ``grow(state, overflowed_state, grains, bodies) -> state``: ``state`` with
    larger rows where ``overflowed_state`` ran out of room; ``check(state)``
    raises on a failed state; ``progress(n_records)`` after each chunk."""
    reallocations = 0
    while True:
        state, first = init(*rows)
        grains, bodies = overflowed(state)
        if not (grains or bodies):
            break
        reallocations += 1
        state = grow(state, state, grains, bodies)
        rows = (state.contacts.grains, state.contacts.bodies)
    out = []
    for n_records in plan:
        while True:
            new_state, rec = chunk(state, n_records)
            grains, bodies = overflowed(new_state)
            if not (grains or bodies):
                break
            reallocations += 1
            state = grow(state, new_state, grains, bodies)
        state = new_state
        check(state)
        out.append(jax.tree_util.tree_map(np.asarray, rec))
        progress(n_records)
    jax.block_until_ready(state.position)
    return Drive(state, first, out, reallocations)


def run_failed(state):
    """() bool, traced: the rows overflowed or a grain was lost (the run's
    numbers are not to be used)."""
    rows = state.contacts
    bad = jnp.any(rows.grains.did_overflow) | (state.error[0] >= 0)
    if rows.bodies is not None:
        bad = bad | jnp.any(rows.bodies.overflow)
    return bad


def scan_chunks(chunk: Callable, state, args: tuple, n_chunks: int, records_per_chunk: int):
    """``n_chunks`` chunks of ``chunk(state, *args, n_records=...) -> (state,
    records)`` in one ``lax.scan``, each a ``jax.checkpoint`` (reverse mode
    keeps one state per chunk); the records stacked as
    (n_chunks * records_per_chunk, ...)."""
    one_chunk = jax.checkpoint(lambda s, args: chunk(s, *args, n_records=records_per_chunk))
    state, recs = jax.lax.scan(lambda s, _: one_chunk(s, args), state, None, length=n_chunks)
    return state, jax.tree_util.tree_map(lambda x: x.reshape((-1,) + x.shape[2:]), recs)
