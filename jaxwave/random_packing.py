"""Random dense packings for tests and benchmarks (not the paper's protocol).

Grains are placed at random in a periodic column of width L above a wall,
then pushed apart by FIRE minimisation (jax-md) of a harmonic overlap
energy until the largest overlap is below ``max_overlap`` of the smaller
radius. The paper's preparation (lattice, settling, piston) is a separate,
physical protocol.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .engine import jaxmd
from .engine.space import column_space


def random_packing(n: int, lateral_width: float = 0.15, radius_range=(0.01, 0.015),
                   packing_fraction: float = 0.58, seed: int = 0, max_overlap: float = 1e-3,
                   max_iterations: int = 20000):
    """Positions (n, 3) and radii (n,) of a random packing (m).

    The column is periodic in x and z with width ``lateral_width``; y spans
    [0, H] with H set by ``packing_fraction``; every grain lies above y = 0.
    """
    if not 0 < packing_fraction < 0.64:
        raise ValueError(f"packing_fraction must be in (0, 0.64), got {packing_fraction}")
    minimize, partition = jaxmd.module("minimize"), jaxmd.module("partition")
    rng = np.random.default_rng(seed)
    radius = rng.uniform(radius_range[0], radius_range[1], n)
    height = (4.0 / 3.0) * np.pi * np.sum(radius**3) / (packing_fraction * lateral_width**2)
    position = rng.uniform(0.0, 1.0, (n, 3)) * np.array([lateral_width, height, lateral_width])
    displacement, shift = column_space(lateral_width)
    r = jnp.asarray(radius)
    cutoff = 2 * radius_range[1] * 1.1
    box = jnp.asarray([lateral_width, height + 2 * cutoff, lateral_width])
    fns = partition.neighbor_list(displacement, box, cutoff, dr_threshold=0.1 * cutoff,
                                  capacity_multiplier=1.5)

    def energy(x, neighbor):
        j = neighbor.idx
        valid = j < n
        jj = jnp.where(valid, j, 0)
        dr = displacement(x[:, None, :], x[jj])
        dist = jnp.sqrt(jnp.sum(dr * dr, -1) + 1e-30)
        gap = jnp.where(valid, r[:, None] + r[jj] - dist, 0.0)
        pair = 0.25 * jnp.sum(jnp.maximum(gap, 0.0) ** 2)
        below = jnp.maximum(r - x[:, 1], 0.0)
        above = jnp.maximum(x[:, 1] + r - height, 0.0)
        return pair + 0.5 * jnp.sum(below**2 + above**2)

    def worst(x, neighbor):
        j = neighbor.idx
        valid = j < n
        jj = jnp.where(valid, j, 0)
        dr = displacement(x[:, None, :], x[jj])
        dist = jnp.sqrt(jnp.sum(dr * dr, -1))
        gap = jnp.where(valid, (r[:, None] + r[jj] - dist) / jnp.minimum(r[:, None], r[jj]), 0.0)
        return jnp.maximum(jnp.max(gap), jnp.max((r - x[:, 1]) / r))

    init_fn, apply_fn = minimize.fire_descent(energy, shift, dt_start=1e-3, dt_max=1e-2)
    steps = fire_steps(apply_fn, 500)

    @jax.jit
    def relax(state, neighbor):
        state, neighbor = steps(state, neighbor)
        return state, neighbor, worst(state.position, neighbor)

    x = jnp.asarray(position)
    neighbor = fns.allocate(x)
    state = init_fn(x, neighbor=neighbor)
    for _ in range(max_iterations // 500):
        state, neighbor, w = relax(state, neighbor)
        if neighbor.did_buffer_overflow:
            neighbor = fns.allocate(state.position)
            continue
        if float(w) < max_overlap:
            break
    else:
        raise RuntimeError(f"random_packing did not relax below {max_overlap} in {max_iterations} iterations")
    return np.asarray(state.position), radius


def fire_steps(apply_fn, length: int):
    """``steps(state, neighbor) -> (state, neighbor)``: ``length`` steps of a
    jax-md minimiser's ``apply_fn``, the neighbour list updated before each
    (traceable; the caller checks ``neighbor.did_buffer_overflow``)."""
    def steps(state, neighbor):
        def body(carry, _):
            s, nb = carry
            nb = nb.update(s.position)
            return (apply_fn(s, neighbor=nb), nb), None
        return jax.lax.scan(body, (state, neighbor), None, length=length)[0]
    return steps
