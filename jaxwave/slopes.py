"""The slopes of a function of a short parameter vector, one way or another.

:func:`jacobian` gives J = d f / d z (n, p) of ``f: (p,) -> (n,)`` by forward
mode (one pass carrying the p tangents together: the compiled contact
kernel evaluates them as lanes of one call), reverse mode (one sweep per
output), or central differences ``(f(z + h e_k) - f(z - h e_k)) / 2h``, which
need 2p calls of ``f`` and no tracing (forward runs of a simulation do).
:func:`forward_gradient` makes a scalar function's ``jax.grad`` take the
forward-mode route, what an optimiser over a few parameters wants.
The sensitivity table, the inversion and the examples take their slopes
here.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

METHODS = ("forward", "reverse")


def check_method(method) -> None:
    """``method`` is "forward", "reverse" or a central-difference step in (0, 1)."""
    is_step = isinstance(method, (int, float)) and not isinstance(method, bool) and 0 < method < 1
    if method not in METHODS and not is_step:
        raise ValueError(f'slopes must be "forward", "reverse" or a central-difference step in (0, 1), '
                         f'got {method!r}')


def _differentiated(out):
    """The array of ``f``'s output that is differentiated: the output, or its
    first element where ``f`` returns a tuple (the rest rides along)."""
    return out[0] if isinstance(out, tuple) else out


def jacobian_fn(f: Callable, method="forward") -> Callable:
    """``at(z) -> (J (n, p), f(z))``: :func:`jacobian` of ``f`` by "forward"
    or "reverse" mode, compiled once for every ``z`` of one shape."""
    check_method(method)
    if method not in METHODS:
        raise ValueError(f"jacobian_fn takes a mode {METHODS}, got {method!r}: central differences call f "
                         "as it is (jacobian)")
    transform = jax.jacfwd if method == "forward" else jax.jacrev
    compiled = jax.jit(transform(lambda q: (lambda o: (_differentiated(o), o))(f(q)), has_aux=True))

    def at(z):
        jac, out = compiled(jnp.asarray(z))
        return jnp.reshape(jac, (-1, jnp.shape(z)[0])), out

    return at


def jacobian(f: Callable, z, method="forward", *, value: bool = True):
    """(J (n, p), f(z)) at ``z`` (p,) by ``method``: "forward" or "reverse"
    (jitted), or a step h in (0, 1) for central differences (``f`` called
    eagerly at z +- h e_k, and once more at z unless ``value=False``, which
    then returns None for f(z)). ``f`` returns an array, or a tuple whose
    first element is the array differentiated."""
    check_method(method)
    z = jnp.asarray(z)
    if method in METHODS:
        return jacobian_fn(f, method)(z)
    columns = []
    for k in range(z.shape[0]):
        step = jnp.zeros_like(z).at[k].set(method)
        high, low = (np.asarray(_differentiated(f(z + sign * step))) for sign in (1, -1))
        with np.errstate(invalid="ignore"):             # inf - inf (an observable that is inf at both)
            columns.append((high - low).reshape(-1) / (2 * method))
    return np.stack(columns, axis=1), (f(z) if value else None)


def forward_gradient(f: Callable) -> Callable:
    """``f(z) -> ()``, for z a short vector (p,), with its gradient computed
    in forward mode (:func:`jacobian`: one pass carrying p tangents, nothing
    stored along the run): ``jax.grad`` of the result takes that route
    instead of the reverse sweep (their costs: docs/performance.md). The
    result is differentiable in reverse mode only (a ``jax.custom_vjp``)."""

    @jax.custom_vjp
    def wrapped(z):
        return f(z)

    def forward(z):
        slopes, value = jax.jacfwd(lambda q: (lambda v: (v, v))(f(q)), has_aux=True)(z)
        return value, slopes

    def backward(slopes, cotangent):
        return (cotangent * slopes,)

    wrapped.defvjp(forward, backward)
    return wrapped
