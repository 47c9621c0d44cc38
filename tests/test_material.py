import math

import numpy as np
import pytest

import jaxwave as jw
from jaxwave.material import effective_modulus, effective_shear_modulus, shear_modulus

LL = dict(youngs_modulus=2.1e10, poisson_ratio=0.25, density=3200.0)


def test_effective_moduli_follow_lammps_hertz_material_mixing():
    m = jw.Material(**LL)
    e, nu = 2.1e10, 0.25
    assert float(effective_modulus(m)) == pytest.approx(1.0 / (2 * (1 - nu**2) / e), rel=1e-15)
    g = e / (2 * (1 + nu))
    assert float(shear_modulus(m)) == pytest.approx(g, rel=1e-15)
    assert float(effective_shear_modulus(m)) == pytest.approx(1.0 / (2 * (2 - nu) / g), rel=1e-15)
    assert float(jw.effective_radius(0.01, 0.015)) == pytest.approx(0.006, rel=1e-15)


def test_collision_time_is_eq1_and_the_paper_value():
    # Hertz's closed form for two equal spheres: t = 2 (delta_max / v) I with
    # I = int_0^1 (1 - x^(5/2))^(-1/2) dx = (2/5) B(2/5, 1/2), and delta_max
    # where the kinetic energy m* v^2 / 2 is stored as (8/15) E* sqrt(R*) delta^(5/2).
    m = jw.Material(**LL)
    d, v = 0.02, 1500.0
    e_star = 2.1e10 / (2 * (1 - 0.25**2))
    m_star = 3200.0 * math.pi * d**3 / 6 / 2
    delta_max = (15 * m_star * v**2 / (16 * e_star * math.sqrt(d / 4))) ** 0.4
    integral = 0.4 * math.gamma(0.4) * math.gamma(0.5) / math.gamma(0.9)
    t_c = float(jw.hertz_collision_time(m, d, v))
    assert t_c == pytest.approx(2 * integral * delta_max / v, rel=2e-4)     # eq. (1) rounds the constant to 2.214
    # The paper's t_c ~ 2e-5 s follows from d = 0.02 m, not the d = 0.002 m
    # printed beside eq. (1) (docs/design.md §1).
    assert 1.5e-5 < t_c < 3e-5
    assert float(jw.hertz_collision_time(m, 0.002, v)) == pytest.approx(t_c / 10, rel=1e-12)


@pytest.mark.parametrize("field, value, words", [
    ("poisson_ratio", 0.5, "poisson_ratio must be in (-1, 0.5)"),
    ("poisson_ratio", 0.6, "poisson_ratio must be in (-1, 0.5)"),
    ("poisson_ratio", -1.0, "poisson_ratio must be in (-1, 0.5)"),
    ("youngs_modulus", 0.0, "youngs_modulus must be > 0"),
    ("youngs_modulus", -1e9, "youngs_modulus must be > 0"),
    ("density", -1.0, "density must be > 0"),
    ("friction", -0.1, "friction must be >= 0"),
    ("youngs_modulus", float("nan"), "youngs_modulus must be > 0"),
])
def test_bad_material_is_a_clear_error(field, value, words):
    with pytest.raises(ValueError, match=words.replace("(", r"\(").replace(")", r"\)")):
        jw.Material(**{**LL, field: value})


def test_bad_damping_is_a_clear_error():
    with pytest.raises(ValueError, match="damping must be one of"):
        jw.Material(**LL, damping="hooke")
    with pytest.raises(ValueError, match=r"restitution coefficient in \(0, 1\]"):
        jw.Material(**LL, damping="coeff_restitution", damping_coefficient=1.5)
    with pytest.raises(ValueError, match="damping_coefficient must be >= 0"):
        jw.Material(**LL, damping="viscoelastic", damping_coefficient=-1.0)


def test_material_is_a_pytree_with_static_damping():
    import jax
    m = jw.Material(**LL, damping="tsuji", damping_coefficient=0.8)
    leaves, tree = jax.tree_util.tree_flatten(m)
    assert len(leaves) == 6
    back = jax.tree_util.tree_unflatten(tree, leaves)
    assert back.damping == "tsuji"
    grad = jax.grad(lambda mat: effective_modulus(mat))(m)
    assert isinstance(grad, jw.Material)
    nu = 0.25
    assert float(grad.youngs_modulus) == pytest.approx(1 / (2 * (1 - nu**2)), rel=1e-14)
    assert np.isfinite(float(grad.poisson_ratio))
