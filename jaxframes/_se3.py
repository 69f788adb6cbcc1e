"""The rigid-motion group SE(3) on homogeneous (..., 4, 4) frames.

Tangent vectors are twists `xi = (v, omega)`, (..., 6), translation part FIRST (jaxlie, Sophus,
manif, PyPose order). `hat(xi) = [[hat(omega), v], [0, 0]]` and
`exp(xi) = [[so3.exp(omega), V(omega) v], [0, 1]]` with `V = so3.left_jacobian`. Perturbations
are on the right: `retract(T, d) = T @ exp(d)`, `local(T0, T1) = log(inv(T0) @ T1)`.
Jacobians: `exp(xi + d) ~= exp(xi) @ exp(Jr(xi) d)`, `exp(xi + d) ~= exp(Jl(xi) d) @ exp(xi)`.
Formulas: Barfoot, "State Estimation for Robotics" (2017), section 7.1.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from . import _checking, _so3
from ._frames import _assemble, _frame_arg, compose, invert_rigid
from ._matrix import dot, eye_like, matmul, transpose
from ._validation import align_batch, as_float_arrays, check_trailing_shape
from ._xla_cpu import log_angle, stack_by_select

__all__ = [
    "hat",
    "vee",
    "exp",
    "log",
    "adjoint",
    "left_jacobian",
    "right_jacobian",
    "left_jacobian_inverse",
    "right_jacobian_inverse",
    "retract",
    "local",
    "interpolate",
]


def _twist_arg(xi: ArrayLike, name: str = "xi") -> jax.Array:
    (xi,) = as_float_arrays(**{name: xi})
    check_trailing_shape(xi, name, (6,))
    return xi


def hat(xi: ArrayLike) -> jax.Array:
    """The 4x4 Lie-algebra matrices `[[hat(omega), v], [0, 0]]` of twists.

    Args:
      xi: (..., 6) twists `(v, omega)`.

    Returns:
      (..., 4, 4) matrices with zero last row.
    """
    xi = _twist_arg(xi)
    top = jnp.concatenate([_so3.hat(xi[..., 3:]), xi[..., :3, None]], axis=-1)
    return jnp.concatenate([top, jnp.zeros_like(top[..., :1, :])], axis=-2)


def vee(Xi: ArrayLike) -> jax.Array:
    """Inverse of `hat`: the twist `(v, omega)` of a 4x4 Lie-algebra matrix.

    Args:
      Xi: (..., 4, 4) matrices `[[hat(omega), v], [0, 0]]`.

    Returns:
      (..., 6) twists.
    """
    (Xi,) = as_float_arrays(Xi=Xi)
    check_trailing_shape(Xi, "Xi", (4, 4))
    return jnp.concatenate([Xi[..., :3, 3], _so3.vee(Xi[..., :3, :3])], axis=-1)


def exp(xi: ArrayLike) -> jax.Array:
    """Rigid frames of twists: `[[so3.exp(omega), Jl(omega) v], [0, 1]]`.

    The translation uses the left Jacobian `V = Jl(omega)`, not the rotation, so a tiny
    rotation with a huge translation keeps full relative accuracy.

    Args:
      xi: (..., 6) twists `(v, omega)`.

    Returns:
      (..., 4, 4) rigid frames.
    """
    xi = _twist_arg(xi)
    v, omega = xi[..., :3], xi[..., 3:]
    a, b, c = _so3._coefficients(omega, "abc")
    R = _so3._combine(omega, 1 - b * _so3._squared_angle(omega), a, b)
    return _assemble(R, _so3._combine_apply(omega, a, b, c, v))  # V v


def log(T: ArrayLike) -> jax.Array:
    """Twists of rigid frames, the inverse of `exp` for rotation angles in [0, pi].

    `omega = so3.log(R)`, `v = Jl(omega)^-1 t` (closed form, finite up to and including pi).

    Args:
      T: (..., 4, 4) rigid frames.

    Returns:
      (..., 6) twists `(v, omega)`, `|omega|` in [0, pi].
    """
    T = _frame_arg(T)
    _checking.rotation_matrix(T[..., :3, :3], "se3.log")
    w, u, n_sq = _so3._log_quaternion(T[..., :3, :3])
    f, c, g = log_angle(w, n_sq)
    # v = Jl(omega)^-1 t = c t - omega x t / 2 + d omega (omega . t) (see
    # so3.left_jacobian_inverse) with omega = f u, d f^2 = g and 1 - d |omega|^2 = c.
    t = [T[..., i, 3] for i in range(3)]
    u_x_t = [u[1] * t[2] - u[2] * t[1], u[2] * t[0] - u[0] * t[2], u[0] * t[1] - u[1] * t[0]]
    u_t = g * (u[0] * t[0] + u[1] * t[1] + u[2] * t[2])
    v = [c * t[i] - 0.5 * f * u_x_t[i] + u_t * u[i] for i in range(3)]
    return stack_by_select(v + [f * x for x in u])


def adjoint(T: ArrayLike) -> jax.Array:
    """The adjoint matrices `Ad(T) = [[R, hat(t) R], [0, R]]`, so `Ad(T) xi = vee(T hat(xi) T^-1)`.

    Args:
      T: (..., 4, 4) rigid frames.

    Returns:
      (..., 6, 6) matrices acting on `(v, omega)` twists.
    """
    T = _frame_arg(T)
    R, t = T[..., :3, :3], T[..., :3, 3]
    top = jnp.concatenate([R, matmul(_so3.hat(t), R)], axis=-1)
    bottom = jnp.concatenate([jnp.zeros_like(R), R], axis=-1)
    return jnp.concatenate([top, bottom], axis=-2)


def _q_block(xi: jax.Array) -> jax.Array:
    """The upper-right block Q of the SE(3) left Jacobian (Barfoot 2017, eq 7.86).

    Barfoot's products of `P = hat(omega)` and `V = hat(v)` reduced by
    `hat(a) hat(b) = b a^T - (a . b) I` (so `PVP = -s P`, `P^2 V = u omega^T - s P`,
    `V P^2 = -omega u^T - s P` and `u omega^T - omega u^T = hat(omega x u)`, with
    `t = |omega|`, `s = omega . v`, `u = omega x v`, `omega x u = s omega - t^2 v`):
    `Q = hat((1/2 - e t^2) v + (2e - c) s omega) + c (v omega^T + omega v^T)
    - 2 f s omega omega^T + 2 s (f t^2 - c) I`. A few outer products instead of nine 3x3
    products, which XLA CPU fused into each other's entries (benchmarks/NOTES.md, "least
    squares").
    """
    v, omega = xi[..., :3], xi[..., 3:]
    c, e, f = _so3._coefficients(omega, "cef")
    t_sq = _so3._squared_angle(omega)
    s = dot(omega, v)[..., None]
    skew = _so3.hat((0.5 - e * t_sq) * v + (2 * e - c) * s * omega)
    v_omega = v[..., :, None] * omega[..., None, :]
    return (
        skew
        + c[..., None] * (v_omega + transpose(v_omega))
        - (2 * f * s)[..., None] * (omega[..., :, None] * omega[..., None, :])
        + (2 * s * (f * t_sq - c))[..., None] * eye_like(skew)
    )


def _blocks(diagonal: jax.Array, upper: jax.Array) -> jax.Array:
    """`[[diagonal, upper], [0, diagonal]]` from (..., 3, 3) blocks."""
    top = jnp.concatenate([diagonal, upper], axis=-1)
    bottom = jnp.concatenate([jnp.zeros_like(diagonal), diagonal], axis=-1)
    return jnp.concatenate([top, bottom], axis=-2)


def left_jacobian(xi: ArrayLike) -> jax.Array:
    """Left Jacobian: `exp(xi + d) ~= exp(Jl(xi) d) @ exp(xi)`; `[[Jl(w), Q], [0, Jl(w)]]`.

    Args:
      xi: (..., 6) twists `(v, omega)`.

    Returns:
      (..., 6, 6) matrices.
    """
    xi = _twist_arg(xi)
    return _blocks(_so3.left_jacobian(xi[..., 3:]), _q_block(xi))


def right_jacobian(xi: ArrayLike) -> jax.Array:
    """Right Jacobian `Jr(xi) = Jl(-xi)`: `exp(xi + d) ~= exp(xi) @ exp(Jr(xi) d)`.

    Args:
      xi: (..., 6) twists `(v, omega)`.

    Returns:
      (..., 6, 6) matrices.
    """
    return left_jacobian(-_twist_arg(xi))


def left_jacobian_inverse(xi: ArrayLike) -> jax.Array:
    """Inverse of the left Jacobian in closed form: `[[Jl^-1, -Jl^-1 Q Jl^-1], [0, Jl^-1]]`.

    Args:
      xi: (..., 6) twists `(v, omega)`, rotation angle below 2 pi.

    Returns:
      (..., 6, 6) matrices.
    """
    return _blocks(*_left_jacobian_inverse_blocks(_twist_arg(xi)))


def _left_jacobian_inverse_blocks(xi: jax.Array) -> tuple[jax.Array, jax.Array]:
    """`(Jl^-1(omega), -Jl^-1(omega) Q Jl^-1(omega))`: the diagonal and upper-right (..., 3, 3)
    blocks of the SE(3) left Jacobian's inverse."""
    J_inv = _so3.left_jacobian_inverse(xi[..., 3:])
    return J_inv, -matmul(matmul(J_inv, _q_block(xi)), J_inv)


def right_jacobian_inverse(xi: ArrayLike) -> jax.Array:
    """Inverse of the right Jacobian, `Jr^-1(xi) = Jl^-1(-xi)`.

    Args:
      xi: (..., 6) twists `(v, omega)`, rotation angle below 2 pi.

    Returns:
      (..., 6, 6) matrices.
    """
    return left_jacobian_inverse(-_twist_arg(xi))


def retract(T: ArrayLike, delta: ArrayLike) -> jax.Array:
    """Right perturbation `T @ exp(delta)`: moves `T_a_b` by a twist expressed in frame `b`.

    Args:
      T: (..., 4, 4) rigid frames.
      delta: (..., 6) twists `(v, omega)`; leading axes broadcast against `T`.

    Returns:
      (..., 4, 4) rigid frames.
    """
    T, delta = as_float_arrays(T=T, delta=delta)
    check_trailing_shape(T, "T", (4, 4))
    check_trailing_shape(delta, "delta", (6,))
    T, delta = align_batch((T, 2, "T"), (delta, 1, "delta"))
    return compose(T, exp(delta))


def local(T_0: ArrayLike, T_1: ArrayLike) -> jax.Array:
    """The twist from `T_0` to `T_1`: `log(inv(T_0) @ T_1)`, so `retract(T_0, local(T_0, T_1))`
    is `T_1`.

    Args:
      T_0: (..., 4, 4) rigid frames.
      T_1: (..., 4, 4) rigid frames; leading axes broadcast against `T_0`.

    Returns:
      (..., 6) twists `(v, omega)` in the frame of `T_0`.
    """
    T_0, T_1 = as_float_arrays(T_0=T_0, T_1=T_1)
    check_trailing_shape(T_0, "T_0", (4, 4))
    check_trailing_shape(T_1, "T_1", (4, 4))
    T_0, T_1 = align_batch((T_0, 2, "T_0"), (T_1, 2, "T_1"))
    return log(compose(invert_rigid(T_0), T_1))


def interpolate(T_0: ArrayLike, T_1: ArrayLike, s: ArrayLike) -> jax.Array:
    """Geodesic interpolation `T_0 @ exp(s * local(T_0, T_1))` (screw motion).

    Args:
      T_0: (..., 4, 4) rigid frames at `s = 0`.
      T_1: (..., 4, 4) rigid frames at `s = 1`.
      s: (...) interpolation parameters in [0, 1] (others extrapolate). Leading axes of all
        three broadcast.

    Returns:
      (..., 4, 4) rigid frames.
    """
    T_0, T_1, s = as_float_arrays(T_0=T_0, T_1=T_1, s=s)
    check_trailing_shape(T_0, "T_0", (4, 4))
    check_trailing_shape(T_1, "T_1", (4, 4))
    T_0, T_1, s = align_batch((T_0, 2, "T_0"), (T_1, 2, "T_1"), (s, 0, "s"))
    return retract(T_0, s[..., None] * local(T_0, T_1))
