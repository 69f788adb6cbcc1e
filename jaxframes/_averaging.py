"""Rotation averages and uniform random rotations and frames.

The chordal L2 mean minimises `sum_i w_i |R - R_i|_F^2`: the rotation nearest (in the
Frobenius norm) to `sum_i w_i R_i` (Hartley et al., "Rotation averaging", IJCV 2013, sec.
5.3; the mean `scipy.spatial.transform.Rotation.mean` computes, through quaternions). The
geodesic L2 (Karcher) mean minimises `sum_i w_i |log(R^T R_i)|^2`; it is found by the fixed-point
iteration `R <- R exp(sum_i w_i log(R^T R_i) / sum_i w_i)` from the chordal mean (ibid., sec.
5.1). Uniform rotations are unit quaternions drawn uniformly on the 3-sphere, as normalised
Gaussian 4-vectors (Shoemake, "Uniform random rotations", Graphics Gems III, 1992); their
angle has the density `(1 - cos theta) / pi` on [0, pi].
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from ._frames import _assemble
from ._matrix import matmul, transpose
from ._quaternion import to_matrix
from ._so3 import _nearest_rotation, exp, log
from ._validation import as_float_arrays, check_trailing_shape

__all__ = ["mean", "sample_uniform", "sample_uniform_frames"]

METHODS = ("chordal", "geodesic")


def mean(
    R: ArrayLike,
    weights: ArrayLike | None = None,
    *,
    method: str = "chordal",
    iterations: int = 20,
) -> jax.Array:
    """The weighted mean of sets of rotations.

    Args:
      R: (..., N, 3, 3) rotation matrices; the mean is over the N axis.
      weights: optional (..., N) non-negative weights (default all one).
      method: "chordal" (the rotation nearest to the weighted sum of the matrices, in closed
        form; SciPy's `Rotation.mean`) or "geodesic" (the Karcher mean, by `iterations`
        fixed-point steps from the chordal mean; it converges linearly, fast for rotations
        within a few tens of degrees of each other).
      iterations: fixed-point steps of the geodesic mean.

    Returns:
      (..., 3, 3) rotation matrices. Differentiable (the chordal mean's projection by its
      implicit derivative, the geodesic one through its steps).

    Raises:
      ValueError: bad shapes, an unknown method, iterations < 1.
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if iterations < 1:
        raise ValueError(f"iterations must be >= 1, got {iterations}")
    if weights is None:
        (R,) = as_float_arrays(R=R)
    else:
        R, weights = as_float_arrays(R=R, weights=weights)
    check_trailing_shape(R, "R", (3, 3))
    if R.ndim < 3:
        raise ValueError(f"R must have shape (..., N, 3, 3), got {tuple(R.shape)}")
    w = jnp.ones(R.shape[:-2], R.dtype) if weights is None else weights
    if w.shape[-1:] != R.shape[-3:-2]:
        raise ValueError(
            f"weights must have shape (..., {R.shape[-3]}) to match R {tuple(R.shape)}, got "
            f"{tuple(w.shape)}"
        )
    batch = jnp.broadcast_shapes(R.shape[:-3], w.shape[:-1])
    R = jnp.broadcast_to(R, batch + R.shape[-3:])
    w = jnp.broadcast_to(w, batch + w.shape[-1:])
    M = jnp.sum(w[..., None, None] * R, axis=-3)
    average = _nearest_rotation(M)
    if method == "geodesic":
        total = jnp.sum(w, axis=-1)[..., None]

        def step(_, A):
            steps = log(matmul(transpose(A)[..., None, :, :], R))
            return matmul(A, exp(jnp.sum(w[..., None] * steps, axis=-2) / total))

        average = jax.lax.fori_loop(0, iterations, step, average)
    return average


def _shape(shape: int | tuple[int, ...]) -> tuple[int, ...]:
    return (shape,) if isinstance(shape, int) else tuple(shape)


def sample_uniform(key: jax.Array, shape: int | tuple[int, ...] = (), dtype=None) -> jax.Array:
    """Rotations drawn uniformly (from the Haar measure on SO(3)).

    Args:
      key: a `jax.random` key.
      shape: the batch shape of the result.
      dtype: a float dtype (default JAX's default float).

    Returns:
      (*shape, 3, 3) rotation matrices.
    """
    dtype = jnp.zeros((), dtype if dtype is not None else float).dtype
    q = jax.random.normal(key, _shape(shape) + (4,), dtype)
    # A Gaussian 4-vector is zero with probability 0; to_matrix normalises it.
    return to_matrix(q)


def sample_uniform_frames(
    key: jax.Array, shape: int | tuple[int, ...] = (), scale: ArrayLike = 1.0, dtype=None
) -> jax.Array:
    """Rigid frames with uniform rotations and translations uniform in `[-scale, scale]^3`.

    Args:
      key: a `jax.random` key.
      shape: the batch shape of the result.
      scale: the half-width of the translations' cube (broadcast against `shape`).
      dtype: a float dtype (default JAX's default float).

    Returns:
      (*shape, 4, 4) rigid frames `[[R, t], [0, 1]]`.
    """
    dtype = jnp.zeros((), dtype if dtype is not None else float).dtype
    rotation_key, translation_key = jax.random.split(key)
    R = sample_uniform(rotation_key, shape, dtype)
    t = jax.random.uniform(translation_key, _shape(shape) + (3,), dtype, -1.0, 1.0)
    scale = jnp.broadcast_to(jnp.asarray(scale, dtype), _shape(shape))
    return _assemble(R, t * scale[..., None])
