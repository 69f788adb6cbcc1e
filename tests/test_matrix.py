"""`_matrix.stack_by_select` against `jnp.stack`, values and gradients."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxframes._matrix import stack_by_select


@pytest.mark.parametrize("batch", [(), (5,), (2, 3)])
@pytest.mark.parametrize("count", [1, 2, 4, 12])
def test_stack_by_select_equals_jnp_stack(batch, count):
    rng = np.random.default_rng(count)
    entries = [jnp.asarray(rng.normal(size=batch)) for _ in range(count)]
    entries[0] = entries[0].at[...].set(np.nan)  # NaN stays in its own position
    np.testing.assert_array_equal(stack_by_select(entries), jnp.stack(entries, axis=-1))
    weights = jnp.asarray(rng.normal(size=batch + (count,)))

    def loss(stack, xs):
        return jnp.sum(jnp.nan_to_num(stack(xs)) * weights)

    ours = jax.grad(lambda xs: loss(stack_by_select, xs))(entries)
    theirs = jax.grad(lambda xs: loss(lambda v: jnp.stack(v, axis=-1), xs))(entries)
    for a, b in zip(ours, theirs, strict=True):
        np.testing.assert_array_equal(a, b)
