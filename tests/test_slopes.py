"""jaxwave.slopes against closed forms: forward mode, reverse mode and
central differences give the same Jacobian."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxwave.slopes import check_method, forward_gradient, jacobian, jacobian_fn


def f(z):
    return jnp.stack([jnp.sin(z[0]) * z[1], z[0] ** 2 + jnp.exp(z[1]), z[1]])


def exact(z):
    z0, z1 = float(z[0]), float(z[1])
    return np.array([[np.cos(z0) * z1, np.sin(z0)], [2 * z0, np.exp(z1)], [0.0, 1.0]])


Z = jnp.asarray([0.3, -0.7])


@pytest.mark.parametrize("method", ["forward", "reverse"])
def test_modes_give_the_closed_form_and_the_value(method):
    jac, value = jacobian(f, Z, method)
    np.testing.assert_allclose(jac, exact(Z), rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(value, f(Z), rtol=1e-15)


def test_central_differences_call_f_twice_per_parameter_and_agree_to_second_order():
    calls = []

    def counted(z):
        calls.append(z)
        return np.asarray(f(z))

    jac, value = jacobian(counted, Z, 1e-4, value=False)
    assert value is None and len(calls) == 4
    np.testing.assert_allclose(jac, exact(Z), atol=1e-8)   # O(h^2) = 1e-8
    _, value = jacobian(counted, Z, 1e-4)
    assert len(calls) == 9 and np.allclose(value, f(Z))


def test_a_tuple_output_differentiates_its_first_element_and_carries_the_rest():
    def with_parts(z):
        r = f(z)
        return r, (r, 2.0 * r)

    jac, (r, (same, double)) = jacobian(with_parts, Z)
    np.testing.assert_allclose(jac, exact(Z), rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(double, 2.0 * np.asarray(f(Z)))


def test_jacobian_fn_compiles_once_for_every_point():
    traces = []

    def traced(z):
        traces.append(1)
        return f(z)

    at = jacobian_fn(traced)
    for z in (Z, Z + 0.1, Z - 0.2):
        np.testing.assert_allclose(at(z)[0], exact(z), rtol=1e-14, atol=1e-15)
    assert len(traces) == 1


def test_forward_gradient_is_the_gradient_of_a_scalar():
    def loss(z):
        return jnp.sum(f(z) ** 2)

    value, grad = jax.value_and_grad(forward_gradient(loss))(Z)
    np.testing.assert_allclose(grad, jax.grad(loss)(Z), rtol=1e-14)
    assert float(value) == float(loss(Z))


@pytest.mark.parametrize("bad", ["sideways", 0.0, 1.0, True, -0.1])
def test_an_unknown_method_is_refused_naming_the_choices(bad):
    with pytest.raises(ValueError, match='"forward", "reverse" or a central-difference step'):
        check_method(bad)
    with pytest.raises(ValueError, match="slopes must be"):
        jacobian(f, Z, bad)
