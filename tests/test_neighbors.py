"""Neighbour rows against a brute-force search."""

import jax.numpy as jnp
import numpy as np

from jaxwave.engine.neighbors import allocate_grain_rows, grain_neighbor_fns
from jaxwave.engine.space import column_space

WIDTH = 0.15


def dropped_grains(n, seed):
    """``n`` grains dropped at random into the column at packing 0.58
    (overlaps allowed: rows are about reach, not contact)."""
    rng = np.random.default_rng(seed)
    radius = rng.uniform(0.01, 0.015, n)
    height = 4 / 3 * np.pi * np.sum(radius**3) / (0.58 * WIDTH**2)
    return rng.uniform(0.0, 1.0, (n, 3)) * np.array([WIDTH, height, WIDTH]), radius


def dropped_rows(n, seed, skin):
    """:func:`dropped_grains` and their grain rows with ``skin`` (m)."""
    position, radius = dropped_grains(n, seed)
    displacement, _ = column_space(WIDTH)
    box = np.array([WIDTH, position[:, 1].max() + 0.05, WIDTH])
    fns = grain_neighbor_fns(displacement, box, 2 * radius.max() + skin, skin, 1.25)
    return position, radius, allocate_grain_rows(fns, jnp.asarray(position), jnp.asarray(radius), skin,
                                                 displacement)


def test_rows_hold_exactly_the_partners_within_reach_in_jax_md_order():
    position, radius, rows = dropped_rows(300, seed=3, skin=0.003)
    skin = 0.003
    idx, candidates = np.asarray(rows.idx), np.asarray(rows.neighbors.idx)
    n = len(radius)
    # Brute force with the minimum image in numpy.
    d = position[:, None, :] - position[None, :, :]
    d[..., [0, 2]] -= WIDTH * np.round(d[..., [0, 2]] / WIDTH)
    near = np.linalg.norm(d, axis=-1) < radius[:, None] + radius[None, :] + skin
    np.fill_diagonal(near, False)
    assert not bool(rows.did_overflow)
    for i in range(n):
        row = idx[i][idx[i] < n]
        assert set(row) == set(np.flatnonzero(near[i])), i
        assert np.all(idx[i][len(row):] == n)          # padding only at the end
        order = [list(candidates[i]).index(j) for j in row]
        assert order == sorted(order)                  # jax-md's order kept
