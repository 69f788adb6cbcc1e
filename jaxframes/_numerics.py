"""Dtype-aware thresholds and NaN-safe primitives for the numerically delicate formulas.

Every threshold is derived from the machine epsilon of the input's dtype; none is a bare
constant. The safe primitives use the "double where" pattern: the branch that would produce a
NaN (forward or in its derivative) is fed a harmless dummy value, so reverse-mode gradients stay
finite (see the JAX FAQ, "Gradients contain NaN where using where").
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["eps", "small_angle_threshold", "safe_norm", "horner"]


def eps(dtype) -> float:
    """Machine epsilon of a floating dtype."""
    return float(jnp.finfo(dtype).eps)


def small_angle_threshold(dtype) -> float:
    """Angle below which the SO(3)/SE(3) coefficient functions switch to Taylor series.

    `eps ** (1/8)` (0.011 in float64, 0.14 in float32). With series through theta**6 the
    truncation error is below `theta**8 / 8!`, i.e. under eps, and the closed forms above the
    threshold lose at most `eps / theta**2` relative accuracy in their derivatives through
    cancellation.
    """
    return eps(dtype) ** 0.125


def safe_norm(x: jax.Array, axis: int = -1, keepdims: bool = False) -> jax.Array:
    """Euclidean norm along `axis` whose gradient at zero is zero instead of NaN."""
    sq = jnp.sum(x * x, axis=axis, keepdims=keepdims)
    is_zero = sq == 0
    return jnp.where(is_zero, 0.0, jnp.sqrt(jnp.where(is_zero, 1.0, sq)))


def horner(x: jax.Array, coefficients: tuple[float, ...]) -> jax.Array:
    """Evaluates `c0 + c1 x + c2 x**2 + ...` by Horner's scheme, in the dtype of `x`."""
    result = jnp.full_like(x, coefficients[-1])
    for c in reversed(coefficients[:-1]):
        result = result * x + c
    return result
