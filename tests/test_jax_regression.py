"""Guard against jax/jaxlib 0.10.2, which miscompiles on CPU (jax-ml/jax#39103).

The upstream reproducer: a jitted, vmapped mat-vec followed by a reduction
must equal the eager result (0.10.2 returns 267911424 for 268435456).
"""

import jax
import jax.numpy as jnp
import numpy as np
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


def test_vmapped_matvec_reduction_equals_numpy():
    # The same program family on random data, against numpy in float64.
    rng = np.random.default_rng(0)
    x = rng.normal(size=(16_385, 3))
    matrix = rng.normal(size=(3, 3))
    expected = ((x @ matrix.T) ** 2).sum(1)
    got = jax.jit(jax.vmap(lambda row: jnp.sum((jnp.asarray(matrix) @ row) ** 2)))(jnp.asarray(x))
    np.testing.assert_allclose(np.asarray(got), expected, rtol=1e-13)
