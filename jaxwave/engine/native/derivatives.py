"""The compiled contact call's derivatives: a tangent call and its transpose.

The JVP of the contact call is a JAX primitive, ``contact_tangents``,
lowered to the C++ tangent call (``tangent.h``): linear in its tangent
arguments, evaluated along all the directions of a ``vmap`` at once (so
``jax.jacfwd`` over k parameters is one pass with k tangents per contact).
Its transpose rule is the C++ adjoint call (``adjoint.h``), so reverse mode
runs compiled code too. The arguments and results are named here, in the
order the C++ reads them.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax.custom_derivatives import SymbolicZero
from jax.extend.core import Primitive
from jax.interpreters import ad, batching, mlir

TANGENT_TARGET = "jaxwave_contacts_tangent"
ADJOINT_TARGET = "jaxwave_contacts_adjoint"

# The contact call's arguments and results (contacts.cc, tangent.h, adjoint.h).
PRIMAL_ARGS = ("params", "position", "velocity", "angular_velocity", "radius", "inverse_mass",
               "member_inverse_mass", "idx", "body_idx", "history", "wall_history", "body_history")
LINEAR_ARGS = tuple(name for name in PRIMAL_ARGS if name not in ("idx", "body_idx"))
RESULTS = ("force", "torque", "history", "wall_history", "body_history", "pair_energy", "wall_energy", "virial",
           "wall_force", "max_strain")


def _dense(t):
    """A tangent as an array, or None where it is a symbolic zero."""
    return None if t is None or isinstance(t, SymbolicZero) else t


def linear_arguments(arrays: dict, primals, tangents, params_of) -> dict:
    """The tangents of the call's arguments ``arrays`` (by name), from the
    tangents of ``compiled_contacts``'s ``primals``: (0,) where a tangent is
    zero (the call skips it); ``params_of(material)`` gives the (7,) law."""
    material, _, _, mass, _ = primals
    d_material, d_inputs, d_radius, d_mass, d_member = tangents
    empty = jnp.zeros((0,), arrays["position"].dtype)
    out = dict.fromkeys(LINEAR_ARGS, empty)
    leaves = jax.tree.leaves(d_material, is_leaf=lambda t: isinstance(t, SymbolicZero))
    if any(_dense(t) is not None for t in leaves):
        dense = jax.tree.map(lambda t, m: jnp.zeros_like(m) if isinstance(t, SymbolicZero) else t,
                             d_material, material, is_leaf=lambda t: isinstance(t, SymbolicZero))
        out["params"] = jax.jvp(params_of, (material,), (dense,))[1]
    for name in ("position", "velocity", "angular_velocity", "history", "wall_history", "body_history"):
        t = _dense(getattr(d_inputs, name))
        if t is not None and arrays[name].size:
            out[name] = t
    if _dense(d_radius) is not None:
        out["radius"] = d_radius
    if _dense(d_mass) is not None:
        out["inverse_mass"] = -d_mass / mass**2
    if _dense(d_member) is not None and arrays["member_inverse_mass"].size:
        out["member_inverse_mass"] = d_member
    return out


class InputTangents:
    """The input histories' tangents, zeros where symbolic (for the fields a
    call passes through): ``wall_history``, ``body_history``."""

    def __init__(self, inputs, tangents):
        for name in ("wall_history", "body_history"):
            primal, t = getattr(inputs, name), _dense(getattr(tangents, name, None))
            setattr(self, name, None if primal is None else (jnp.zeros_like(primal) if t is None else t))


def _tangent_call(*args, shapes, attributes):
    call = jax.ffi.ffi_call(TANGENT_TARGET, tuple(jax.ShapeDtypeStruct(s, d) for s, d in shapes))
    return call(*args, **dict(attributes))


def _adjoint_call(residuals, cotangents, linear_shapes, attributes):
    call = jax.ffi.ffi_call(ADJOINT_TARGET, tuple(jax.ShapeDtypeStruct(s, d) for s, d in linear_shapes),
                            vmap_method="sequential")
    return call(*residuals, *cotangents, **dict(attributes))


contact_tangents_p = Primitive("jaxwave_contact_tangents")
contact_tangents_p.multiple_results = True
contact_tangents_p.def_impl(_tangent_call)
contact_tangents_p.def_abstract_eval(
    lambda *args, shapes, attributes: [jax.core.ShapedArray(s, d) for s, d in shapes])
mlir.register_lowering(contact_tangents_p, mlir.lower_fun(_tangent_call, multiple_results=True), platform="cpu")


def contact_tangents(arrays: dict, linear: dict, shapes, attributes: dict) -> tuple:
    """The tangents of the call's results (:data:`RESULTS` but the strain)
    from the primal ``arrays`` and the ``linear`` tangents (by name);
    ``shapes``: the results' ShapeDtypeStructs."""
    return tuple(contact_tangents_p.bind(
        *(arrays[name] for name in PRIMAL_ARGS), *(linear[name] for name in LINEAR_ARGS),
        shapes=tuple((tuple(s.shape), np.dtype(s.dtype)) for s in shapes),
        attributes=tuple(sorted(attributes.items()))))


def _batch(args, dims, *, shapes, attributes):
    """A batched tangent call: the vmapped axis first on every argument (size
    1 where unmapped), which the C++ reads as a leading batch dimension."""
    size = next(a.shape[d] for a, d in zip(args, dims) if d is not batching.not_mapped)
    moved = [a[None] if d is batching.not_mapped else jnp.moveaxis(a, d, 0) for a, d in zip(args, dims)]
    out = contact_tangents_p.bind(*moved, shapes=tuple(((size, *s), d) for s, d in shapes), attributes=attributes)
    return out, [0] * len(out)


batching.primitive_batchers[contact_tangents_p] = _batch


def _transpose(cotangents, *args, shapes, attributes):
    """The adjoint call: the cotangents of the tangent arguments. Under vmap
    (leading batch dimensions) it runs member by member, and the cotangent
    of an argument broadcast along a batch dimension is summed there."""
    n = len(PRIMAL_ARGS)
    residuals, linear = args[:n], args[n:]
    cotangents = [jnp.zeros(s, d) if type(c) is ad.Zero else c for c, (s, d) in zip(cotangents, shapes)]
    batch = len(shapes[0][0]) - 2
    batch_shape = shapes[0][0][:batch]

    def aval(x):
        return x.aval if ad.is_undefined_primal(x) else jax.typeof(x)

    member_shapes = tuple((tuple(aval(x).shape[batch:]), aval(x).dtype) for x in linear)
    adjoint = functools.partial(_adjoint_call, linear_shapes=member_shapes, attributes=attributes)
    for _ in range(batch):
        adjoint = jax.vmap(adjoint)
    full = [jnp.broadcast_to(r, batch_shape + r.shape[batch:]) for r in residuals]
    bars = adjoint(full, cotangents)
    out = []
    for x, bar in zip(linear, bars):
        if not ad.is_undefined_primal(x):
            out.append(None)
            continue
        shape = aval(x).shape
        summed = tuple(d for d in range(batch) if shape[d] == 1 and batch_shape[d] != 1)
        out.append(jnp.sum(bar, axis=summed, keepdims=True) if summed else bar)
    return [None] * n + out


ad.primitive_transposes[contact_tangents_p] = _transpose
