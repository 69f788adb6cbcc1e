"""Small fixed-size matrix algebra written as element-wise formulas on the last axes.

On XLA CPU a batched `(N, 3, 3) @ (N, 3, 3)` dot or `jnp.linalg.inv` is slower than the same
arithmetic spelled out element-wise, which XLA fuses into one pass over memory
(benchmarks/NOTES.md, "apply and compose"). These helpers spell it out. Shapes broadcast over
leading axes only after `_validation.align_batch` has given the arguments a common rank.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = [
    "eye_like",
    "matmul",
    "matvec",
    "transpose",
    "det3",
    "adjugate3",
    "adjugate3_entries",
    "det3_pivoted",
    "cross",
    "dot",
    "trace",
]


def eye_like(a: jax.Array) -> jax.Array:
    """The identity matrix of `a`'s matrix size and dtype, with as many (unit) axes as `a`."""
    n = a.shape[-1]
    return jnp.eye(n, dtype=a.dtype).reshape((1,) * (a.ndim - 2) + (n, n))


def matmul(a: jax.Array, b: jax.Array) -> jax.Array:
    """`a @ b` for small matrices, as a sum of outer products of a's columns and b's rows."""
    out = a[..., :, 0:1] * b[..., 0:1, :]
    for k in range(1, a.shape[-1]):
        out = out + a[..., :, k : k + 1] * b[..., k : k + 1, :]
    return out


def matvec(a: jax.Array, x: jax.Array) -> jax.Array:
    """`a @ x` for a small matrix and a vector: `sum_k a[:, k] x[k]`."""
    out = a[..., :, 0] * x[..., 0:1]
    for k in range(1, a.shape[-1]):
        out = out + a[..., :, k] * x[..., k : k + 1]
    return out


def transpose(a: jax.Array) -> jax.Array:
    """Swaps the last two axes."""
    return jnp.swapaxes(a, -1, -2)


def dot(x: jax.Array, y: jax.Array) -> jax.Array:
    """Inner product over the last axis, unrolled."""
    out = x[..., 0] * y[..., 0]
    for k in range(1, x.shape[-1]):
        out = out + x[..., k] * y[..., k]
    return out


def cross(x: jax.Array, y: jax.Array) -> jax.Array:
    """Cross product of `(..., 3)` vectors."""
    x0, x1, x2 = x[..., 0], x[..., 1], x[..., 2]
    y0, y1, y2 = y[..., 0], y[..., 1], y[..., 2]
    return jnp.stack([x1 * y2 - x2 * y1, x2 * y0 - x0 * y2, x0 * y1 - x1 * y0], axis=-1)


def trace(a: jax.Array) -> jax.Array:
    """Trace of `(..., n, n)` matrices."""
    out = a[..., 0, 0]
    for i in range(1, a.shape[-1]):
        out = out + a[..., i, i]
    return out


def det3(a: jax.Array) -> jax.Array:
    """Determinant of `(..., 3, 3)` matrices: the triple product of the columns."""
    return dot(a[..., :, 0], cross(a[..., :, 1], a[..., :, 2]))


def orthonormality_error(a: jax.Array) -> jax.Array:
    """`max |a^T a - I|` over the entries of `(..., 3, 3)` matrices (NaN stays NaN)."""
    return jnp.max(jnp.abs(matmul(transpose(a), a) - eye_like(a)), axis=(-2, -1))


def adjugate3(a: jax.Array) -> jax.Array:
    """Adjugate of `(..., 3, 3)` matrices, so that `adjugate3(a) @ a == det3(a) * I`."""
    m = [[a[..., i, j] for j in range(3)] for i in range(3)]
    return jnp.stack([jnp.stack(row, axis=-1) for row in adjugate3_entries(m)], axis=-2)


def adjugate3_entries(m: list[list[jax.Array]]) -> list[list[jax.Array]]:
    """`adj(M)[i][j]` of 3x3 matrices given as entries `m[i][j]` (...): row i is the cross
    product of the columns i + 1 and i + 2 (cyclically; Cramer's rule written with cross
    products)."""
    return [
        [
            m[(j + 1) % 3][(i + 1) % 3] * m[(j + 2) % 3][(i + 2) % 3]
            - m[(j + 2) % 3][(i + 1) % 3] * m[(j + 1) % 3][(i + 2) % 3]
            for j in range(3)
        ]
        for i in range(3)
    ]


def det3_pivoted(m: list[list[jax.Array]]) -> tuple[jax.Array, jax.Array]:
    """Determinant of 3x3 matrices given as entries `m[i][j]` (...), by one step of Gaussian
    elimination with partial pivoting, then the 2x2 determinant of the Schur complement.

    Returned as `(numerator, pivot)` with `det = numerator / pivot`, so that the caller can
    fold the one division into its own (the Schur complement is formed times the pivot:
    `p a_ij - a_i0 a_0j`, with the same rounding error bound as `a_ij - (a_i0 / p) a_0j` times p).

    Accurate to about `eps * cond(a)` relative, like LAPACK's LU (GEPP is backward stable;
    Higham, "Accuracy and Stability of Numerical Algorithms", 2nd ed., ch. 9 and 14). The triple
    product `det3` is not: its error is `eps |c0| |c1| |c2|`, i.e. `eps * cond**2` relative for
    singular values `(1, s, s)`. Dividing the adjugate by this determinant gives an inverse
    accurate to `eps * cond` (the adjugate's own error is `eps * cond` normwise); with `det3`
    the inverse was off by 2.6e4 `eps * cond` at cond = 1e6 in float64 (measured), with this
    determinant by 0.21, the same as a full pivoted elimination.

    Pivots are chosen with `jnp.where`, without data-dependent control flow. A zero first
    column gives a zero numerator and pivot.
    """
    r = [list(row) for row in m]
    sign = jnp.ones_like(r[0][0])
    for i in (1, 2):  # bring the largest |a[i, 0]| to row 0; a row swap flips the sign
        swap = jnp.abs(r[i][0]) > jnp.abs(r[0][0])
        r[0], r[i] = (
            [jnp.where(swap, y, x) for x, y in zip(r[0], r[i], strict=True)],
            [jnp.where(swap, x, y) for x, y in zip(r[0], r[i], strict=True)],
        )
        sign = jnp.where(swap, -sign, sign)
    p = r[0][0]
    b = [[p * r[i][j] - r[i][0] * r[0][j] for j in (1, 2)] for i in (1, 2)]
    return sign * (b[0][0] * b[1][1] - b[0][1] * b[1][0]), p
