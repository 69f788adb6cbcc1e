"""Homogeneous frames `T_a_b`, (..., 4, 4): world and camera frames (docs/frames.md).

`T_a_b` maps coordinates in frame `b` to coordinates in frame `a`: `p_a = T_a_b p_b`. A frame
built from an origin `O_c` and axes `c1, c2, c3` written in world coordinates is
`T_world_c = [[c1 c2 c3 O_c], [0 0 0 1]]` (docs/frames.md, eqs. (5), (6), (9)). The axes
need not be orthonormal: `invert` (eq. (12)) and `to_local` solve the linear system of
eq. (7); `invert_rigid` is the closed form `[[R^T, -R^T O_c], [0, 1]]` for orthonormal axes
(eqs. (8), (13)).

The last row of every frame is `[0, 0, 0, 1]`. Functions read only the top 3x4 block and write
the last row themselves, so a projective matrix with another last row is not a frame here.
All products are element-wise formulas (see `_matrix`), which XLA fuses into one pass.
"""

from __future__ import annotations

import operator
from collections.abc import Callable, Sequence
from typing import cast

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike, DTypeLike

from . import _checking, _xla_cpu
from ._matrix import (
    adjugate3_entries,
    det3,
    det3_pivoted,
    matmul,
    matvec,
    orthonormality_error,
    transpose,
)
from ._numerics import eps
from ._so3 import project
from ._validation import align_batch, as_float_arrays, check_trailing_shape

__all__ = [
    "identity",
    "frame",
    "from_rotation_translation",
    "rotation",
    "translation",
    "compose",
    "apply",
    "apply_direction",
    "relative",
    "invert",
    "invert_rigid",
    "to_local",
    "is_rigid",
    "orthonormalize",
]


def _frame_arg(T: ArrayLike, name: str = "T") -> jax.Array:
    (T,) = as_float_arrays(**{name: T})
    check_trailing_shape(T, name, (4, 4))
    return T


def _assemble(M: jax.Array, t: jax.Array) -> jax.Array:
    """`[[M, t], [0, ..., 0, 1]]` from (..., n, n) and (..., n) arrays of one batch shape (n = 3
    for frames, 2 for planar ones)."""
    n = M.shape[-1]
    top = jnp.concatenate([M, t[..., None]], axis=-1)
    row = jnp.asarray([0] * n + [1], dtype=top.dtype)
    bottom = jnp.broadcast_to(row, top.shape[:-2] + (1, n + 1))
    return jnp.concatenate([top, bottom], axis=-2)


def identity(shape: int | Sequence[int] = (), dtype: DTypeLike | None = None) -> jax.Array:
    """Identity frames.

    Args:
      shape: batch shape.
      dtype: floating dtype; JAX's default float if None.

    Returns:
      (*shape, 4, 4) identity matrices.
    """
    # operator.index accepts Python and NumPy integers and rejects floats.
    sizes = tuple(operator.index(n) for n in np.atleast_1d(np.asarray(shape)))
    dtype = jnp.zeros((), dtype=float if dtype is None else dtype).dtype
    if not jnp.issubdtype(dtype, jnp.floating):
        raise TypeError(f"dtype must be a floating dtype, got {dtype}")
    return jnp.broadcast_to(jnp.eye(4, dtype=dtype), sizes + (4, 4))


def frame(origin: ArrayLike, axes: ArrayLike) -> jax.Array:
    """The frame with origin `O_c` and axes `c1, c2, c3`, all in world coordinates.

    `T_world_c = [[c1 c2 c3 O_c], [0 0 0 1]]` (docs/frames.md, eqs. (5), (9)): it maps
    coordinates in the new frame to world coordinates, `p_world = O_c + p1 c1 + p2 c2 + p3 c3`
    (eq. (6)). The axes may be any basis (not necessarily orthonormal, "non-Cartesian"); use
    `invert` for those and `invert_rigid` only for orthonormal, right-handed axes.

    Args:
      origin: (..., 3) origin `O_c` in world coordinates.
      axes: (..., 3, 3) axes in world coordinates, as COLUMNS: `axes[..., :, i]` is `c_{i+1}`.
        Leading axes broadcast against `origin`.

    Returns:
      (..., 4, 4) frames `T_world_c`.
    """
    origin, axes = as_float_arrays(origin=origin, axes=axes)
    check_trailing_shape(origin, "origin", (3,))
    check_trailing_shape(axes, "axes", (3, 3))
    return _assemble(*_broadcast_matrix_vector(axes, "axes", origin, "origin"))


def _broadcast_matrix_vector(M, M_name, t, t_name):
    M, t = align_batch((M, 2, M_name), (t, 1, t_name))
    batch = jnp.broadcast_shapes(M.shape[:-2], t.shape[:-1])
    return jnp.broadcast_to(M, batch + (3, 3)), jnp.broadcast_to(t, batch + (3,))


def from_rotation_translation(R: ArrayLike, t: ArrayLike) -> jax.Array:
    """The frame `[[R, t], [0, 1]]`: `p_a = R p_b + t` for `T_a_b`.

    Args:
      R: (..., 3, 3) rotation (or any linear) part.
      t: (..., 3) translation; leading axes broadcast against `R`.

    Returns:
      (..., 4, 4) frames.
    """
    R, t = as_float_arrays(R=R, t=t)
    check_trailing_shape(R, "R", (3, 3))
    check_trailing_shape(t, "t", (3,))
    return _assemble(*_broadcast_matrix_vector(R, "R", t, "t"))


def rotation(T: ArrayLike) -> jax.Array:
    """The 3x3 block of frames: their axes as columns (a rotation for rigid frames).

    Args:
      T: (..., 4, 4) frames.

    Returns:
      (..., 3, 3) matrices.
    """
    return _frame_arg(T)[..., :3, :3]


def translation(T: ArrayLike) -> jax.Array:
    """The translation column of frames: the origin of `b` in `a` coordinates for `T_a_b`.

    Args:
      T: (..., 4, 4) frames.

    Returns:
      (..., 3) vectors.
    """
    return _frame_arg(T)[..., :3, 3]


def compose(T_a_b: ArrayLike, T_b_c: ArrayLike) -> jax.Array:
    """The product `T_a_c = T_a_b @ T_b_c`.

    Args:
      T_a_b: (..., 4, 4) frames.
      T_b_c: (..., 4, 4) frames; leading axes broadcast against `T_a_b`.

    Returns:
      (..., 4, 4) frames `T_a_c`.
    """
    T_a_b, T_b_c = as_float_arrays(T_a_b=T_a_b, T_b_c=T_b_c)
    check_trailing_shape(T_a_b, "T_a_b", (4, 4))
    check_trailing_shape(T_b_c, "T_b_c", (4, 4))
    T_a_b, T_b_c = align_batch((T_a_b, 2, "T_a_b"), (T_b_c, 2, "T_b_c"))
    M_ab, t_ab = T_a_b[..., :3, :3], T_a_b[..., :3, 3]
    M_bc, t_bc = T_b_c[..., :3, :3], T_b_c[..., :3, 3]
    return _assemble(matmul(M_ab, M_bc), matvec(M_ab, t_bc) + t_ab)


def _apply_linear(T: jax.Array, x: jax.Array, x_name: str, with_translation: bool):
    check_trailing_shape(T, "T", (4, 4))
    check_trailing_shape(x, x_name, (3,))
    T, x = align_batch((T, 2, "T"), (x, 1, x_name))
    out = matvec(T[..., :3, :3], x)
    return out + T[..., :3, 3] if with_translation else out


def apply(T: ArrayLike, points: ArrayLike) -> jax.Array:
    """Maps points: `p_a = T_a_b p_b`, i.e. `M p + t` (`w = 1`, docs/frames.md, eq. (10)).

    No homogeneous copy of the points is made.

    Args:
      T: (..., 4, 4) frames `T_a_b`.
      points: (..., 3) points in frame `b`; leading axes broadcast against `T`, e.g. one frame
        `(4, 4)` with `(N, 3)` points, or `(N, 4, 4)` with `(N, 3)`.

    Returns:
      (..., 3) points in frame `a`.
    """
    T, points = as_float_arrays(T=T, points=points)
    return _apply_linear(T, points, "points", with_translation=True)


def apply_direction(T: ArrayLike, directions: ArrayLike) -> jax.Array:
    """Maps directions (`w = 0`, docs/frames.md, eq. (10)): `M d`, translation ignored.

    Args:
      T: (..., 4, 4) frames `T_a_b`.
      directions: (..., 3) directions in frame `b`; leading axes broadcast against `T`.

    Returns:
      (..., 3) directions in frame `a`.
    """
    T, directions = as_float_arrays(T=T, directions=directions)
    return _apply_linear(T, directions, "directions", with_translation=False)


def _scale_columns(m: list[list[jax.Array]], factors: list[jax.Array]) -> list[list[jax.Array]]:
    """The entries `m[i][j] * factors[j]` of 3x3 blocks given as entries (`M D^-1`)."""
    return [[m[i][j] * factors[j] for j in range(3)] for i in range(3)]


def _inverse_scalars(m: list[list[jax.Array]]) -> tuple[list[jax.Array], list[jax.Array]]:
    """The per-frame numbers of the inverse of 3x3 blocks given as entries `m[i][j]` (...):
    `[1 / s_0, 1 / s_1, 1 / s_2, 1 / det(M D^-1)]`, the last NaN where the block is singular,
    as numerators and denominators, `[1 / s_0, 1 / s_1, 1 / s_2, pivot]` and `[1, 1, 1,
    numerator]` (`det3_pivoted`), for the caller to divide once they are stacked.

    `D = diag(s)` divides every column by a power of two (exact) so that its largest entry is in
    [1, 2) (below 4 at the top of the range): `M^-1 = D^-1 (M D^-1)^-1`. Nothing can then
    overflow or underflow (axes of length
    1e15 in float32, or of very different lengths), and the singularity test is column-scale
    free.
    """
    inv_scale = [
        _xla_cpu.inverse_power_of_two(
            jax.lax.stop_gradient(
                jnp.maximum(jnp.maximum(jnp.abs(m[0][j]), jnp.abs(m[1][j])), jnp.abs(m[2][j]))
            )
        )
        for j in range(3)
    ]
    md = _scale_columns(m, inv_scale)
    # The determinant with partial pivoting (see `det3_pivoted` for why not the triple product).
    numerator, pivot = det3_pivoted(md)
    adj = adjugate3_entries(md)
    # Singular to working precision: |det| / (|adj|_F |MD|_F), within a factor 3 of 1 / cond(MD),
    # is below 8 eps (rank 2), or |adj|_F / |MD|_F**2 is (rank 1, where adj is rounding noise).
    # Measured on 2e5 random rank-2 and rank-1 blocks: at most 0.8 eps and 0.4 eps. Compared as
    # squares (|MD| entries are below 4, so nothing overflows) and with det = numerator / pivot
    # multiplied out: the only division is the reciprocal below.
    m_sq = sum(x * x for row in md for x in row)
    adj_sq = sum(x * x for row in adj for x in row)
    threshold_sq = (8 * eps(m[0][0].dtype)) ** 2
    singular = ~(
        (numerator * numerator > threshold_sq * adj_sq * m_sq * pivot * pivot)
        & (adj_sq > threshold_sq * m_sq * m_sq)
    )
    # The division never sees a zero determinant (the first where of a double where).
    one = jnp.ones_like(pivot)
    return (
        inv_scale + [jnp.where(singular, jnp.nan, pivot)],
        [one, one, one, jnp.where(singular, one, numerator)],
    )


def _divide_then_stack(numerators: list[jax.Array], denominators: list[jax.Array]) -> jax.Array:
    """The quotients `numerators[k] / denominators[k]` stacked on a new last axis (the plain
    twin of `_xla_cpu.stack_then_divide`)."""
    return jnp.stack([n / d for n, d in zip(numerators, denominators, strict=True)], axis=-1)


def _inverse_scalars_of(T: jax.Array, where: str, name: str, stack: Callable):
    """The first pass of the general inverse: `(m, t, inv_scale, inv_det, singular)`, the
    entries of the frames' M and t, the scalars of `_inverse_scalars` (`inv_det` zero where
    `singular`).

    The scalars are written to memory as one small (..., 4) array, put together by `stack`
    from the numerators and denominators of `_inverse_scalars`, before any entry of the
    inverse is formed (`_xla_cpu.materialize`): in one pass XLA CPU re-evaluates the
    determinant and the singularity test for every output entry, or splits the work into many
    kernels (benchmarks/NOTES.md, "invert"). Which `stack` is faster depends on the consumer
    (`_xla_cpu.stack_then_divide` for `invert`, `_divide_then_stack` for `_general_inverse`).
    """
    m = [[T[..., i, j] for j in range(3)] for i in range(3)]
    t = [T[..., i, 3] for i in range(3)]
    scalars = _xla_cpu.materialize(stack(*_inverse_scalars(m)))
    # Each scalar sliced out once: XLA CPU fuses a second slice of the same entry into a
    # kernel of its own that recomputes it (benchmarks/NOTES.md, "invert").
    *inv_scale, inv_det = (scalars[..., k] for k in range(4))
    singular = jnp.isnan(inv_det)
    if _checking._enabled():  # the determinant only for the message
        numerator, pivot = det3_pivoted(m)
        _checking.invertible(singular, numerator / jnp.where(pivot == 0, 1, pivot), where, name)
    return m, t, inv_scale, cast(jax.Array, jnp.where(singular, 0, inv_det)), singular


def _inverse_entries(
    m: list[list[jax.Array]], t: list[jax.Array], inv_scale: list[jax.Array], inv_det: jax.Array
) -> list[list[jax.Array]]:
    """The rows `[M^-1[i][0], M^-1[i][1], M^-1[i][2], -(M^-1 t)[i]]` (entries (...)) of the
    inverse's top 3x4 block, from the entries of M and t and the scalars of `_inverse_scalars`:
    `M^-1 = D^-1 adj(M D^-1) / det(M D^-1)`, so row i carries `inv_det / s_i`."""
    adj = adjugate3_entries(_scale_columns(m, inv_scale))
    M_inv = [[adj[i][j] * (inv_det * inv_scale[i]) for j in range(3)] for i in range(3)]
    return [
        M_inv[i] + [-(M_inv[i][0] * t[0] + M_inv[i][1] * t[1] + M_inv[i][2] * t[2])]
        for i in range(3)
    ]


def _general_inverse(T: jax.Array, where: str, name: str = "T") -> tuple[jax.Array, jax.Array]:
    """`(T^-1, singular)`, with finite garbage in `T^-1` where `singular`, for callers that go
    on computing with `T^-1` (`invert` itself uses `_xla_cpu.inverse_by_select`).

    Callers finish their arithmetic on it and then put NaN where `singular` (`_nan_where`):
    the double-where pattern, so that derivatives stay finite (zero for singular frames, no
    NaN leaking through `0 * NaN` into the gradients of masked losses).

    The entries are stacked, and the scalars divided before they are stacked: a consumer that
    reads single entries (`compose`, `apply`) then gets each one's own formula, where through
    `_xla_cpu.inverse_by_select` and `_xla_cpu.stack_then_divide` every read evaluates the
    select chains (benchmarks/NOTES.md, "invert").
    """
    m, t, inv_scale, inv_det, _singular = _inverse_scalars_of(T, where, name, _divide_then_stack)
    rows = [jnp.stack(row, axis=-1) for row in _inverse_entries(m, t, inv_scale, inv_det)]
    last = jnp.broadcast_to(jnp.asarray([0, 0, 0, 1], T.dtype), T.shape[:-2] + (1, 4))
    return jnp.concatenate([jnp.stack(rows, axis=-2), last], axis=-2), _singular


def _nan_where(singular: jax.Array, x: jax.Array, kind: str) -> jax.Array:
    """NaN in the points (`kind="points"`, (..., 3)) or the top 3x4 block of the frames
    (`kind="frames"`, (..., 4, 4)) where `singular` (...), of the same rank of batch axes."""
    if kind == "points":
        return jnp.where(singular[..., None], jnp.nan, x)
    top = (jnp.arange(4) < 3).reshape((1,) * singular.ndim + (4, 1))
    return jnp.where(singular[..., None, None] & top, jnp.nan, x)


def invert(T: ArrayLike) -> jax.Array:
    """The inverse of any frame with an invertible 3x3 block (docs/frames.md, eq. (12)).

    `[[M^-1, -M^-1 t], [0, 1]]` with `M^-1 = adj(M) / det(M)` in closed form (Cramer's rule),
    the determinant computed with partial pivoting, so that the relative error is about
    `eps * cond(M)` for skewed, scaled and nearly singular axes alike (as for LAPACK's LU).
    For rigid frames `invert_rigid` is cheaper and equal.

    A frame whose axes are linearly dependent to working precision (condition number of the
    block, its columns scaled to comparable lengths, above `1 / (24 eps)` to `1 / (8 eps)`:
    2e14 to 6e14 in float64, 3.5e5 to 1e6 in float32) has no inverse: every entry of its
    result is NaN, never finite garbage. `jaxframes.checked` reports it.

    Args:
      T: (..., 4, 4) frames `T_a_b`.

    Returns:
      (..., 4, 4) frames `T_b_a`.
    """
    T = _frame_arg(T)
    m, t, inv_scale, inv_det, singular = _inverse_scalars_of(
        T, "invert", "T", _xla_cpu.stack_then_divide
    )
    # The entries of `_inverse_entries`, written by selects on the row and column index.
    md = _scale_columns(m, inv_scale)
    T_inv = _xla_cpu.inverse_by_select(md, [inv_det * s for s in inv_scale], t, T.shape)
    return _nan_where(singular, T_inv, "frames")


def invert_rigid(T: ArrayLike) -> jax.Array:
    """The closed-form rigid inverse `[[R^T, -R^T t], [0, 1]]` (docs/frames.md, eq. (13)).

    Assumes (does not check) that the 3x3 block is a rotation; for any other frame the result
    is not the inverse. `jaxframes.checked` reports non-rigid input; `invert` handles general
    frames.

    Args:
      T: (..., 4, 4) rigid frames `T_a_b`.

    Returns:
      (..., 4, 4) rigid frames `T_b_a`.
    """
    T = _frame_arg(T)
    _checking.rigid(is_rigid(T), "invert_rigid")
    R_t = transpose(T[..., :3, :3])
    return _assemble(R_t, -matvec(R_t, T[..., :3, 3]))


def relative(T_w_a: ArrayLike, T_w_b: ArrayLike) -> jax.Array:
    """The frame of `b` seen from `a`: `T_a_b = inv(T_w_a) @ T_w_b`.

    Uses the general inverse, so it is exact for any invertible frames; for rigid frames
    `compose(invert_rigid(T_w_a), T_w_b)` gives the same result faster.

    Args:
      T_w_a: (..., 4, 4) frames of `a` in a common frame `w`.
      T_w_b: (..., 4, 4) frames of `b` in `w`; leading axes broadcast against `T_w_a`.

    Returns:
      (..., 4, 4) frames `T_a_b`.
    """
    T_w_a, T_w_b = as_float_arrays(T_w_a=T_w_a, T_w_b=T_w_b)
    check_trailing_shape(T_w_a, "T_w_a", (4, 4))
    check_trailing_shape(T_w_b, "T_w_b", (4, 4))
    # Broadcast here, so that a batch mismatch names relative's arguments, not compose's.
    T_w_a, T_w_b = align_batch((T_w_a, 2, "T_w_a"), (T_w_b, 2, "T_w_b"))
    T_a_w, singular = _general_inverse(T_w_a, "relative", "T_w_a")
    return _nan_where(singular, compose(T_a_w, T_w_b), "frames")


def to_local(T: ArrayLike, points: ArrayLike) -> jax.Array:
    """World -> frame coordinates by solving the linear system of docs/frames.md, eq. (7).

    For `T = T_world_c = [[M, O_c], [0, 1]]` this solves `M p_c = p_world - O_c` (by the inverse
    of `invert`, in closed form) for any invertible `M`, skewed axes included. Points of a
    singular frame are NaN (see `invert`).

    Args:
      T: (..., 4, 4) frames `T_world_c`.
      points: (..., 3) points in world coordinates; leading axes broadcast against `T`.

    Returns:
      (..., 3) points in frame `c`.
    """
    T, points = as_float_arrays(T=T, points=points)
    # Every static check before any arithmetic, so that bad input fails before it costs work.
    check_trailing_shape(T, "T", (4, 4))
    check_trailing_shape(points, "points", (3,))
    T, points = align_batch((T, 2, "T"), (points, 1, "points"))
    T_c_world, singular = _general_inverse(T, "to_local")
    return _nan_where(singular, _apply_linear(T_c_world, points, "points", True), "points")


def is_rigid(T: ArrayLike, atol: float | None = None) -> jax.Array:
    """Whether frames are rigid: `R^T R = I`, `det R > 0` and last row `[0, 0, 0, 1]`.

    Args:
      T: (..., 4, 4) frames.
      atol: absolute tolerance on every entry of `R^T R - I` and of the last row; by default
        `sqrt(eps)` of the dtype (1.5e-8 in float64, 3.5e-4 in float32).

    Returns:
      (...) booleans.
    """
    T = _frame_arg(T)
    tolerance = eps(T.dtype) ** 0.5 if atol is None else atol
    R = T[..., :3, :3]
    last = jnp.asarray([0, 0, 0, 1], dtype=T.dtype).reshape((1,) * (T.ndim - 2) + (4,))
    last_row = jnp.all(jnp.abs(T[..., 3, :] - last) <= tolerance, axis=-1)
    return (orthonormality_error(R) <= tolerance) & last_row & (det3(R) > 0)


def orthonormalize(T: ArrayLike) -> jax.Array:
    """The nearest rigid frame: the 3x3 block replaced by its nearest rotation, same origin.

    Args:
      T: (..., 4, 4) frames whose 3x3 block has rank at least 2.

    Returns:
      (..., 4, 4) rigid frames (see `so3.project`).
    """
    T = _frame_arg(T)
    return _assemble(project(T[..., :3, :3]), T[..., :3, 3])
