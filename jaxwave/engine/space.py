"""Boundaries: lateral x and z periodic with width L (or free); y never wraps.

A space is a pair ``(displacement, shift)`` as in jax-md. Both broadcast over
leading axes, so the same functions serve single pairs (inside jax-md's
neighbour search) and whole (N, K, 3) neighbour rows (in the force kernel).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

LATERAL_AXES = (0, 2)
PERIODIC = np.array([axis in LATERAL_AXES for axis in range(3)])   # over (x, y, z)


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
        return jnp.where(PERIODIC, minimum_image(dr, lateral_width), dr)

    def shift(r, dr, **unused):
        return wrap(r + dr, lateral_width)

    return displacement, shift


def minimum_image(d, lateral_width: float | None):
    """A difference ``d`` (m) along a periodic axis of width L, folded into
    [-L/2, L/2]; unchanged if L is None."""
    if lateral_width is None:
        return d
    return d - lateral_width * jnp.round(d * (1.0 / lateral_width))


def wrap(position, lateral_width: float | None):
    """Positions with x and z wrapped into [0, L); unchanged if L is None."""
    if lateral_width is None:
        return position
    # floor, not jnp.mod (a scalar fmod call per element on CPU), and a
    # select, not ``.at[..., axes].set`` (a gather and a scatter).
    wrapped = position - lateral_width * jnp.floor(position * (1.0 / lateral_width))
    return jnp.where(PERIODIC, wrapped, position)
