"""The contact kernel compiled for the CPU, as one XLA custom call.

``contacts.cc`` computes what :func:`jaxwave.engine.forces.contact_forces`
does (grain rows, the floor, the rigid-body member rows): each row
evaluates every partner it touches from its own side, as the XLA kernel
does (the arithmetic is antisymmetric term by term, so a pair's two
evaluations and its two history copies are exact opposites), partners that
do not touch skipped, the rows split over XLA's intra-op threads with every
sum in a fixed order. Its derivatives are the XLA kernel's:
:func:`contact_forces_fn` wraps it in a ``jax.custom_jvp`` whose rule is
the XLA kernel's JVP, so forward and reverse mode are those of the
pure-JAX code, values included.

How it is built and loaded: :mod:`jaxwave.engine.native.build`. Any
backend but the CPU keeps the XLA kernel.
"""

from __future__ import annotations

import functools
from typing import Callable

import jax
import jax.numpy as jnp

from ...material import effective_modulus, effective_shear_modulus
from .build import load_library, requested_kernel

TARGET = "jaxwave_contacts"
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
    jax.ffi.register_ffi_target(TARGET, jax.ffi.pycapsule(library.JaxwaveContacts), platform="cpu")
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


def _call(material, kernel, inputs, radius, mass, member_inverse_mass, with_energy: bool):
    """:func:`jaxwave.engine.forces.contact_forces` as the custom call: the
    fields of its ``Contacts``, in order."""
    terms = kernel.terms
    dtype = inputs.position.dtype
    empty = jnp.zeros((0,), dtype)
    no_rows = jnp.zeros((0, 0), jnp.int32)

    def given(x, present=True):
        return x if present and x is not None else empty

    frictional, bodies = terms.frictional, bool(terms.n_bodies)
    # With friction the new grain history is written over the old one (a row
    # reads its own slots' history before it writes them): no copy per step.
    call = jax.ffi.ffi_call(TARGET, _shapes(terms, inputs, with_energy), vmap_method="sequential",
                            input_output_aliases={9: 2} if frictional else None)
    out = call(_params(material, kernel, dtype), inputs.position, inputs.velocity,
               given(inputs.angular_velocity, frictional), radius, 1.0 / mass, given(member_inverse_mass, bodies),
               inputs.grain_rows.idx.astype(jnp.int32),
               inputs.body_idx.astype(jnp.int32) if bodies else no_rows,
               given(inputs.history, frictional), given(inputs.wall_history, frictional and terms.wall),
               given(inputs.body_history, frictional and bodies),
               damping=DAMPING_CODES[material.damping], frictional=int(frictional), wall=int(terms.wall),
               energy=int(with_energy))
    force, torque, history, wall_history, body_history, pair_energy, wall_energy, virial, wall_force, strain = out
    return (force, torque if frictional else None, history if frictional else None,
            wall_history if frictional and terms.wall else inputs.wall_history,
            body_history if frictional and bodies else inputs.body_history,
            pair_energy if with_energy else None, wall_energy if with_energy and terms.wall else None,
            virial if with_energy else None, wall_force, strain if with_energy else None)


def contact_forces_fn(reference: Callable) -> Callable:
    """``contacts(material, kernel, inputs, radius, mass, member_inverse_mass,
    with_energy)``: the fields of ``reference``'s result (a tuple) from the
    custom call, with the derivatives of ``reference``
    (:func:`jaxwave.engine.forces.contact_forces`). Differentiated, the
    whole contact computation is ``reference``'s, values and tangents: XLA
    fuses a JVP with its own primal (custom-call values with these tangents
    cost 1.2-2.3x more)."""

    def contacts(material, kernel, inputs, radius, mass, member_inverse_mass, with_energy: bool):
        @jax.custom_jvp
        def native(material, inputs, radius, mass, member_inverse_mass):
            return _call(material, kernel, inputs, radius, mass, member_inverse_mass, with_energy)

        @native.defjvp
        def _jvp(primals, tangents):
            def xla(material, inputs, radius, mass, member_inverse_mass):
                return tuple(reference(material, kernel, inputs, radius, mass, member_inverse_mass, with_energy))
            return jax.jvp(xla, primals, tangents)

        return native(material, inputs, radius, mass, member_inverse_mass)

    return contacts
