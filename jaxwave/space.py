"""Boundaries: lateral x and z periodic with width L (or free); y never wraps.

A space is a pair ``(displacement, shift)`` as in jax-md. Both broadcast over
leading axes, so the same functions serve single pairs (inside jax-md's
neighbour search) and whole (N, K, 3) neighbour rows (in the force kernel).
"""

from __future__ import annotations

import jax.numpy as jnp

LATERAL_AXES = (0, 2)


def column_space(lateral_width: float | None):
    """Displacement ``r_a - r_b`` and shift for a column along y.

    Args:
      lateral_width: L, m: x and z are periodic in [0, L). None: all axes free.

    Returns:
      ``(displacement, shift)``: ``displacement(ra, rb) -> (..., 3)`` is the
      minimum-image vector from b to a; ``shift(r, dr)`` moves and wraps.
    """
    if lateral_width is None:
        return (lambda ra, rb, **unused: ra - rb), (lambda r, dr, **unused: r + dr)

    def displacement(ra, rb, **unused):  # jax-md passes keyword arguments
        dr = ra - rb
        periodic = jnp.asarray([1.0, 0.0, 1.0], dr.dtype)
        return dr - periodic * lateral_width * jnp.round(dr / lateral_width)

    def shift(r, dr, **unused):
        return wrap(r + dr, lateral_width)

    return displacement, shift


def wrap(position, lateral_width: float | None):
    """Positions with x and z wrapped into [0, L); unchanged if L is None."""
    if lateral_width is None:
        return position
    wrapped = jnp.mod(position, lateral_width)
    return position.at[..., LATERAL_AXES].set(wrapped[..., LATERAL_AXES])
