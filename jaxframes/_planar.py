"""The planar groups: SO(2) rotations (..., 2, 2) and SE(2) frames (..., 3, 3).

SO(2)'s tangent is the angle as a (..., 1) vector; SE(2)'s is `(v_x, v_y, theta)`,
translation first, with right perturbations as in 3D (CONVENTIONS.md). `exp((v, theta)) =
[[R(theta), V(theta) v], [0, 1]]` with `V = [[a, -b], [b, a]]`, `a = sin(theta) / theta`, `b =
(1 - cos(theta)) / theta`, and `V^-1 = [[c, d], [-d, c]]` with `d = theta / 2` and `c = d
cot(d)` (Barfoot, "State Estimation for Robotics", 2017, sec. 7.1.9 for the 3D analogue;
Sola et al., "A micro Lie theory", 2018, appendix C). Near `theta = 0` the coefficients switch
to their Taylor series (double where), so values and gradients are exact there.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from ._frames import _assemble
from ._numerics import horner, small_angle_threshold
from ._validation import align_batch, as_float_arrays, check_trailing_shape

__all__ = [
    "so2_exp",
    "so2_log",
    "so2_hat",
    "so2_vee",
    "so2_from_angle",
    "so2_to_angle",
    "so2_retract",
    "so2_local",
    "so2_interpolate",
    "se2_exp",
    "se2_log",
    "se2_hat",
    "se2_vee",
    "se2_adjoint",
    "se2_left_jacobian",
    "se2_left_jacobian_inverse",
    "se2_right_jacobian",
    "se2_right_jacobian_inverse",
    "se2_invert",
    "se2_retract",
    "se2_local",
    "se2_interpolate",
]


def _arg(x: ArrayLike, name: str, trailing: tuple[int, ...]) -> jax.Array:
    (x,) = as_float_arrays(**{name: x})
    check_trailing_shape(x, name, trailing)
    return x


def _pair(x: ArrayLike, y: ArrayLike, names: tuple[str, str], trailing: tuple[tuple, tuple]):
    """Two arguments of one float dtype, their trailing shapes checked, batch axes aligned."""
    x, y = as_float_arrays(**{names[0]: x, names[1]: y})
    check_trailing_shape(x, names[0], trailing[0])
    check_trailing_shape(y, names[1], trailing[1])
    return align_batch((x, len(trailing[0]), names[0]), (y, len(trailing[1]), names[1]))


def _rotation(c: jax.Array, s: jax.Array) -> jax.Array:
    """(..., 2, 2) `[[c, -s], [s, c]]`."""
    return jnp.stack([jnp.stack([c, -s], axis=-1), jnp.stack([s, c], axis=-1)], axis=-2)


def _angle(R: jax.Array) -> jax.Array:
    return jnp.arctan2(R[..., 1, 0], R[..., 0, 0])


def so2_from_angle(theta: ArrayLike) -> jax.Array:
    """Rotations by the angles `theta` (...): (..., 2, 2) `[[cos, -sin], [sin, cos]]`."""
    (theta,) = as_float_arrays(theta=theta)
    return _rotation(jnp.cos(theta), jnp.sin(theta))


def so2_to_angle(R: ArrayLike) -> jax.Array:
    """The angles (...) in (-pi, pi] of rotations (..., 2, 2)."""
    return _angle(_arg(R, "R", (2, 2)))


def so2_exp(theta: ArrayLike) -> jax.Array:
    """SO(2)'s exponential: (..., 1) angles to (..., 2, 2) rotations."""
    theta = _arg(theta, "theta", (1,))
    return _rotation(jnp.cos(theta[..., 0]), jnp.sin(theta[..., 0]))


def so2_log(R: ArrayLike) -> jax.Array:
    """SO(2)'s logarithm: (..., 2, 2) rotations to (..., 1) angles in (-pi, pi]."""
    return _angle(_arg(R, "R", (2, 2)))[..., None]


def so2_hat(theta: ArrayLike) -> jax.Array:
    """(..., 1) angles to (..., 2, 2) skew matrices `[[0, -theta], [theta, 0]]`."""
    theta = _arg(theta, "theta", (1,))[..., 0]
    return _rotation(jnp.zeros_like(theta), theta)


def so2_vee(Phi: ArrayLike) -> jax.Array:
    """(..., 2, 2) skew matrices to (..., 1) angles (the antisymmetric part's entry)."""
    Phi = _arg(Phi, "Phi", (2, 2))
    return (0.5 * (Phi[..., 1, 0] - Phi[..., 0, 1]))[..., None]


def so2_retract(R: ArrayLike, delta: ArrayLike) -> jax.Array:
    """`R @ exp(delta)`, delta (..., 1)."""
    R, delta = _pair(R, delta, ("R", "delta"), ((2, 2), (1,)))
    return R @ so2_exp(delta)


def so2_local(R_0: ArrayLike, R_1: ArrayLike) -> jax.Array:
    """`log(R_0^T @ R_1)`: the (..., 1) angle from `R_0` to `R_1`."""
    R_0, R_1 = _pair(R_0, R_1, ("R_0", "R_1"), ((2, 2), (2, 2)))
    return so2_log(jnp.swapaxes(R_0, -1, -2) @ R_1)


def so2_interpolate(R_0: ArrayLike, R_1: ArrayLike, s: ArrayLike) -> jax.Array:
    """Geodesic interpolation `R_0 @ exp(s * local(R_0, R_1))`, s (...)."""
    R_0, R_1, s = as_float_arrays(R_0=R_0, R_1=R_1, s=s)
    R_0, R_1, s = align_batch((R_0, 2, "R_0"), (R_1, 2, "R_1"), (s, 0, "s"))
    return so2_retract(R_0, s[..., None] * so2_local(R_0, R_1))


# Taylor series in theta^2: a = sin t / t, b / t = (1 - cos t) / t^2, c = d cot d (d = t / 2),
# e / t = (t - sin t) / t^3.
_A = (1.0, -1 / 6, 1 / 120, -1 / 5040)
_B = (0.5, -1 / 24, 1 / 720, -1 / 40320)
_C = (1.0, -1 / 12, -1 / 720, -1 / 30240)
_E = (1 / 6, -1 / 120, 1 / 5040, -1 / 362880)


def _coefficients(theta: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """`(a, b, c, e)` at angles (...): `a = sin t / t`, `b = (1 - cos t) / t`, `c = (t / 2)
    cot(t / 2)` (of `V` and `V^-1`, module docstring) and `e = (t - sin t) / t^2` (of the
    Jacobians)."""
    t_sq = theta * theta
    small = t_sq < small_angle_threshold(theta.dtype) ** 2
    t = jnp.where(small, 1.0, theta)
    sin = jnp.sin(t)
    half_sin, half_cos = jnp.sin(0.5 * t), jnp.cos(0.5 * t)
    a = jnp.where(small, horner(t_sq, _A), sin / t)
    b = jnp.where(small, horner(t_sq, _B) * theta, 2 * half_sin * half_sin / t)
    c = jnp.where(small, horner(t_sq, _C), 0.5 * t * half_cos / half_sin)
    e = jnp.where(small, horner(t_sq, _E) * theta, (t - sin) / (t * t))
    return a, b, c, e


def se2_exp(xi: ArrayLike) -> jax.Array:
    """SE(2)'s exponential: (..., 3) tangents `(v_x, v_y, theta)` to (..., 3, 3) frames."""
    xi = _arg(xi, "xi", (3,))
    vx, vy, theta = xi[..., 0], xi[..., 1], xi[..., 2]
    a, b, _, _ = _coefficients(theta)
    t = jnp.stack([a * vx - b * vy, b * vx + a * vy], axis=-1)
    return _assemble(_rotation(jnp.cos(theta), jnp.sin(theta)), t)


def se2_log(T: ArrayLike) -> jax.Array:
    """SE(2)'s logarithm: (..., 3, 3) frames to (..., 3) tangents, theta in (-pi, pi]."""
    T = _arg(T, "T", (3, 3))
    theta = _angle(T[..., :2, :2])
    _, _, c, _ = _coefficients(theta)
    d = 0.5 * theta
    tx, ty = T[..., 0, 2], T[..., 1, 2]
    return jnp.stack([c * tx + d * ty, -d * tx + c * ty, theta], axis=-1)


def _jacobian(xi: jax.Array, side: float, inverse: bool) -> jax.Array:
    """SE(2)'s right (side +1) or left (side -1) Jacobian `[[A, c], [0, 1]]`, or its inverse
    `[[A^-1, -A^-1 c], [0, 1]]` (Sola et al. 2018, eqs. 163-164): `A = [[a, s b], [-s b,
    a]]`, `c = (rho_1 e - s rho_2 h, s rho_1 h + rho_2 e)` with `h = b / theta`, `e` as in
    `_coefficients`; `Jl(xi) = Jr(-xi)`."""
    r1, r2, theta = xi[..., 0], xi[..., 1], xi[..., 2]
    a, b, _, e = _coefficients(theta)
    small = theta * theta < small_angle_threshold(theta.dtype) ** 2
    h = jnp.where(small, horner(theta * theta, _B), b / jnp.where(small, 1.0, theta))
    A = [[a, side * b], [-side * b, a]]
    c = [r1 * e - side * r2 * h, side * r1 * h + r2 * e]
    if inverse:
        det = a * a + b * b  # (sin(t/2) / (t/2))^2 >= 4 / pi^2 for |t| <= pi
        A = [[A[1][1] / det, -A[0][1] / det], [-A[1][0] / det, A[0][0] / det]]
        c = [-(A[0][0] * c[0] + A[0][1] * c[1]), -(A[1][0] * c[0] + A[1][1] * c[1])]
    return _assemble(jnp.stack([jnp.stack(row, axis=-1) for row in A], axis=-2), jnp.stack(c, -1))


def se2_right_jacobian(xi: ArrayLike) -> jax.Array:
    """(..., 3, 3) right Jacobian: `exp(xi + d) ~= exp(xi) @ exp(Jr(xi) d)`."""
    return _jacobian(_arg(xi, "xi", (3,)), 1.0, False)


def se2_left_jacobian(xi: ArrayLike) -> jax.Array:
    """(..., 3, 3) left Jacobian: `exp(xi + d) ~= exp(Jl(xi) d) @ exp(xi)`; `Jl(xi) =
    Jr(-xi)`."""
    return _jacobian(_arg(xi, "xi", (3,)), -1.0, False)


def se2_right_jacobian_inverse(xi: ArrayLike) -> jax.Array:
    """(..., 3, 3) inverse of `se2_right_jacobian`, in closed form."""
    return _jacobian(_arg(xi, "xi", (3,)), 1.0, True)


def se2_left_jacobian_inverse(xi: ArrayLike) -> jax.Array:
    """(..., 3, 3) inverse of `se2_left_jacobian`, in closed form."""
    return _jacobian(_arg(xi, "xi", (3,)), -1.0, True)


def se2_hat(xi: ArrayLike) -> jax.Array:
    """(..., 3) tangents to (..., 3, 3) matrices `[[0, -theta, v_x], [theta, 0, v_y], [0, 0,
    0]]`."""
    xi = _arg(xi, "xi", (3,))
    zero = jnp.zeros_like(xi[..., 2])
    top = jnp.concatenate([_rotation(zero, xi[..., 2]), xi[..., :2, None]], axis=-1)
    return jnp.concatenate([top, jnp.zeros_like(top[..., :1, :])], axis=-2)


def se2_vee(X: ArrayLike) -> jax.Array:
    """(..., 3, 3) matrices of se(2) to (..., 3) tangents."""
    X = _arg(X, "X", (3, 3))
    theta = 0.5 * (X[..., 1, 0] - X[..., 0, 1])
    return jnp.stack([X[..., 0, 2], X[..., 1, 2], theta], axis=-1)


def se2_adjoint(T: ArrayLike) -> jax.Array:
    """(..., 3, 3) `Ad(T) = [[R, (t_y, -t_x)^T], [0, 1]]`: `Ad(T) xi = vee(T hat(xi) T^-1)`."""
    T = _arg(T, "T", (3, 3))
    t = jnp.stack([T[..., 1, 2], -T[..., 0, 2]], axis=-1)
    return _assemble(T[..., :2, :2], t)


def se2_invert(T: ArrayLike) -> jax.Array:
    """(..., 3, 3) inverses of rigid frames, `[[R^T, -R^T t], [0, 1]]`."""
    T = _arg(T, "T", (3, 3))
    R_t = jnp.swapaxes(T[..., :2, :2], -1, -2)
    return _assemble(R_t, -jnp.einsum("...ij,...j->...i", R_t, T[..., :2, 2]))


def se2_retract(T: ArrayLike, delta: ArrayLike) -> jax.Array:
    """`T @ exp(delta)`, delta (..., 3)."""
    T, delta = _pair(T, delta, ("T", "delta"), ((3, 3), (3,)))
    return T @ se2_exp(delta)


def se2_local(T_0: ArrayLike, T_1: ArrayLike) -> jax.Array:
    """`log(T_0^-1 @ T_1)`: the (..., 3) tangent from `T_0` to `T_1`."""
    T_0, T_1 = _pair(T_0, T_1, ("T_0", "T_1"), ((3, 3), (3, 3)))
    return se2_log(se2_invert(T_0) @ T_1)


def se2_interpolate(T_0: ArrayLike, T_1: ArrayLike, s: ArrayLike) -> jax.Array:
    """Geodesic interpolation `T_0 @ exp(s * local(T_0, T_1))`, s (...)."""
    T_0, T_1, s = as_float_arrays(T_0=T_0, T_1=T_1, s=s)
    T_0, T_1, s = align_batch((T_0, 2, "T_0"), (T_1, 2, "T_1"), (s, 0, "s"))
    return se2_retract(T_0, s[..., None] * se2_local(T_0, T_1))
