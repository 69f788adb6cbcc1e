"""The rotation group SO(3): rotation matrices, rotation vectors and their calculus.

Rotations are `(..., 3, 3)` matrices acting on column vectors. Tangent vectors are rotation
vectors `phi = angle * axis`, `(..., 3)`. Jacobians follow the right-perturbation convention of
`CONVENTIONS.md`: `exp(phi + d) ~= exp(phi) @ exp(Jr(phi) d)` and
`exp(phi + d) ~= exp(Jl(phi) d) @ exp(phi)`, with `Jl(phi) = Jr(-phi)`.

The coefficient functions of the closed forms (`sin t / t`, `(1 - cos t) / t**2`, ...) switch to
Taylor series below `_numerics.small_angle_threshold`, with the double-where pattern so that
values and gradients are exact and finite at angle 0. Formulas: Barfoot, "State Estimation for
Robotics" (2017), sections 7.1.3-7.1.5; Sola et al., "A micro Lie theory" (2018), appendix B.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from . import _checking, _quaternion
from ._matrix import adjugate3, cross, det3, dot, eye_like, matmul, trace, transpose
from ._numerics import horner, safe_norm, sincos, small_angle_threshold
from ._validation import align_batch, as_float_arrays, check_trailing_shape
from ._xla_cpu import log_angle, stack_by_select

__all__ = [
    "hat",
    "vee",
    "exp",
    "log",
    "left_jacobian",
    "right_jacobian",
    "left_jacobian_inverse",
    "right_jacobian_inverse",
    "project",
    "angle_between",
    "slerp",
    "from_6d",
    "to_6d",
]


def _vector_arg(x: ArrayLike, name: str) -> jax.Array:
    (x,) = as_float_arrays(**{name: x})
    check_trailing_shape(x, name, (3,))
    return x


def _matrix_arg(x: ArrayLike, name: str) -> jax.Array:
    (x,) = as_float_arrays(**{name: x})
    check_trailing_shape(x, name, (3, 3))
    return x


def hat(phi: ArrayLike) -> jax.Array:
    """Skew-symmetric matrices `[phi]_x`, with `hat(phi) @ v == cross(phi, v)`.

    Args:
      phi: (..., 3) vectors.

    Returns:
      (..., 3, 3) skew-symmetric matrices.
    """
    phi = _vector_arg(phi, "phi")
    x, y, z = phi[..., 0], phi[..., 1], phi[..., 2]
    zero = jnp.zeros_like(x)
    return jnp.stack(
        [
            jnp.stack([zero, -z, y], axis=-1),
            jnp.stack([z, zero, -x], axis=-1),
            jnp.stack([-y, x, zero], axis=-1),
        ],
        axis=-2,
    )


def vee(Phi: ArrayLike) -> jax.Array:
    """Inverse of `hat`: the vector of a skew-symmetric matrix.

    Reads the antisymmetric part, `vee(Phi) == vee((Phi - Phi^T) / 2)`, so it is also the
    least-squares answer for a nearly skew matrix.

    Args:
      Phi: (..., 3, 3) skew-symmetric matrices.

    Returns:
      (..., 3) vectors.
    """
    Phi = _matrix_arg(Phi, "Phi")
    return 0.5 * jnp.stack(
        [
            Phi[..., 2, 1] - Phi[..., 1, 2],
            Phi[..., 0, 2] - Phi[..., 2, 0],
            Phi[..., 1, 0] - Phi[..., 0, 1],
        ],
        axis=-1,
    )


def _squared_angle(phi: jax.Array) -> jax.Array:
    """`|phi|^2` with a trailing unit axis, as element-wise sums: XLA CPU fuses them with what
    follows, where `jnp.sum` is a reduction kernel of its own."""
    x, y, z = phi[..., 0:1], phi[..., 1:2], phi[..., 2:3]
    return x * x + y * y + z * z


# The Taylor series in theta**2 of the coefficient functions of `_coefficients`.
_SERIES = {
    "a": (1.0, -1 / 6, 1 / 120, -1 / 5040),
    "b": (0.5, -1 / 24, 1 / 720, -1 / 40320),
    "c": (1 / 6, -1 / 120, 1 / 5040, -1 / 362880),
    "d": (1 / 12, 1 / 720, 1 / 30240, 1 / 1209600),
    "e": (1 / 24, -1 / 720, 1 / 40320, -1 / 3628800),
    "f": (1 / 120, -1 / 2520, 1 / 120960, -1 / 9979200),
}


def _coefficients(phi: jax.Array, names: str) -> tuple[jax.Array, ...]:
    """The SO(3) coefficient functions of the angle `theta = |phi|`, with a trailing unit axis.

    Names, with their closed form and Taylor series in theta**2 (Barfoot 2017, eqs 7.37, 7.86;
    the last from the series of x cot x):
      a: sin t / t                     = 1 - t^2/6 + t^4/120 - t^6/5040
      b: (1 - cos t) / t^2             = 1/2 - t^2/24 + t^4/720 - t^6/40320
      c: (t - sin t) / t^3             = 1/6 - t^2/120 + t^4/5040 - t^6/362880
      d: (1 - (t/2) cot(t/2)) / t^2    = 1/12 + t^2/720 + t^4/30240 + t^6/1209600
      e: (t^2 + 2 cos t - 2) / (2 t^4) = 1/24 - t^2/720 + t^4/40320 - t^6/3628800
      f: (2t - 3 sin t + t cos t)/(2t^5) = 1/120 - t^2/2520 + t^4/120960 - t^6/9979200
    e and f are the coefficients of the SE(3) Jacobian's Q block (Barfoot 2017, eq 7.86).
    """
    return _angle_coefficients(_squared_angle(phi), names)


def _angle_coefficients(theta_sq: jax.Array, names: str) -> tuple[jax.Array, ...]:
    """`_coefficients` of the squared angle itself."""
    small = theta_sq < small_angle_threshold(theta_sq.dtype) ** 2
    # Double where: the closed forms only ever see an angle of at least the threshold.
    t_sq = jnp.where(small, 1.0, theta_sq)
    t = jnp.sqrt(t_sq)
    (sin, cos), (half_sin, half_cos) = sincos(t), sincos(0.5 * t)
    closed = {
        "a": lambda: sin / t,
        "b": lambda: 2 * half_sin * half_sin / t_sq,  # 1 - cos t = 2 sin^2(t/2), no cancellation
        "c": lambda: (t - sin) / (t_sq * t),
        "d": lambda: (1 - 0.5 * t * half_cos / half_sin) / t_sq,
        "e": lambda: (t_sq - 4 * half_sin * half_sin) / (2 * t_sq * t_sq),
        "f": lambda: (2 * t - 3 * sin + t * cos) / (2 * t_sq * t_sq * t),
    }
    return tuple(jnp.where(small, horner(theta_sq, _SERIES[n]), closed[n]()) for n in names)


def _combine(phi: jax.Array, diagonal: jax.Array, skew: jax.Array, outer: jax.Array) -> jax.Array:
    """`diagonal * I + skew * hat(phi) + outer * phi phi^T`, element-wise.

    Every SO(3) closed form here is of this shape, since `hat(phi)^2 = phi phi^T - |phi|^2 I`.
    The coefficient arrays have a trailing unit axis.
    """
    k = hat(phi)
    eye = eye_like(k)
    return (
        diagonal[..., None] * eye
        + skew[..., None] * k
        + outer[..., None] * (phi[..., :, None] * phi[..., None, :])
    )


def _combine_apply(
    phi: jax.Array, diagonal: jax.Array, skew: jax.Array, outer: jax.Array, x: jax.Array
) -> jax.Array:
    """`_combine(phi, diagonal, skew, outer) @ x` for (..., 3) vectors `x`, without the matrix:
    `diagonal x + skew (phi x x) + outer phi (phi . x)`. One fused pass on XLA CPU, where the
    product with the built matrix re-evaluated the coefficients for every entry
    (benchmarks/NOTES.md, "exp and log")."""
    return diagonal * x + skew * cross(phi, x) + outer * phi * dot(phi, x)[..., None]


def exp(phi: ArrayLike) -> jax.Array:
    """Rotation matrices of rotation vectors (Rodrigues' formula).

    `exp(phi) = I + sin(t)/t [phi]_x + (1 - cos t)/t^2 [phi]_x^2`, `t = |phi|`.

    Args:
      phi: (..., 3) rotation vectors, radians: the axis scaled by the angle. Any length; the
        angle is taken modulo 2 pi, exactly up to about 6000 rad in float32 and 1.6e6 rad in
        float64, beyond which the error grows like `eps |phi|`, the rounding of `phi` itself
        (see `_numerics.sincos`).

    Returns:
      (..., 3, 3) rotation matrices.
    """
    phi = _vector_arg(phi, "phi")
    a, b = _coefficients(phi, "ab")
    theta_sq = _squared_angle(phi)
    return _combine(phi, 1 - b * theta_sq, a, b)


def log(R: ArrayLike) -> jax.Array:
    """Rotation vectors of rotation matrices, the inverse of `exp` on angles in [0, pi].

    Computed through the canonical quaternion `(w, u)` (Shepperd's method, `w >= 0`):
    `phi = 2 atan2(|u|, w) u / |u|`, with `atan2(n, w) / n` in a form that needs no series for
    small `|u|` (see `_xla_cpu.log_angle`).
    It is accurate to machine precision over the whole group, half-turns included. At exactly
    pi both `phi` and `-phi` are correct; either may be returned.

    Args:
      R: (..., 3, 3) rotation matrices.

    Returns:
      (..., 3) rotation vectors with angle `|phi|` in [0, pi].
    """
    R = _matrix_arg(R, "R")
    _checking.rotation_matrix(R, "so3.log")
    w, u, n_sq = _log_quaternion(R)
    f, _, _ = log_angle(w, n_sq)
    # The entries by selects: a fused concatenate is one loop per entry, each rereading R
    # (benchmarks/NOTES.md, "exp and log").
    return stack_by_select([f * x for x in u])


def _log_quaternion(R: jax.Array) -> tuple[jax.Array, list[jax.Array], jax.Array]:
    """`(w, [x, y, z], |u|^2)`: the chosen Shepperd candidate of rotation matrices, a positive
    multiple `4 q_k` of a unit quaternion with `w >= 0` (see `quaternion.from_matrix`).

    `phi = 2 atan2(|u|, w) u / |u|` depends only on the direction of `(w, u)`, so the scale
    needs no square root. The components are (...) arrays, each picked by selects.
    """
    choose, _, candidates, signs = _quaternion._shepperd_cases(R)
    sign = choose(signs)
    w = choose([c[0] for c in candidates]) * sign
    u = [choose([c[i] for c in candidates]) * sign for i in (1, 2, 3)]
    return w, u, u[0] * u[0] + u[1] * u[1] + u[2] * u[2]


def _log_angle(w: jax.Array, n_sq: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """`(f, c, g)` as `_xla_cpu.log_angle` (whose plain twin this is) computes them, through
    `jnp.arctan2`, with the series of `atan(x) / x` in `x^2 = n^2 / w^2` below the small-angle
    threshold (double where)."""
    small = n_sq < (small_angle_threshold(w.dtype) * w) ** 2
    w_small = jnp.where(small, w, 1.0)
    x_sq = n_sq / (w_small * w_small)
    n = jnp.sqrt(jnp.where(small, 1.0, n_sq))
    a = jnp.arctan2(n, w)
    series_p = horner(x_sq, (1.0, -1 / 3, 1 / 5, -1 / 7, 1 / 9))
    series_q = horner(x_sq, (1 / 3, -1 / 5, 1 / 7, -1 / 9, 1 / 11))
    f = 2 * jnp.where(small, series_p / w_small, a / n)
    c = jnp.where(small, series_p, a * w / n)
    g = jnp.where(small, series_q / (w_small * w_small), (1 - c) / jnp.where(small, 1.0, n_sq))
    return f, c, g


def quaternion_from_rotvec(phi: ArrayLike) -> jax.Array:
    """Unit quaternions of rotation vectors, without a matrix in between.

    `q = (cos(theta / 2), sin(theta / 2) phi / theta)` with `theta = |phi|`, by the
    coefficient functions of `exp` at the half angle (series near 0: exact values and
    gradients there). Angles above pi give `w < 0`: the quaternion of the exponential, not the
    canonical one (`quaternion.canonicalize` makes it so).

    Args:
      phi: (..., 3) rotation vectors.

    Returns:
      (..., 4) unit quaternions, wxyz.
    """
    phi = _vector_arg(phi, "phi")
    half = 0.5 * phi
    a, b = _coefficients(half, "ab")
    # cos t = 1 - t^2 (1 - cos t) / t^2: smooth in t^2, no square root at 0.
    w = 1 - _squared_angle(half) * b
    return jnp.concatenate([w, a * half], axis=-1)


def rotvec_from_quaternion(q: ArrayLike) -> jax.Array:
    """Rotation vectors of quaternions (any non-zero length), without a matrix in between.

    `phi = 2 atan2(|u|, w) u / |u|` for the quaternion with `w >= 0` (`q` or `-q`), so the
    angle is in [0, pi], as `log` gives; the same formula as `log`, exact to rounding
    everywhere, `u = 0` included.

    Args:
      q: (..., 4) quaternions, wxyz.

    Returns:
      (..., 3) rotation vectors.
    """
    q = _quaternion._quaternion_arg(q)
    q = q * jnp.where(q[..., :1] < 0, -1.0, 1.0)
    w, u = q[..., 0], q[..., 1:]
    f, _, _ = log_angle(w, _squared_angle(u)[..., 0])
    return f[..., None] * u


def quaternion_power(q: ArrayLike, t: ArrayLike) -> jax.Array:
    """Powers `q^t = exp(t log q)` of unit quaternions: the rotation by `t` times the angle
    about the same axis, along the shorter arc (`q` and `-q` give the same power; at a
    half-turn exactly, both directions are shortest and either may be taken).

    Args:
      q: (..., 4) quaternions, wxyz (normalised first: only the direction counts).
      t: (...) exponents; leading axes broadcast against `q`.

    Returns:
      (..., 4) unit quaternions, wxyz (`w < 0` where `|t|` times the angle exceeds pi).
    """
    q, t = as_float_arrays(q=q, t=t)
    check_trailing_shape(q, "q", (4,))
    q, t = align_batch((q, 1, "q"), (t, 0, "t"))
    return quaternion_from_rotvec(t[..., None] * rotvec_from_quaternion(q))


def quaternion_slerp(q_0: ArrayLike, q_1: ArrayLike, t: ArrayLike) -> jax.Array:
    """Spherical linear interpolation `q_0 (q_0^-1 q_1)^t` of unit quaternions, along the
    shorter arc between the two rotations (Shoemake 1985); `so3.slerp` on matrices.

    Args:
      q_0: (..., 4) quaternions at `t = 0`, wxyz (normalised first).
      q_1: (..., 4) quaternions at `t = 1`.
      t: (...) interpolation parameters in [0, 1] (others extrapolate). Leading axes of all
        three broadcast.

    Returns:
      (..., 4) unit quaternions, wxyz; at `t = 1` the rotation of `q_1` (its sign may differ).
    """
    q_0, q_1, t = as_float_arrays(q_0=q_0, q_1=q_1, t=t)
    check_trailing_shape(q_0, "q_0", (4,))
    check_trailing_shape(q_1, "q_1", (4,))
    q_0, q_1, t = align_batch((q_0, 1, "q_0"), (q_1, 1, "q_1"), (t, 0, "t"))
    q_0, q_1 = _quaternion.normalize(q_0), _quaternion.normalize(q_1)
    relative = _quaternion.multiply(_quaternion.conjugate(q_0), q_1)
    return _quaternion.multiply(q_0, quaternion_power(relative, t))


def left_jacobian(phi: ArrayLike) -> jax.Array:
    """Left Jacobian `Jl(phi)`: `exp(phi + d) ~= exp(Jl(phi) d) @ exp(phi)`.

    `Jl = I + (1 - cos t)/t^2 [phi]_x + (t - sin t)/t^3 [phi]_x^2`. It is also the `V` matrix of
    `se3.exp`.

    Args:
      phi: (..., 3) rotation vectors.

    Returns:
      (..., 3, 3) matrices.
    """
    phi = _vector_arg(phi, "phi")
    a, b, c = _coefficients(phi, "abc")
    return _combine(phi, a, b, c)


def right_jacobian(phi: ArrayLike) -> jax.Array:
    """Right Jacobian `Jr(phi) = Jl(-phi)`: `exp(phi + d) ~= exp(phi) @ exp(Jr(phi) d)`.

    Args:
      phi: (..., 3) rotation vectors.

    Returns:
      (..., 3, 3) matrices.
    """
    return left_jacobian(-_vector_arg(phi, "phi"))


def left_jacobian_inverse(phi: ArrayLike) -> jax.Array:
    """Inverse of the left Jacobian, in closed form.

    `Jl^-1 = I - [phi]_x / 2 + (1 - (t/2) cot(t/2))/t^2 [phi]_x^2`; finite for angles below
    2 pi, so on the whole image of `log`.

    Args:
      phi: (..., 3) rotation vectors, angle below 2 pi.

    Returns:
      (..., 3, 3) matrices.
    """
    phi = _vector_arg(phi, "phi")
    (d,) = _coefficients(phi, "d")
    theta_sq = _squared_angle(phi)
    return _combine(phi, 1 - d * theta_sq, jnp.full_like(d, -0.5), d)


def right_jacobian_inverse(phi: ArrayLike) -> jax.Array:
    """Inverse of the right Jacobian, `Jr^-1(phi) = Jl^-1(-phi)`.

    Args:
      phi: (..., 3) rotation vectors, angle below 2 pi.

    Returns:
      (..., 3, 3) matrices.
    """
    return left_jacobian_inverse(-_vector_arg(phi, "phi"))


@jax.custom_jvp
def _nearest_rotation(M: jax.Array) -> jax.Array:
    # Scale first so that huge or tiny input neither overflows nor underflows in the SVD.
    scale = jnp.max(jnp.abs(M), axis=(-2, -1), keepdims=True)
    U, _, Vt = jnp.linalg.svd(M / scale)
    # Flip the last singular direction when U V^T is a reflection (Kabsch; Umeyama 1991).
    d = jnp.sign(det3(U) * det3(Vt))
    U = U * jnp.stack([jnp.ones_like(d), jnp.ones_like(d), d], axis=-1)[..., None, :]
    return matmul(U, Vt)


@_nearest_rotation.defjvp
def _nearest_rotation_jvp(primals, tangents):
    # With M = R S (S = R^T M symmetric), dR = R [w]_x where
    # (tr(S) I - S) w = vee(R^T dM - dM^T R) (differentiating M = R S and taking the skew part).
    # This avoids the SVD's derivative, which is NaN whenever two singular values coincide
    # (for instance at M = I) although the projection is smooth there.
    # S is formed from M / max|M| (and w divided by that scale), so that det3(A) neither
    # overflows nor underflows for badly scaled M, as the primal's SVD does not.
    (M,), (dM,) = primals, tangents
    R = _nearest_rotation(M)
    scale = jnp.max(jnp.abs(M), axis=(-2, -1))
    S = matmul(transpose(R), M / scale[..., None, None])
    X = matmul(transpose(R), dM)
    rhs = 2 * vee(X)
    A = trace(S)[..., None, None] * eye_like(S) - 0.5 * (S + transpose(S))
    w = jnp.sum(adjugate3(A) * rhs[..., None, :], axis=-1) / (det3(A) * scale)[..., None]
    return R, matmul(R, hat(w))


def project(M: ArrayLike) -> jax.Array:
    """The rotation matrix nearest to `M` in the Frobenius norm, with determinant +1.

    `U diag(1, 1, det(U V^T)) V^T` from the SVD `M = U S V^T`, so reflections are mapped to the
    nearest proper rotation, and the result does not depend on the scale of `M`. The derivative
    is the closed form of the polar decomposition's rotation factor (finite also where singular
    values repeat, e.g. at `M = I`).

    Args:
      M: (..., 3, 3) matrices of rank at least 2. A zero matrix gives NaN.

    Returns:
      (..., 3, 3) rotation matrices.
    """
    return _nearest_rotation(_matrix_arg(M, "M"))


def angle_between(R_a: ArrayLike, R_b: ArrayLike) -> jax.Array:
    """The angle of the rotation `R_a^T R_b` (the geodesic distance on SO(3)), radians.

    `atan2(sin t, cos t)` with `cos t = (tr(R_a^T R_b) - 1) / 2` and `sin t` from the skew
    part, which is accurate both near 0 and near pi (an `arccos` of the trace is not).

    Args:
      R_a: (..., 3, 3) rotation matrices.
      R_b: (..., 3, 3) rotation matrices; leading axes broadcast against `R_a`.

    Returns:
      (...) angles in [0, pi].
    """
    R_a, R_b = as_float_arrays(R_a=R_a, R_b=R_b)
    check_trailing_shape(R_a, "R_a", (3, 3))
    check_trailing_shape(R_b, "R_b", (3, 3))
    R_a, R_b = align_batch((R_a, 2, "R_a"), (R_b, 2, "R_b"))
    R_ab = matmul(transpose(R_a), R_b)
    cos = 0.5 * (trace(R_ab) - 1)
    sin = safe_norm(vee(R_ab))
    return jnp.arctan2(sin, cos)


def slerp(R_0: ArrayLike, R_1: ArrayLike, s: ArrayLike) -> jax.Array:
    """Geodesic interpolation `R_0 @ exp(s * log(R_0^T @ R_1))`.

    Args:
      R_0: (..., 3, 3) rotation matrices at `s = 0`.
      R_1: (..., 3, 3) rotation matrices at `s = 1`.
      s: (...) interpolation parameters, usually in [0, 1] (other values extrapolate).
        Leading axes of all three broadcast.

    Returns:
      (..., 3, 3) rotation matrices. For half-turn pairs the direction is either geodesic.
    """
    R_0, R_1, s = as_float_arrays(R_0=R_0, R_1=R_1, s=s)
    check_trailing_shape(R_0, "R_0", (3, 3))
    check_trailing_shape(R_1, "R_1", (3, 3))
    R_0, R_1, s = align_batch((R_0, 2, "R_0"), (R_1, 2, "R_1"), (s, 0, "s"))
    return retract(R_0, s[..., None] * local(R_0, R_1))


def retract(R: ArrayLike, delta: ArrayLike) -> jax.Array:
    """Right perturbation `R @ exp(delta)`: moves `R_a_b` by a rotation vector in frame `b`.

    Args:
      R: (..., 3, 3) rotation matrices.
      delta: (..., 3) rotation vectors; leading axes broadcast against `R`.

    Returns:
      (..., 3, 3) rotation matrices.
    """
    R, delta = as_float_arrays(R=R, delta=delta)
    check_trailing_shape(R, "R", (3, 3))
    check_trailing_shape(delta, "delta", (3,))
    R, delta = align_batch((R, 2, "R"), (delta, 1, "delta"))
    return matmul(R, exp(delta))


def local(R_0: ArrayLike, R_1: ArrayLike) -> jax.Array:
    """The rotation vector from `R_0` to `R_1`: `log(R_0^T @ R_1)`, so `retract(R_0,
    local(R_0, R_1))` is `R_1`.

    Args:
      R_0: (..., 3, 3) rotation matrices.
      R_1: (..., 3, 3) rotation matrices; leading axes broadcast against `R_0`.

    Returns:
      (..., 3) rotation vectors in the frame of `R_0`, angle in [0, pi].
    """
    R_0, R_1 = as_float_arrays(R_0=R_0, R_1=R_1)
    check_trailing_shape(R_0, "R_0", (3, 3))
    check_trailing_shape(R_1, "R_1", (3, 3))
    R_0, R_1 = align_batch((R_0, 2, "R_0"), (R_1, 2, "R_1"))
    return log(matmul(transpose(R_0), R_1))


def to_6d(R: ArrayLike) -> jax.Array:
    """The 6D representation: the first two columns of `R` (Zhou et al., CVPR 2019).

    Args:
      R: (..., 3, 3) rotation matrices.

    Returns:
      (..., 6) vectors `[R[:, 0], R[:, 1]]` (column 0, then column 1).
    """
    R = _matrix_arg(R, "R")
    return jnp.concatenate([R[..., :, 0], R[..., :, 1]], axis=-1)


def from_6d(x: ArrayLike) -> jax.Array:
    """Rotation matrices from 6D vectors by Gram-Schmidt (Zhou et al., CVPR 2019, eq. 16).

    The first column is `a / |a|`, the second the normalised part of `b` orthogonal to it, the
    third their cross product. Any `x` with non-parallel halves is accepted, so networks can
    regress it freely.

    Args:
      x: (..., 6) vectors `[a, b]`, `a` and `b` the (unnormalised) first and second columns.

    Returns:
      (..., 3, 3) rotation matrices. A zero `a`, or a `b` whose part orthogonal to `a` rounds to
      zero (parallel halves), gives NaN; nearly parallel halves give an ill-conditioned frame.
    """
    (x,) = as_float_arrays(x=x)
    check_trailing_shape(x, "x", (6,))
    a, b = x[..., :3], x[..., 3:]
    c0 = a / jnp.sqrt(dot(a, a))[..., None]
    b = b - dot(c0, b)[..., None] * c0
    c1 = b / jnp.sqrt(dot(b, b))[..., None]
    return jnp.stack([c0, c1, cross(c0, c1)], axis=-1)
