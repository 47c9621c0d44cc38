"""FIRE energy minimisation (Bitzek et al. 2006) at a fixed time step.

FIRE runs on top of the velocity-Verlet step: after each step it steers the
free velocities towards the accelerations, mixing with ``alpha``, and
stops every free particle (and slab) after an uphill step (power F.v < 0).
Its state is ``(alpha, steps since the last uphill step)``.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax.numpy as jnp

FIRE_ALPHA, FIRE_SHRINK, FIRE_DELAY = 0.1, 0.99, 5


class Fire(NamedTuple):
    """init() -> (2,) FIRE state; steer(fire, velocity, force, body_velocity,
    body_force, mass, body_mass) -> (velocity, body_velocity, fire)."""

    init: Callable
    steer: Callable


def fire_fn(free, slab_mask, dtype) -> Fire:
    """FIRE over the particles where ``free`` (N, 1) bool and the body axes
    where ``slab_mask`` (B, 3) is 1."""
    def init():
        return jnp.asarray([FIRE_ALPHA, 0.0], dtype)

    def steer(fire, velocity, f, body_velocity, body_f, m, mb):
        a = jnp.where(free, f / m[:, None], 0.0)
        v = jnp.where(free, velocity, 0.0)
        a_b = slab_mask * body_f / (1.0 if mb is None else mb[:, None])
        v_b = slab_mask * body_velocity
        power = jnp.sum(f * v) + jnp.sum(body_f * v_b)
        v_norm = jnp.sqrt(jnp.sum(v**2) + jnp.sum(v_b**2))
        a_norm = jnp.sqrt(jnp.sum(a**2) + jnp.sum(a_b**2))
        alpha, since = fire[0], fire[1]
        mix = alpha * v_norm / jnp.where(a_norm > 0, a_norm, 1.0)
        downhill = power > 0
        keep = jnp.where(downhill, 1.0 - alpha, 0.0)
        velocity = jnp.where(free, keep * velocity + jnp.where(downhill, mix, 0.0) * a, velocity)
        body_velocity = jnp.where(slab_mask > 0, keep * body_velocity + jnp.where(downhill, mix, 0.0) * a_b,
                                  body_velocity)
        since = jnp.where(downhill, since + 1, 0.0)
        alpha = jnp.where(downhill, jnp.where(since > FIRE_DELAY, alpha * FIRE_SHRINK, alpha), FIRE_ALPHA)
        return velocity, body_velocity, jnp.stack([alpha, since])

    return Fire(init, steer)
