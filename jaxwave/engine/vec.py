"""3-vectors as ``(x, y, z)`` tuples of equally shaped arrays.

The frictionless force kernel does its vector algebra on components. XLA's
CPU backend then sees only elementwise work on (rows, slots) arrays and
fuses a contact evaluation with its gathers and its row sums into one loop;
with (..., 3) arrays it materialises the gathered rows and each reduction
over the axis of 3 (``jaxwave.engine.forces._grain_rows``; docs/performance.md).
"""

from __future__ import annotations

import jax.numpy as jnp


def of(a):
    """The components of an (..., 3) array."""
    return a[..., 0], a[..., 1], a[..., 2]


def gathered(a, idx):
    """The components of ``a[idx]`` for (P, 3) ``a``: three 1-D gathers."""
    return a[:, 0][idx], a[:, 1][idx], a[:, 2][idx]


def stacked(v):
    """The (..., 3) array of components ``v``."""
    return jnp.stack(v, -1)


def add(a, b):
    return tuple(x + y for x, y in zip(a, b))


def sub(a, b):
    return tuple(x - y for x, y in zip(a, b))


def scale(s, a):
    """s a for a scalar (array) s."""
    return tuple(s * x for x in a)


def dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def cross(a, b):
    """a x b."""
    return a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]


def where(condition, a, b):
    """Componentwise ``jnp.where`` (``b`` may be a scalar)."""
    b = b if isinstance(b, tuple) else (b, b, b)
    return tuple(jnp.where(condition, x, y) for x, y in zip(a, b))
