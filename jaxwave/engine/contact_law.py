"""Hertz contacts: per-contact energy (the definition), its closed-form gradient,
optional normal dashpot and optional Mindlin tangential friction.

A contact is described from particle i's side by broadcastable arrays:
``normal`` n (..., 3), the unit vector from the partner to i; ``overlap``
delta = R_i + R_j - |r_ij| (m; the wall: R_i - y_i); ``r_eff`` (m) and
``m_eff`` (kg). The conservative force on i is

    F = -dU/dr_i = (4/3) E_eff sqrt(R_eff) delta^(3/2) n            (eq. 4)
    U = (2/5) (4/3) E_eff sqrt(R_eff) delta^(5/2)                   (eq. 7)

``tests/test_contact.py`` checks the closed form against ``jax.grad`` of U.
Powers and square roots are guarded at delta <= 0, so reverse mode through an
opening or closing contact gives zeros, not NaN.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from ..material import Material, effective_modulus, effective_shear_modulus
from . import vec


def _safe_sqrt(x, touching):
    return jnp.where(touching, jnp.sqrt(jnp.where(touching, x, 1.0)), 0.0)


def hertz_energy(overlap, r_eff, e_eff):
    """U (J) of a Hertz contact (eq. 7); 0 where ``overlap <= 0``."""
    touching = overlap > 0
    d = jnp.where(touching, overlap, 0.0)
    return (8.0 / 15.0) * e_eff * _safe_sqrt(r_eff, touching) * d * d * _safe_sqrt(d, touching)


def hertz_force(overlap, r_eff, e_eff):
    """|F_ne| (N) of a Hertz contact (eq. 4); 0 where ``overlap <= 0``."""
    touching = overlap > 0
    d = jnp.where(touching, overlap, 0.0)
    return (4.0 / 3.0) * e_eff * _safe_sqrt(r_eff * d, touching) * d


def contact_radius(overlap, r_eff):
    """a = sqrt(R_eff delta) (m); 0 where ``overlap <= 0``."""
    return _safe_sqrt(r_eff * overlap, overlap > 0)


def _tsuji_alpha(e):
    return (1.2728 - 4.2783 * e + 11.087 * e**2 - 22.348 * e**3
            + 27.467 * e**4 - 18.022 * e**5 + 4.8218 * e**6)


def normal_damping_coefficient(material: Material, overlap, r_eff, m_eff):
    """eta_n (kg/s) of the normal dashpot F = -eta_n v_n n, as LAMMPS defines it
    for Hertz contacts, with k_n = (4/3) E_eff a:

      viscoelastic:       eta_n = c a m_eff
      tsuji:              eta_n = sqrt(2) alpha(e) sqrt(m_eff k_n)  (alpha: Marshall's fit;
                          the sqrt(2) is current LAMMPS; releases before 2026 omit it
                          and then a requested e = 0.8 rebounds at 0.85)
      coeff_restitution:  eta_n = -2 sqrt(5/6) ln(e) / sqrt(pi^2 + ln^2 e) sqrt(3/2 k_n m_eff)
    """
    touching = overlap > 0
    a = contact_radius(overlap, r_eff)
    k_n = (4.0 / 3.0) * effective_modulus(material) * a   # LAMMPS k_n: F_ne = k_n delta
    c = material.damping_coefficient
    if material.damping == "viscoelastic":
        return c * a * m_eff
    if material.damping == "tsuji":
        return jnp.sqrt(2.0) * _tsuji_alpha(c) * _safe_sqrt(m_eff * k_n, touching)
    if material.damping == "coeff_restitution":
        log_e = jnp.log(c)
        return (-2.0 * jnp.sqrt(5.0 / 6.0) * log_e / jnp.sqrt(jnp.pi**2 + log_e**2)
                * _safe_sqrt(1.5 * k_n * m_eff, touching))
    raise ValueError(f"no damping model {material.damping!r}")


def normal_force(material: Material, overlap, r_eff, m_eff, normal_speed):
    """Signed normal force magnitude on i along n (N): Hertz plus dashpot.

    ``normal_speed`` v_n = (v_i - v_j) . n (m/s), positive when separating.
    As in LAMMPS the dashpot may make the total slightly attractive.
    """
    f = hertz_force(overlap, r_eff, effective_modulus(material))
    if material.damping is None:
        return f
    eta = normal_damping_coefficient(material, overlap, r_eff, m_eff)
    return jnp.where(overlap > 0, f - eta * normal_speed, 0.0)


class Contact(NamedTuple):
    """A batch of contacts seen from i's side (see the module docstring):
    overlap delta (m), R_eff (m), m_eff (kg; None without damping) and the
    unit normal n (a component tuple, :mod:`jaxwave.engine.vec`)."""

    overlap: jax.Array
    r_eff: jax.Array
    m_eff: jax.Array | None
    normal: tuple


def mindlin_force(material: Material, contact: Contact, contact_velocity, normal_force_magnitude, history, dt):
    """Mindlin tangential force on i (N) and the updated history (m).

    LAMMPS ``tangential mindlin``: k_t = 8 G_eff a; the history xi (the
    accumulated tangential displacement) is rotated into the current tangent
    plane (its length kept), then xi += v_t dt; F_t = -k_t xi - eta_t v_t with
    eta_t = x_gamma_t eta_n; if |F_t| > mu |F_n| the force is capped there and
    xi is reset to -(F_t + eta_t v_t) / k_t. Contacts that are not touching
    have zero force and zero history.

    Vectors are component tuples (:mod:`jaxwave.engine.vec`) of arrays shaped like
    ``overlap``: XLA fuses the whole chain into a few loops over the contacts.

    Args:
      contact: the :class:`Contact`, its normal from the partner to i.
      contact_velocity: velocity of i's surface relative to the partner's at
        the contact point, m/s.
      normal_force_magnitude: the signed normal force of ``normal_force``.
      history: xi from the previous step.
    """
    overlap, r_eff, m_eff, normal = contact
    touching = overlap > 0
    v_t = vec.sub(contact_velocity, vec.scale(vec.dot(contact_velocity, normal), normal))
    old_len2 = vec.dot(history, history)
    projected = vec.sub(history, vec.scale(vec.dot(history, normal), normal))
    new_len2 = vec.dot(projected, projected)
    keep = new_len2 > 0
    scale = jnp.where(keep, jnp.sqrt(jnp.where(keep, old_len2, 0.0) / jnp.where(keep, new_len2, 1.0)), 0.0)
    xi = vec.add(vec.scale(scale, projected), vec.scale(dt, v_t))

    k_t = 8.0 * effective_shear_modulus(material) * contact_radius(overlap, r_eff)
    f_t = vec.scale(-k_t, xi)
    if material.damping is not None:
        eta_t = material.tangential_damping * normal_damping_coefficient(material, overlap, r_eff, m_eff)
        f_t = vec.sub(f_t, vec.scale(eta_t, v_t))

    f_len2 = vec.dot(f_t, f_t)
    cap = material.friction * jnp.abs(normal_force_magnitude)
    sliding = f_len2 > cap * cap
    ratio = jnp.where(sliding, cap / jnp.sqrt(jnp.where(sliding, f_len2, 1.0)), 1.0)
    f_t = vec.scale(ratio, f_t)
    minus_compliance = -1.0 / jnp.where(touching, k_t, 1.0)
    reset = f_t if material.damping is None else vec.add(f_t, vec.scale(eta_t, v_t))
    xi = vec.where(sliding, vec.scale(minus_compliance, reset), xi)
    return vec.where(touching, f_t, 0.0), vec.where(touching, xi, 0.0)
