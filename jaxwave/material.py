"""Grain material and the Hertz contact constants derived from it (SI units).

One material per scene. Mixing follows LAMMPS ``pair_style granular``
``hertz/material`` for two grains of the same material:

    1/E_eff = (1 - nu_i^2)/E_i + (1 - nu_j^2)/E_j   ->  E_eff = E / (2 (1 - nu^2))
    1/G_eff = (2 - nu_i)/G_i + (2 - nu_j)/G_j       ->  G_eff = G / (2 (2 - nu)),  G = E / (2 (1 + nu))

The flat wall is made of the same material (LAMMPS ``fix wall/gran`` convention),
so wall contacts use the same E_eff and G_eff with R_eff = R_i.
"""

from __future__ import annotations

import dataclasses
import numbers

import jax
import jax.numpy as jnp
import numpy as np

DAMPING_MODELS = (None, "viscoelastic", "tsuji", "coeff_restitution")


def _is_user_value(x) -> bool:
    """Python or numpy numbers are validated; jax arrays (cast materials,
    tracers, and the Material-shaped gradients of ``jax.grad``) are not."""
    return isinstance(x, (numbers.Number, np.ndarray, np.generic))


def _is_wrong_type(x) -> bool:
    """Values that are never a material constant: text, bools, complex
    numbers, containers (jax rebuilds Materials with placeholder objects and
    None leaves, so other types pass)."""
    if isinstance(x, (np.ndarray, np.generic)):
        return x.dtype == bool or not np.issubdtype(x.dtype, np.number) or np.iscomplexobj(x)
    return isinstance(x, (str, bytes, bool, complex, list, tuple, dict, set))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Material:
    """Elastic, frictional and dissipative properties of the grains.

    Attributes:
      youngs_modulus: E, Pa (> 0).
      poisson_ratio: nu, dimensionless, in (-1, 0.5).
      density: rho, kg/m^3 (> 0).
      friction: Coulomb coefficient mu (>= 0). 0 means frictionless: no
        tangential force, no rotation, no contact history in the compiled step.
      damping: normal dashpot model, as LAMMPS defines it for Hertz contacts:
        None (undamped), "viscoelastic" (eta_n = damping_coefficient * a * m_eff,
        a = sqrt(R_eff delta); coefficient in 1/(m s)), "tsuji" or
        "coeff_restitution" (damping_coefficient is the restitution e in (0, 1]).
      damping_coefficient: see ``damping``.
      tangential_damping: x_gamma_t, the ratio eta_t / eta_n (LAMMPS mindlin).

    Numeric fields are pytree leaves, so ``jax.grad`` of a function of a
    ``Material`` returns a ``Material`` of derivatives. ``damping`` is static.

    Example:
      >>> m = Material(2.1e10, 0.25, 3200.0)   # LL chondrite (paper section 2)
    """

    youngs_modulus: float
    poisson_ratio: float
    density: float
    friction: float = 0.0
    damping: str | None = dataclasses.field(default=None, metadata=dict(static=True))
    damping_coefficient: float = 0.0
    tangential_damping: float = 1.0

    def __post_init__(self):
        if self.damping not in DAMPING_MODELS:
            raise ValueError(f"damping must be one of {DAMPING_MODELS}, got {self.damping!r}")
        checks = [
            ("youngs_modulus", self.youngs_modulus, lambda v: v > 0, "> 0 Pa"),
            ("poisson_ratio", self.poisson_ratio, lambda v: (-1.0 < v) & (v < 0.5), "in (-1, 0.5)"),
            ("density", self.density, lambda v: v > 0, "> 0 kg/m^3"),
            ("friction", self.friction, lambda v: v >= 0, ">= 0"),
            ("tangential_damping", self.tangential_damping, lambda v: v >= 0, ">= 0"),
            ("damping_coefficient", self.damping_coefficient, lambda v: v >= 0, ">= 0"),
        ]
        if self.damping == "viscoelastic":
            checks[-1] = ("damping_coefficient", self.damping_coefficient, lambda v: v >= 0,
                          ">= 0 1/(m s) for viscoelastic damping")
        elif self.damping is not None:
            checks[-1] = ("damping_coefficient", self.damping_coefficient, lambda v: (0 < v) & (v <= 1),
                          f"a restitution coefficient in (0, 1] for {self.damping} damping")
        for name, value, ok, valid in checks:
            if _is_wrong_type(value):
                raise ValueError(f"{name} must be a number, {valid}, got {value!r} ({type(value).__name__})")
            if _is_user_value(value):
                v = np.asarray(value, dtype=np.float64)
                bad = ~(np.isfinite(v) & ok(v))
                if np.any(bad):
                    raise ValueError(f"{name} must be {valid}, got {v[bad].flat[0] if v.ndim else float(v)}")

    @property
    def frictional(self) -> bool:
        """Whether the tangential (Mindlin) model and rotation are compiled in.

        Decided from a user value; a jax array (traced or cast) counts as
        frictional unless it is concretely zero.
        """
        if isinstance(self.friction, jax.core.Tracer):
            return True
        return float(np.asarray(self.friction)) > 0.0

    def astype(self, dtype) -> "Material":
        """The same material with its numeric fields as ``dtype`` arrays."""
        return jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), self)


def effective_modulus(material: Material):
    """E_eff of a grain-grain (or grain-wall) contact, Pa."""
    return material.youngs_modulus / (2.0 * (1.0 - material.poisson_ratio**2))


def shear_modulus(material: Material):
    """G = E / (2 (1 + nu)), Pa."""
    return material.youngs_modulus / (2.0 * (1.0 + material.poisson_ratio))


def effective_shear_modulus(material: Material):
    """G_eff of a grain-grain (or grain-wall) contact, Pa."""
    return shear_modulus(material) / (2.0 * (2.0 - material.poisson_ratio))


def effective_radius(radius_i, radius_j):
    """R_eff = R_i R_j / (R_i + R_j), m (eq. 5)."""
    return radius_i * radius_j / (radius_i + radius_j)


def hertz_collision_time(material: Material, diameter, impact_speed):
    """Duration of a head-on Hertz collision of two equal grains, s (paper eq. 1).

        t_c = 2.214 (rho / E_eff)^(2/5) d / v0^(1/5)

    with E_eff the grain-grain effective modulus, d the diameter (m) and v0 the
    relative approach speed (m/s). Exact for undamped Hertz contact (the
    constant is 2 x 1.1071 from the Hertz impact integral).
    """
    return (2.214 * (material.density / effective_modulus(material)) ** 0.4
            * diameter / impact_speed**0.2)
