"""The contact kernel compiled for the CPU, as one XLA custom call.

``contacts.cc`` computes what :func:`jaxwave.engine.forces.contact_forces`
does (grain rows, the floor, the rigid-body member rows): each row
evaluates every partner it touches from its own side, as the XLA kernel
does (the arithmetic is antisymmetric term by term, so a pair's two
evaluations and its two history copies are exact opposites), partners that
do not touch skipped, the rows split over XLA's intra-op threads with every
sum in a fixed order. :func:`compiled_contacts` is the call with its own
derivatives: a ``jax.custom_jvp`` whose rule is the compiled tangent call,
transposed by the compiled adjoint call in reverse mode
(:mod:`jaxwave.engine.native.derivatives`), each agreeing with the XLA
kernel's derivatives to rounding (tests/test_native.py).

How it is built and loaded: :mod:`jaxwave.engine.native.build`. Any
backend but the CPU keeps the XLA kernel.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from ...material import effective_modulus, effective_shear_modulus
from . import derivatives
from .build import load_library, requested_kernel
from .derivatives import PRIMAL_ARGS, RESULTS

TARGET = "jaxwave_contacts"
SYMBOLS = {TARGET: "JaxwaveContacts", derivatives.TANGENT_TARGET: "JaxwaveContactsTangent",
           derivatives.ADJOINT_TARGET: "JaxwaveContactsAdjoint"}
DAMPING_CODES = {None: 0, "viscoelastic": 1, "tsuji": 2, "coeff_restitution": 3}


@functools.cache
def available() -> bool:
    """Whether the compiled kernel is in use in this process: asked for, a CPU
    backend, and compiled and registered (built once per machine)."""
    if requested_kernel() != "native" or jax.default_backend() != "cpu":
        return False
    library = load_library()
    if library is None:
        return False
    for target, symbol in SYMBOLS.items():
        jax.ffi.register_ffi_target(target, jax.ffi.pycapsule(getattr(library, symbol)), platform="cpu")
    return True


def _params(material, kernel, dtype):
    """(7,) e_eff, g_eff, mu, damping coefficient, x_gamma_t, dt, L (0: not periodic)."""
    values = (effective_modulus(material), effective_shear_modulus(material), material.friction,
              material.damping_coefficient, material.tangential_damping, kernel.dt, kernel.lateral_width or 0.0)
    return jnp.stack([jnp.asarray(v, dtype) for v in values])


def _shapes(terms, inputs, with_energy: bool):
    """The custom call's output shapes, (0,) for the outputs a scene lacks."""
    n_particles, n = inputs.position.shape[0], terms.n_grains
    dtype, f = inputs.position.dtype, terms.frictional
    none = (0,)
    bodies = inputs.body_idx.shape if terms.n_bodies else None
    return tuple(jax.ShapeDtypeStruct(s, dtype) for s in (
        (n_particles, 3), (n_particles, 3) if f else none, inputs.grain_rows.idx.shape + (3,) if f else none,
        (n, 3) if f and terms.wall else none, bodies + (3,) if f and bodies else none,
        (n_particles,) if with_energy else none, (n,) if with_energy and terms.wall else none,
        (n_particles,) if with_energy else none, (), () if with_energy else none))


def _arrays(material, kernel, inputs, radius, mass, member_inverse_mass) -> dict:
    """The custom calls' primal arguments, by name in :data:`PRIMAL_ARGS`'s
    order: (0,) (rows (0, 0)) for what a scene lacks."""
    terms = kernel.terms
    dtype = inputs.position.dtype
    empty = jnp.zeros((0,), dtype)

    def given(x, present=True):
        return x if present and x is not None else empty

    frictional, bodies = terms.frictional, bool(terms.n_bodies)
    return dict(params=_params(material, kernel, dtype), position=inputs.position, velocity=inputs.velocity,
                angular_velocity=given(inputs.angular_velocity, frictional), radius=radius, inverse_mass=1.0 / mass,
                member_inverse_mass=given(member_inverse_mass, bodies), idx=inputs.grain_rows.idx.astype(jnp.int32),
                body_idx=inputs.body_idx.astype(jnp.int32) if bodies else jnp.zeros((0, 0), jnp.int32),
                history=given(inputs.history, frictional), wall_history=given(inputs.wall_history,
                                                                              frictional and terms.wall),
                body_history=given(inputs.body_history, frictional and bodies))


def attributes(material, kernel, with_energy: bool) -> dict:
    """The custom calls' attributes: which terms the scene has."""
    terms = kernel.terms
    return dict(damping=DAMPING_CODES[material.damping], frictional=int(terms.frictional), wall=int(terms.wall),
                energy=int(with_energy))


def _fields(kernel, inputs, out, with_energy: bool) -> tuple:
    """The call's results as the fields of ``Contacts``: None for what the
    scene lacks, the input histories where it has no new ones."""
    terms = kernel.terms
    f, bodies = terms.frictional, bool(terms.n_bodies)
    force, torque, history, wall_history, body_history, pair_energy, wall_energy, virial, wall_force, strain = out
    return (force, torque if f else None, history if f else None,
            wall_history if f and terms.wall else inputs.wall_history,
            body_history if f and bodies else inputs.body_history,
            pair_energy if with_energy else None, wall_energy if with_energy and terms.wall else None,
            virial if with_energy else None, wall_force, strain if with_energy else None)


def _call(material, kernel, inputs, radius, mass, member_inverse_mass, with_energy: bool):
    """:func:`jaxwave.engine.forces.contact_forces` as the custom call: the
    fields of its ``Contacts``, in order."""
    arrays = _arrays(material, kernel, inputs, radius, mass, member_inverse_mass)
    # With friction the new grain history is written over the old one (a row
    # reads its own slots' history before it writes them): no copy per step.
    aliases = {PRIMAL_ARGS.index("history"): RESULTS.index("history")} if kernel.terms.frictional else None
    call = jax.ffi.ffi_call(TARGET, _shapes(kernel.terms, inputs, with_energy), vmap_method="sequential",
                            input_output_aliases=aliases)
    out = call(*(arrays[name] for name in PRIMAL_ARGS), **attributes(material, kernel, with_energy))
    return _fields(kernel, inputs, out, with_energy)


def compiled_contacts(material, kernel, inputs, radius, mass, member_inverse_mass, with_energy: bool) -> tuple:
    """The fields of :func:`jaxwave.engine.forces.contact_forces`'s result
    (a tuple) from the custom call, differentiable in forward and reverse
    mode through the tangent and adjoint calls
    (:mod:`jaxwave.engine.native.derivatives`)."""

    @jax.custom_jvp
    def native(material, inputs, radius, mass, member_inverse_mass):
        return _call(material, kernel, inputs, radius, mass, member_inverse_mass, with_energy)

    @functools.partial(native.defjvp, symbolic_zeros=True)
    def _jvp(primals, tangents):
        material, inputs, radius, mass, member_inverse_mass = primals
        out = _call(material, kernel, inputs, radius, mass, member_inverse_mass, with_energy)
        arrays = _arrays(material, kernel, inputs, radius, mass, member_inverse_mass)
        linear = derivatives.linear_arguments(arrays, primals, tangents, lambda m: _params(m, kernel, mass.dtype))
        shapes = _shapes(kernel.terms, inputs, with_energy)[:len(RESULTS) - 1]
        d = derivatives.contact_tangents(arrays, linear, shapes, attributes(material, kernel, with_energy))
        d_strain = None if out[-1] is None else jnp.zeros_like(out[-1])
        return out, _fields(kernel, derivatives.InputTangents(primals[1], tangents[1]), (*d, d_strain),
                            with_energy)

    return native(material, inputs, radius, mass, member_inverse_mass)
