"""Unit quaternions in `wxyz` order (scalar first), Hamilton product.

A unit quaternion `q = (w, x, y, z)` represents the rotation by angle `2 atan2(|(x, y, z)|, w)`
about the axis `(x, y, z) / |(x, y, z)|`; `q` and `-q` are the same rotation. Functions that
return a quaternion return the canonical one with `w >= 0`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from . import _checking
from ._matrix import cross, dot
from ._validation import align_batch, as_float_arrays, check_trailing_shape

__all__ = [
    "multiply",
    "conjugate",
    "rotate",
    "normalize",
    "canonicalize",
    "to_xyzw",
    "from_xyzw",
    "to_matrix",
    "from_matrix",
]


def _quaternion_arg(q: ArrayLike, name: str = "q") -> jax.Array:
    (q,) = as_float_arrays(**{name: q})
    check_trailing_shape(q, name, (4,))
    return q


def canonicalize(q: ArrayLike) -> jax.Array:
    """Returns the quaternion of the same rotation with a non-negative scalar part.

    Args:
      q: (..., 4) quaternions, wxyz.

    Returns:
      (..., 4) quaternions, wxyz, with `w >= 0` (`q` itself where `w >= 0`, else `-q`).
    """
    q = _quaternion_arg(q)
    return jnp.where(q[..., :1] < 0, -q, q)


def multiply(q1: ArrayLike, q2: ArrayLike) -> jax.Array:
    """Hamilton product `q1 * q2`: the rotation `q2` followed by `q1`.

    With `R(q)` the rotation matrix of `q`, `R(q1 * q2) = R(q1) @ R(q2)`. The product is
    returned as computed (not canonicalised), so the operation stays bilinear.

    Args:
      q1: (..., 4) quaternions, wxyz.
      q2: (..., 4) quaternions, wxyz; leading axes broadcast against `q1`.

    Returns:
      (..., 4) quaternions, wxyz.
    """
    q1, q2 = as_float_arrays(q1=q1, q2=q2)
    check_trailing_shape(q1, "q1", (4,))
    check_trailing_shape(q2, "q2", (4,))
    q1, q2 = align_batch((q1, 1, "q1"), (q2, 1, "q2"))
    w1, v1 = q1[..., :1], q1[..., 1:]
    w2, v2 = q2[..., :1], q2[..., 1:]
    w = w1 * w2 - dot(v1, v2)[..., None]
    v = w1 * v2 + w2 * v1 + cross(v1, v2)
    return jnp.concatenate([w, v], axis=-1)


def conjugate(q: ArrayLike) -> jax.Array:
    """Conjugate `(w, -x, -y, -z)`: the inverse rotation of a unit quaternion.

    Args:
      q: (..., 4) quaternions, wxyz.

    Returns:
      (..., 4) quaternions, wxyz.
    """
    q = _quaternion_arg(q)
    return jnp.concatenate([q[..., :1], -q[..., 1:]], axis=-1)


def normalize(q: ArrayLike) -> jax.Array:
    """Scales quaternions to unit norm and returns the canonical one (`w >= 0`).

    Args:
      q: (..., 4) quaternions, wxyz, any non-zero norm.

    Returns:
      (..., 4) unit quaternions, wxyz, `w >= 0`. A zero quaternion represents no rotation
      and gives NaN (its gradient is finite).
    """
    q = _quaternion_arg(q)
    # Divide by the largest component first: the squares of the norm then neither underflow
    # nor overflow (in float32, (1e-20)**2 is 0 and (1e20)**2 is inf). q / |q| does not change
    # under a positive scale, so the scale is a constant for differentiation (which also keeps
    # 1 / scale**2 out of the derivative). Double where at q == 0: NaN value, finite gradient.
    scale = jax.lax.stop_gradient(jnp.max(jnp.abs(q), axis=-1, keepdims=True))
    is_zero = scale == 0
    scaled = q / jnp.where(is_zero, 1.0, scale)
    norm = jnp.sqrt(jnp.where(is_zero, 1.0, jnp.sum(scaled * scaled, axis=-1, keepdims=True)))
    unit = jnp.where(is_zero, jnp.nan, scaled / norm)
    return jnp.where(unit[..., :1] < 0, -unit, unit)


def rotate(q: ArrayLike, v: ArrayLike) -> jax.Array:
    """Rotates vectors by unit quaternions: `R(q) @ v`.

    Uses `v + 2 w (u x v) + 2 u x (u x v)` with `u = (x, y, z)`, 15 multiplications fewer than
    forming `q v q*`.

    Args:
      q: (..., 4) unit quaternions, wxyz (not normalised here; `jaxframes.checked` reports
        non-unit input).
      v: (..., 3) vectors; leading axes broadcast against `q`.

    Returns:
      (..., 3) rotated vectors.
    """
    q, v = as_float_arrays(q=q, v=v)
    check_trailing_shape(q, "q", (4,))
    check_trailing_shape(v, "v", (3,))
    _checking.unit_quaternion(q, "rotate")
    q, v = align_batch((q, 1, "q"), (v, 1, "v"))
    w, u = q[..., :1], q[..., 1:]
    uv = cross(u, v)
    return v + 2 * (w * uv + cross(u, uv))


def to_xyzw(q_wxyz: ArrayLike) -> jax.Array:
    """Reorders wxyz quaternions to xyzw (SciPy, ROS, Eigen's storage order).

    Args:
      q_wxyz: (..., 4) quaternions, scalar first.

    Returns:
      (..., 4) quaternions, scalar last.
    """
    q = _quaternion_arg(q_wxyz, "q_wxyz")
    return jnp.concatenate([q[..., 1:], q[..., :1]], axis=-1)


def from_xyzw(q_xyzw: ArrayLike) -> jax.Array:
    """Reorders xyzw quaternions (SciPy, ROS) to jaxframes' wxyz.

    Args:
      q_xyzw: (..., 4) quaternions, scalar last.

    Returns:
      (..., 4) quaternions, scalar first. The sign is kept as given.
    """
    q = _quaternion_arg(q_xyzw, "q_xyzw")
    return jnp.concatenate([q[..., 3:], q[..., :3]], axis=-1)


def to_matrix(q: ArrayLike) -> jax.Array:
    """Rotation matrices of unit quaternions.

    Args:
      q: (..., 4) unit quaternions, wxyz. Not normalised here (a non-unit `q` gives a scaled,
        non-orthogonal matrix); `jaxframes.checked` reports non-unit input.

    Returns:
      (..., 3, 3) rotation matrices `R` with `R @ v == rotate(q, v)`.
    """
    q = _quaternion_arg(q)
    _checking.unit_quaternion(q, "to_matrix")
    w, x, y, z = (q[..., i] for i in range(4))
    # The standard homogeneous-free form, e.g. Shoemake 1985; 2(ab +- cd) terms.
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    rows = [
        [1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy)],
        [2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx)],
        [2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy)],
    ]
    return jnp.stack([jnp.stack(r, axis=-1) for r in rows], axis=-2)


def from_matrix(R: ArrayLike) -> jax.Array:
    """Canonical unit quaternions (wxyz, `w >= 0`) of rotation matrices.

    Shepperd's method (Shepperd 1978, "Quaternion from rotation matrix"): of the four
    algebraically equivalent formulas, each row uses the one whose square root argument
    (`1 + trace`, `1 + 2 R_ii - trace`) is largest, which is at least 1, so the result is
    accurate to machine precision over the whole of SO(3), half-turns included, and the
    unused formulas never feed a NaN into the gradient.

    Args:
      R: (..., 3, 3) rotation matrices. Not projected onto SO(3) first: use
        `jaxframes.so3.project` for noisy input.

    Returns:
      (..., 4) unit quaternions, wxyz, `w >= 0`.
    """
    (R,) = as_float_arrays(R=R)
    check_trailing_shape(R, "R", (3, 3))
    r = [[R[..., i, j] for j in range(3)] for i in range(3)]
    tr = r[0][0] + r[1][1] + r[2][2]
    # Candidate k is 4 q_k q, for q_k the w, x, y, z component, with pivot 4 q_k^2.
    candidates = [
        ([1 + tr, r[2][1] - r[1][2], r[0][2] - r[2][0], r[1][0] - r[0][1]], 1 + tr),
        (
            [r[2][1] - r[1][2], 1 + 2 * r[0][0] - tr, r[0][1] + r[1][0], r[0][2] + r[2][0]],
            1 + 2 * r[0][0] - tr,
        ),
        (
            [r[0][2] - r[2][0], r[0][1] + r[1][0], 1 + 2 * r[1][1] - tr, r[1][2] + r[2][1]],
            1 + 2 * r[1][1] - tr,
        ),
        (
            [r[1][0] - r[0][1], r[0][2] + r[2][0], r[1][2] + r[2][1], 1 + 2 * r[2][2] - tr],
            1 + 2 * r[2][2] - tr,
        ),
    ]
    # The largest pivot (the first on ties), chosen element-wise with selects: XLA fuses them
    # into one pass, where an argmax and a gather take several.
    chosen, pivot = candidates[0]
    for components, diagonal in candidates[1:]:
        better = diagonal > pivot
        chosen = [jnp.where(better, c, b) for c, b in zip(components, chosen, strict=True)]
        pivot = jnp.where(better, diagonal, pivot)
    # pivot >= 1 for any rotation matrix, so the square root and the division are safe.
    scale = 0.5 / jnp.sqrt(pivot)
    sign = jnp.where(chosen[0] < 0, -scale, scale)  # canonical: w >= 0
    return jnp.stack([c * sign for c in chosen], axis=-1)
