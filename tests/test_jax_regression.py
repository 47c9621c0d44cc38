"""Guard against jax/jaxlib 0.10.2, which miscompiles on CPU (jax-ml/jax#39103).

The upstream reproducer: a jitted, vmapped mat-vec followed by a reduction
must equal the eager result (0.10.2 returns 267911424 for 268435456).
"""

import jax
import jax.numpy as jnp
import pytest

import jaxwave  # noqa: F401  (enables float64)


@pytest.mark.parametrize("dtype, n", [(jnp.float64, 16_385), (jnp.float32, 32_769)])
def test_vmapped_matvec_reduction_is_compiled_correctly(dtype, n):
    i = jnp.arange(n, dtype=dtype)
    x = jnp.stack((i, jnp.zeros_like(i), jnp.zeros_like(i)), axis=1)
    matrix = jnp.eye(3, dtype=dtype)

    def f(x):
        return jax.vmap(lambda row: jnp.sum((matrix @ row) ** 2))(x)

    exact = float(n - 1) ** 2
    assert float(f(x)[-1]) == exact
    assert float(jax.jit(f)(x)[-1]) == exact


def test_installed_jax_is_not_a_known_bad_release():
    assert jax.__version__ not in ("0.10.2", "0.11.1")
