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

import functools
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from . import _se3, _so3
from ._frames import _assemble
from ._matrix import matmul, transpose
from ._quaternion import to_matrix
from ._so3 import _nearest_rotation, exp, log
from ._validation import as_float_arrays, check_trailing_shape

__all__ = ["mean", "mean_frames", "median", "sample_uniform", "sample_uniform_frames"]

METHODS = ("chordal", "geodesic")


def _weighted_set(X: ArrayLike, weights: ArrayLike | None, name: str, trailing: tuple[int, int]):
    """`(X, w)` of a weighted set over the N axis: (..., N, *trailing) and (..., N), checked
    and broadcast to one batch shape."""
    if weights is None:
        (X,) = as_float_arrays(**{name: X})
    else:
        X, weights = as_float_arrays(**{name: X, "weights": weights})
    check_trailing_shape(X, name, trailing)
    if X.ndim < 3:
        raise ValueError(
            f"{name} must have shape (..., N, {trailing[0]}, {trailing[1]}), got {tuple(X.shape)}"
        )
    w = jnp.ones(X.shape[:-2], X.dtype) if weights is None else weights
    if w.shape[-1:] != X.shape[-3:-2]:
        raise ValueError(
            f"weights must have shape (..., {X.shape[-3]}) to match {name} {tuple(X.shape)}, "
            f"got {tuple(w.shape)}"
        )
    batch = jnp.broadcast_shapes(X.shape[:-3], w.shape[:-1])
    return jnp.broadcast_to(X, batch + X.shape[-3:]), jnp.broadcast_to(w, batch + w.shape[-1:])


def _check_options(method: str, iterations: int) -> None:
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if iterations < 1:
        raise ValueError(f"iterations must be >= 1, got {iterations}")


def _chordal(R: jax.Array, w: jax.Array) -> jax.Array:
    return _nearest_rotation(jnp.sum(w[..., None, None] * R, axis=-3))


def _tangents(A: jax.Array, R: jax.Array) -> jax.Array:
    """(..., N, 3) `log(A^T R_i)` of the set R (..., N, 3, 3) seen from A (..., 3, 3)."""
    return log(matmul(transpose(A)[..., None, :, :], R))


class _Group(NamedTuple):
    """What the Karcher mean's steps and derivative need of a matrix Lie group."""

    local: Callable[[jax.Array, jax.Array], jax.Array]  # (A, X_i) -> log(A^-1 X_i)
    exp: Callable[[jax.Array], jax.Array]
    left_jacobian_inverse: Callable[[jax.Array], jax.Array]
    hat: Callable[[jax.Array], jax.Array]


_SO3 = _Group(_tangents, exp, _so3.left_jacobian_inverse, _so3.hat)
_SE3 = _Group(
    lambda A, T: _se3.local(A[..., None, :, :], T),
    _se3.exp,
    _se3.left_jacobian_inverse,
    _se3.hat,
)


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def _karcher(group: _Group, A: jax.Array, X: jax.Array, w: jax.Array) -> jax.Array:
    """`A`, a zero of `sum_i w_i log(A^-1 X_i)` (the Karcher mean of the set X (..., N, k, k)
    with weights w (..., N)), differentiated as the exact zero (`_karcher_jvp`), not through
    the steps that found it."""
    return A


@_karcher.defjvp
def _karcher_jvp(group: _Group, primals, tangents):
    # Implicit differentiation of F = sum_i w_i v_i = 0, v_i = log(A^-1 X_i). With
    # A -> A exp(delta), v_i -> log(exp(-delta) A^-1 X_i) ~= v_i - Jl^-1(v_i) delta, so
    # 0 = dF = sum_i w_i (dv_i - Jl^-1(v_i) delta) + dw_i v_i, where dv_i is v_i's derivative
    # in the data: delta = H^-1 sum_i (w_i dv_i + dw_i v_i), H = sum_i w_i Jl^-1(v_i). Reverse
    # mode through the fixed-point steps compiled about ten times slower than the forward pass
    # (benchmarks/NOTES.md, "Log").
    _, X, w = primals
    _, dX, dw = tangents
    # The rule's own use of A is differentiated as the mean too (second derivatives).
    A = _karcher(group, *primals)
    v, dv = jax.jvp(lambda X: group.local(A, X), (X,), (dX,))  # (..., N, k)
    H = jnp.sum(w[..., None, None] * group.left_jacobian_inverse(v), axis=-3)
    rhs = jnp.sum(w[..., None] * dv + dw[..., None] * v, axis=-2)
    delta = jnp.linalg.solve(H, rhs[..., None])[..., 0]
    return A, matmul(A, group.hat(delta))  # d/dt A exp(t delta) at t = 0


def _geodesic(group: _Group, start: jax.Array, X: jax.Array, w: jax.Array, iterations: int):
    """The Karcher mean of X (..., N, k, k) with weights w (..., N): `iterations` fixed-point
    steps `A <- A exp(sum_i w_i v_i / sum_i w_i)` from `start`, on held input, with the exact
    mean's derivative (`_karcher`)."""
    X_held, w_held = jax.lax.stop_gradient((X, w))
    total = jnp.sum(w_held, axis=-1)[..., None]

    def step(_, A):
        v = group.local(A, X_held)
        return matmul(A, group.exp(jnp.sum(w_held[..., None] * v, axis=-2) / total))

    A = jax.lax.fori_loop(0, iterations, step, jax.lax.stop_gradient(start))
    return _karcher(group, A, X, w)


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
      (..., 3, 3) rotation matrices. Differentiable in both modes: the chordal mean's
      projection by its implicit derivative, the geodesic mean as the exact Karcher mean
      (implicit differentiation of `sum_i w_i log(R^T R_i) = 0` at the result, not through
      the steps), so it holds once the steps have converged, whatever `iterations`.

    Raises:
      ValueError: bad shapes, an unknown method, iterations < 1.
    """
    _check_options(method, iterations)
    R, w = _weighted_set(R, weights, "R", (3, 3))
    average = _chordal(R, w)
    if method == "geodesic":
        average = _geodesic(_SO3, average, R, w, iterations)
    return average


def median(R: ArrayLike, weights: ArrayLike | None = None, *, iterations: int = 50) -> jax.Array:
    """The weighted geodesic median of sets of rotations: the minimiser of
    `sum_i w_i |log(R^T R_i)|`, robust to outlying rotations.

    Weiszfeld's iteration on the manifold, `R <- R exp(sum_i w_i v_i / |v_i| / sum_i w_i /
    |v_i|)` with `v_i = log(R^T R_i)`, from the chordal mean (Hartley et al., "L1 rotation
    averaging using the Weiszfeld algorithm", CVPR 2011); a rotation the iterate reaches (where
    `|v_i|` vanishes) is left out of that step.

    Args:
      R: (..., N, 3, 3) rotation matrices; the median is over the N axis.
      weights: optional (..., N) non-negative weights (default all one).
      iterations: Weiszfeld steps.

    Returns:
      (..., 3, 3) rotation matrices.

    Raises:
      ValueError: bad shapes, iterations < 1.
    """
    _check_options("geodesic", iterations)
    R, w = _weighted_set(R, weights, "R", (3, 3))
    tiny = jnp.finfo(R.dtype).eps

    def step(_, A):
        v = _tangents(A, R)
        norm = jnp.sqrt(jnp.sum(v * v, axis=-1))
        far = norm > tiny
        u = jnp.where(far, w / jnp.where(far, norm, 1.0), 0.0)
        total = jnp.maximum(jnp.sum(u, axis=-1), tiny)[..., None]
        return matmul(A, exp(jnp.sum(u[..., None] * v, axis=-2) / total))

    return jax.lax.fori_loop(0, iterations, step, _chordal(R, w))


def mean_frames(
    T: ArrayLike,
    weights: ArrayLike | None = None,
    *,
    method: str = "chordal",
    iterations: int = 20,
) -> jax.Array:
    """The weighted mean of sets of rigid frames.

    Args:
      T: (..., N, 4, 4) rigid frames; the mean is over the N axis.
      weights: optional (..., N) non-negative weights (default all one).
      method: "chordal" (the rotations' chordal mean and the translations' weighted mean:
        the minimiser of `sum_i w_i (|R - R_i|_F^2 + |t - t_i|^2)`) or "geodesic" (the Karcher
        mean in SE(3)'s exponential coordinates, `T <- T exp(sum_i w_i log(T^-1 T_i) / sum_i
        w_i)`, `iterations` steps from the chordal mean).
      iterations: fixed-point steps of the geodesic mean.

    Returns:
      (..., 4, 4) rigid frames. Differentiable in both modes; the geodesic mean's derivative
      is that of the exact mean (implicit, as in `so3.mean`).

    Raises:
      ValueError: bad shapes, an unknown method, iterations < 1.
    """
    _check_options(method, iterations)
    T, w = _weighted_set(T, weights, "T", (4, 4))
    total = jnp.sum(w, axis=-1)[..., None]
    t = jnp.sum(w[..., None] * T[..., :3, 3], axis=-2) / total
    average = _assemble(_chordal(T[..., :3, :3], w), t)
    if method == "geodesic":
        average = _geodesic(_SE3, average, T, w, iterations)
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
