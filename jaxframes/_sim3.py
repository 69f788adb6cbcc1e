"""The similarity group Sim(3) on homogeneous (..., 4, 4) matrices `[[s R, t], [0, 1]]`.

A similarity maps `p` to `s R p + t` (scale `s > 0`); composition, application and
`jaxframes.invert` are those of the matrices. Tangent vectors are `xi = (v, omega, sigma)`,
(..., 7), with `sigma = log s`, translation first as for SE(3). `hat(xi) = [[hat(omega) +
sigma I, v], [0, 0]]` and `exp(xi)` is its matrix exponential (Sophus' chart): `[[e^sigma
so3.exp(omega), W v], [0, 1]]` with

    W = integral_0^1 e^(tau sigma) so3.exp(tau omega) dtau = A I + B hat(omega) + C hat(omega)^2,

    A = (e^sigma - 1) / sigma,
    B = (e^sigma (sigma a - cos theta) + 1) / (sigma^2 + theta^2),
    C = (A - e^sigma (a - sigma b)) / (sigma^2 + theta^2),

`theta = |omega|`, `a = sin(theta) / theta`, `b = (1 - cos theta) / theta^2` (from
`integral_0^1 e^(tau z) dtau = (e^z - 1) / z` at `z = sigma + i theta`). The closed forms lose
about `eps / |z|^2`, so for `|z| < 1` the coefficients come from their power series in `sigma`
and `theta^2`, and `A` from its own series for `|sigma| < 1`; values and gradients are then
exact across both limits and their coupling. Perturbations are on the right: `retract(S, d) =
S @ exp(d)`.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from typing import cast

import jax
import jax.numpy as jnp
from jax.custom_derivatives import SymbolicZero
from jax.typing import ArrayLike

from . import _checking, _so3
from ._frames import _assemble, _frame_arg, compose
from ._matrix import cross, dot, eye_like, matmul
from ._numerics import horner
from ._validation import align_batch, as_float_arrays, check_trailing_shape

__all__ = [
    "hat",
    "vee",
    "exp",
    "log",
    "adjoint",
    "left_jacobian",
    "right_jacobian",
    "retract",
    "local",
    "interpolate",
    "invert",
    "from_scale_rotation_translation",
    "scale",
    "rotation",
]


def _terms(dtype) -> int:
    """Series terms for `|z| < 1`: the n-th is below `1 / (n + 1)!` times a factor of order
    `n^2`, so 20 reach float64's precision and 12 float32's."""
    return 20 if jnp.finfo(dtype).bits > 32 else 12


def _tangent_arg(xi: ArrayLike, name: str = "xi") -> jax.Array:
    (xi,) = as_float_arrays(**{name: xi})
    check_trailing_shape(xi, name, (7,))
    return xi


@functools.cache
def _series(terms: int) -> tuple[tuple[tuple[float, ...], ...], ...]:
    """The power series of `B` and `C` in `sigma` and `theta^2` up to `z^(terms - 1)`: for each,
    rows `j` of the coefficients of `sigma^i theta^(2j)`.

    From `B = sum_n q_n / (n + 1)!` and `C = sum_n r_n / (n + 1)!` with `z^n = p_n + i theta q_n`
    and `r_n = (sigma^n - p_n) / theta^2`; by the binomial theorem `q_n = sum_k (-1)^k
    binom(n, 2k + 1) sigma^(n-2k-1) theta^(2k)` and `r_n = sum_(k>=1) (-1)^(k+1) binom(n, 2k)
    sigma^(n-2k) theta^(2k-2)`.
    """
    B = [[0.0] * terms for _ in range(terms)]
    C = [[0.0] * terms for _ in range(terms)]
    for n in range(1, terms):
        weight = 1 / math.factorial(n + 1)
        for k in range(n // 2 + 1):
            if 2 * k + 1 <= n:
                B[k][n - 2 * k - 1] += (-1) ** k * math.comb(n, 2 * k + 1) * weight
            if k >= 1:
                C[k - 1][n - 2 * k] += (-1) ** (k + 1) * math.comb(n, 2 * k) * weight
    return tuple(_trimmed(rows) for rows in (B, C))


def _trimmed(rows: Sequence[Sequence[float]]) -> tuple[tuple[float, ...], ...]:
    """Rows without their trailing zeros, and without trailing empty rows."""
    out = [tuple(row[: max((i + 1 for i, c in enumerate(row) if c), default=0)]) for row in rows]
    while out and not out[-1]:
        out.pop()
    return tuple(out)


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def _polynomial(rows: tuple[tuple[float, ...], ...], x: jax.Array, y: jax.Array) -> jax.Array:
    """`sum_ij rows[j][i] x^i y^j` (Horner's scheme in `y` of Horner's in `x`).

    Its derivatives are the polynomials of the differentiated coefficients, evaluated the same
    way (`_polynomial_tangent`), so a derivative of any order costs one evaluation per
    direction: differentiated by autodiff, Horner's scheme (or the series' recurrence) grows the
    program by its own size per order, and that dominated the compile of `left_jacobian`'s
    gradient (benchmarks/NOTES.md, Log).
    """
    result = jnp.zeros_like(x)
    for row in reversed(rows):
        result = result * y + (horner(x, row) if row else 0.0)
    return result


def _polynomial_tangent(rows, x, y, dx, dy) -> jax.Array:
    """The derivative of `_polynomial(rows, x, y)` along `(dx, dy)`."""
    by_x = _trimmed([[i * c for i, c in enumerate(row)][1:] for row in rows])
    by_y = _trimmed([[j * c for c in row] for j, row in enumerate(rows)][1:])
    tangent = jnp.zeros_like(x)
    for d_rows, d in ((by_x, dx), (by_y, dy)):
        if not isinstance(d, SymbolicZero):  # a direction held still costs nothing
            tangent = tangent + _polynomial(d_rows, x, y) * d
    return tangent


def _polynomial_jvp(rows, primals, tangents):
    return _polynomial(rows, *primals), _polynomial_tangent(rows, *primals, *tangents)


_polynomial.defjvp(_polynomial_jvp, symbolic_zeros=True)


@jax.custom_jvp
def _series_values(s: jax.Array, t_sq: jax.Array) -> tuple[jax.Array, jax.Array]:
    """`B` and `C` from their series (`_series`) at `sigma = s`, `theta^2 = t_sq`, by the
    recurrence `z^(n+1) = z z^n`, which shares its work between the two (all polynomials in
    `sigma` and `theta^2`): about half the operations of the two polynomials. Derivatives are
    the polynomials'."""
    p, q, r = jnp.ones_like(s), jnp.zeros_like(s), jnp.zeros_like(s)
    B, C = jnp.zeros_like(s), jnp.zeros_like(s)
    for n in range(1, _terms(s.dtype)):
        p, q, r = s * p - t_sq * q, p + s * q, s * r + q
        B = B + q / math.factorial(n + 1)
        C = C + r / math.factorial(n + 1)
    return B, C


def _series_values_jvp(primals, tangents):
    B_rows, C_rows = _series(_terms(primals[0].dtype))
    tangent_B = _polynomial_tangent(B_rows, *primals, *tangents)
    return _series_values(*primals), (tangent_B, _polynomial_tangent(C_rows, *primals, *tangents))


_series_values.defjvp(_series_values_jvp, symbolic_zeros=True)


def _scale_coefficient(sigma: jax.Array) -> jax.Array:
    """`A = (e^sigma - 1) / sigma = sum_n sigma^n / (n + 1)!`, the series for `|sigma| < 1`."""
    small = jnp.abs(sigma) < 1
    safe = jnp.where(small, 1.0, sigma)  # double where: the closed form never sees 0
    row = tuple(1 / math.factorial(n + 1) for n in range(_terms(sigma.dtype)))
    x = jnp.where(small, sigma, 0.0)
    series = cast(jax.Array, _polynomial((row,), x, jnp.zeros_like(x)))
    return jnp.where(small, series, jnp.expm1(safe) / safe)


def _coefficients(sigma: jax.Array, theta_sq: jax.Array) -> tuple[jax.Array, ...]:
    """`(A, B, C)` of `W = A I + B hat(omega) + C hat(omega)^2` from `sigma` and `theta^2`,
    each (..., 1)."""
    A = _scale_coefficient(sigma)
    small = sigma * sigma + theta_sq < 1
    s, t_sq = jnp.where(small, sigma, 0.0), jnp.where(small, theta_sq, 0.0)
    B_series, C_series = cast(tuple[jax.Array, jax.Array], _series_values(s, t_sq))
    # The closed forms, never evaluated at |z| < 1 (double where).
    s = jnp.where(small, 1.0, sigma)
    a, b = _so3._angle_coefficients(theta_sq, "ab")
    z_sq = s * s + theta_sq
    e = jnp.exp(s)
    B_closed = (e * (s * a - 1 + theta_sq * b) + 1) / z_sq
    C_closed = (jnp.where(small, 1.0, A) - e * (a - s * b)) / z_sq
    return A, jnp.where(small, B_series, B_closed), jnp.where(small, C_series, C_closed)


def _parts(xi: jax.Array) -> tuple[jax.Array, ...]:
    """`(v, omega, sigma, theta^2)` of tangents, `sigma` and `theta^2` (..., 1)."""
    omega = xi[..., 3:6]
    return xi[..., :3], omega, xi[..., 6:], _so3._squared_angle(omega)


def hat(xi: ArrayLike) -> jax.Array:
    """The 4x4 Lie-algebra matrices `[[hat(omega) + sigma I, v], [0, 0]]`.

    Args:
      xi: (..., 7) tangents `(v, omega, sigma)`, `sigma = log s`.

    Returns:
      (..., 4, 4) matrices with zero last row.
    """
    xi = _tangent_arg(xi)
    skew = _so3.hat(xi[..., 3:6])
    block = skew + xi[..., 6, None, None] * eye_like(skew)
    top = jnp.concatenate([block, xi[..., :3, None]], axis=-1)
    return jnp.concatenate([top, jnp.zeros_like(top[..., :1, :])], axis=-2)


def vee(Xi: ArrayLike) -> jax.Array:
    """Inverse of `hat`: `(v, omega, sigma)` of 4x4 Lie-algebra matrices.

    `omega` is read from the skew-symmetric part of the 3x3 block and `sigma` is a third of its
    trace, so a block that is not exactly `hat(omega) + sigma I` gives its nearest tangent.

    Args:
      Xi: (..., 4, 4) matrices `[[hat(omega) + sigma I, v], [0, 0]]`.

    Returns:
      (..., 7) tangents.
    """
    (Xi,) = as_float_arrays(Xi=Xi)
    check_trailing_shape(Xi, "Xi", (4, 4))
    block = Xi[..., :3, :3]
    omega = _so3.vee(0.5 * (block - jnp.swapaxes(block, -1, -2)))
    sigma = jnp.trace(block, axis1=-2, axis2=-1) / 3
    return jnp.concatenate([Xi[..., :3, 3], omega, sigma[..., None]], axis=-1)


def exp(xi: ArrayLike) -> jax.Array:
    """Similarities of tangents: the matrix exponential `[[e^sigma so3.exp(omega), W v], [0, 1]]`.

    Args:
      xi: (..., 7) tangents `(v, omega, sigma)`, `sigma = log s`.

    Returns:
      (..., 4, 4) similarities `[[s R, t], [0, 1]]`.
    """
    xi = _tangent_arg(xi)
    v, omega, sigma, theta_sq = _parts(xi)
    A, B, C = _coefficients(sigma, theta_sq)
    # W = A I + B hat(omega) + C hat(omega)^2 = (A - theta^2 C) I + B hat(omega) + C omega omega^T.
    t = _so3._combine_apply(omega, A - theta_sq * C, B, C, v)
    return _assemble(jnp.exp(sigma)[..., None] * _so3.exp(omega), t)


def _scale_and_rotation(S: jax.Array) -> tuple[jax.Array, jax.Array]:
    """`(s, R)` of `[[s R, t], [0, 1]]`: `s` from the Frobenius norm of `s R`."""
    M = S[..., :3, :3]
    s = jnp.sqrt(jnp.sum(M * M, axis=(-2, -1)) / 3)
    return s, M / s[..., None, None]


def log(S: ArrayLike) -> jax.Array:
    """Tangents of similarities, the inverse of `exp` for rotation angles in [0, pi].

    `omega = so3.log(R)`, `sigma = log s`, `v = W^-1 t` in closed form: on the eigenvectors of
    `hat(omega)`, `W` is `A` and `(e^z - 1) / z`, `z = sigma +- i theta`, so `W^-1 = (1/A) I -
    (B / m) hat(omega) + ((B^2 - P C) / (A m)) hat(omega)^2` with `P = A - theta^2 C` and
    `m = P^2 + theta^2 B^2`.

    Args:
      S: (..., 4, 4) similarities `[[s R, t], [0, 1]]`, `s > 0`.

    Returns:
      (..., 7) tangents `(v, omega, sigma)`, `|omega|` in [0, pi].
    """
    S = _frame_arg(S, "S")
    s, R = _scale_and_rotation(S)
    _checking.rotation_matrix(R, "sim3.log")
    omega, sigma = _so3.log(R), jnp.log(s)
    theta_sq = _so3._squared_angle(omega)
    A, B, C = _coefficients(sigma[..., None], theta_sq)
    P = A - theta_sq * C
    m = P * P + theta_sq * B * B
    z = (B * B - P * C) / (A * m)
    v = _so3._combine_apply(omega, 1 / A - theta_sq * z, -B / m, z, S[..., :3, 3])
    return jnp.concatenate([v, omega, sigma[..., None]], axis=-1)


def adjoint(S: ArrayLike) -> jax.Array:
    """The adjoint matrices `[[s R, hat(t) R, -t], [0, R, 0], [0, 0, 1]]`, so that
    `Ad(S) xi = vee(S hat(xi) S^-1)`.

    Args:
      S: (..., 4, 4) similarities.

    Returns:
      (..., 7, 7) matrices acting on `(v, omega, sigma)` tangents.
    """
    S = _frame_arg(S, "S")
    sR, t = S[..., :3, :3], S[..., :3, 3]
    _, R = _scale_and_rotation(S)
    last = jnp.zeros_like(S[..., :1, :]).at[..., 3].set(1)  # (0, 0, 0, 1) as a row
    rows = [
        jnp.concatenate([sR, matmul(_so3.hat(t), R), -t[..., None]], axis=-1),
        jnp.concatenate([jnp.zeros_like(R), R, jnp.zeros_like(t)[..., None]], axis=-1),
        jnp.concatenate([jnp.zeros_like(last[..., :3]), last], axis=-1),
    ]
    return jnp.concatenate(rows, axis=-2)


def _left_jacobian(xi: jax.Array) -> jax.Array:
    """`Jl(xi) = [[W, M, dt/dsigma - t], [0, Jl(omega), 0], [0, 0, 1]]`, where `t = W v` is the
    translation of `exp(xi)` and `M = dt/domega + hat(t) Jl(omega)` (from `d exp(xi) exp(xi)^-1`:
    the rotation's rows are SO(3)'s, the translation's `dt - (dsigma I + hat(Jl(omega)
    domega)) t`).

    With `u = omega x v`, `w = omega x u`, `s = omega . v` and `t = A v + B u + C w`:
    `dt/dsigma = A_s v + B_s u + C_s w` and `dt/domega = 2 (B_t u + C_t w) omega^T - B hat(v)
    + C (s I + omega v^T - 2 v omega^T)` (subscripts: derivatives in `sigma` and `theta^2`,
    from the coefficients' own forms); with `Jl(omega) = a I + b hat(omega) + c omega omega^T`
    and `t . omega = A s`, `hat(t) Jl(omega) = a hat(t) + b (omega t^T - A s I) + c (t x omega)
    omega^T`. Outer products and the scalar coefficients' derivatives only: the derivative of
    `exp` in seven directions, differentiated once more, compiled for minutes
    (benchmarks/NOTES.md, Log).
    """
    v, omega, sigma, theta_sq = _parts(xi)
    one = jnp.ones_like(sigma)
    (A, B, C), (A_s, B_s, C_s) = jax.jvp(lambda x: _coefficients(x, theta_sq), (sigma,), (one,))
    _, (_, B_t, C_t) = jax.jvp(lambda x: _coefficients(sigma, x), (theta_sq,), (one,))
    a, b, c = _so3._angle_coefficients(theta_sq, "abc")
    u = cross(omega, v)
    w = cross(omega, u)
    s = dot(omega, v)[..., None]
    t = A * v + B * u + C * w
    Jl_omega = _so3._combine(omega, a, b, c)
    left = 2 * (B_t * u + C_t * w) + c * cross(t, omega) - 2 * C * v  # times omega^T
    right = C * v + b * t  # omega times its transpose
    M = (
        left[..., :, None] * omega[..., None, :]
        + omega[..., :, None] * right[..., None, :]
        + _so3.hat(a * t - B * v)
        + ((C - b * A) * s)[..., None] * eye_like(Jl_omega)
    )
    scale_column = (A_s * v + B_s * u + C_s * w - t)[..., None]
    zeros = jnp.zeros_like(Jl_omega)
    rows = [
        jnp.concatenate([_so3._combine(omega, A - theta_sq * C, B, C), M, scale_column], axis=-1),
        jnp.concatenate([zeros, Jl_omega, jnp.zeros_like(scale_column)], axis=-1),
        jnp.concatenate([zeros[..., :1, :], zeros[..., :1, :], one[..., None]], axis=-1),
    ]
    return jnp.concatenate(rows, axis=-2)


def left_jacobian(xi: ArrayLike) -> jax.Array:
    """Left Jacobian: `exp(xi + d) ~= exp(Jl(xi) d) @ exp(xi)`.

    Args:
      xi: (..., 7) tangents `(v, omega, sigma)`.

    Returns:
      (..., 7, 7) matrices.
    """
    return _left_jacobian(_tangent_arg(xi))


def right_jacobian(xi: ArrayLike) -> jax.Array:
    """Right Jacobian `Jr(xi) = Jl(-xi)`: `exp(xi + d) ~= exp(xi) @ exp(Jr(xi) d)`.

    Args:
      xi: (..., 7) tangents `(v, omega, sigma)`.

    Returns:
      (..., 7, 7) matrices.
    """
    return _left_jacobian(-_tangent_arg(xi))


def invert(S: ArrayLike) -> jax.Array:
    """Inverse similarities in closed form: `[[R^T / s, -R^T t / s], [0, 1]]`.

    Args:
      S: (..., 4, 4) similarities.

    Returns:
      (..., 4, 4) similarities.
    """
    S = _frame_arg(S, "S")
    s, R = _scale_and_rotation(S)
    M_inv = jnp.swapaxes(R, -1, -2) / s[..., None, None]
    return _assemble(M_inv, -jnp.einsum("...ij,...j->...i", M_inv, S[..., :3, 3]))


def retract(S: ArrayLike, delta: ArrayLike) -> jax.Array:
    """Right perturbation `S @ exp(delta)`.

    Args:
      S: (..., 4, 4) similarities.
      delta: (..., 7) tangents; leading axes broadcast against `S`.

    Returns:
      (..., 4, 4) similarities.
    """
    S, delta = as_float_arrays(S=S, delta=delta)
    check_trailing_shape(S, "S", (4, 4))
    check_trailing_shape(delta, "delta", (7,))
    S, delta = align_batch((S, 2, "S"), (delta, 1, "delta"))
    return compose(S, exp(delta))


def local(S_0: ArrayLike, S_1: ArrayLike) -> jax.Array:
    """The tangent from `S_0` to `S_1`: `log(inv(S_0) @ S_1)`, so `retract(S_0, local(S_0,
    S_1))` is `S_1`.

    Args:
      S_0: (..., 4, 4) similarities.
      S_1: (..., 4, 4) similarities; leading axes broadcast against `S_0`.

    Returns:
      (..., 7) tangents in the frame of `S_0`.
    """
    S_0, S_1 = as_float_arrays(S_0=S_0, S_1=S_1)
    check_trailing_shape(S_0, "S_0", (4, 4))
    check_trailing_shape(S_1, "S_1", (4, 4))
    S_0, S_1 = align_batch((S_0, 2, "S_0"), (S_1, 2, "S_1"))
    return log(compose(invert(S_0), S_1))


def interpolate(S_0: ArrayLike, S_1: ArrayLike, u: ArrayLike) -> jax.Array:
    """Geodesic interpolation `S_0 @ exp(u * local(S_0, S_1))`: rotation, translation and log
    scale move together.

    Args:
      S_0: (..., 4, 4) similarities at `u = 0`.
      S_1: (..., 4, 4) similarities at `u = 1`.
      u: (...) interpolation parameters in [0, 1] (others extrapolate). Leading axes of all
        three broadcast.

    Returns:
      (..., 4, 4) similarities.
    """
    S_0, S_1, u = as_float_arrays(S_0=S_0, S_1=S_1, u=u)
    check_trailing_shape(S_0, "S_0", (4, 4))
    check_trailing_shape(S_1, "S_1", (4, 4))
    S_0, S_1, u = align_batch((S_0, 2, "S_0"), (S_1, 2, "S_1"), (u, 0, "u"))
    return retract(S_0, u[..., None] * local(S_0, S_1))


def from_scale_rotation_translation(s: ArrayLike, R: ArrayLike, t: ArrayLike) -> jax.Array:
    """Similarities `[[s R, t], [0, 1]]`, mapping `p` to `s R p + t`.

    Args:
      s: (...) positive scales.
      R: (..., 3, 3) rotation matrices.
      t: (..., 3) translations. Leading axes of all three broadcast.

    Returns:
      (..., 4, 4) similarities.
    """
    s, R, t = as_float_arrays(s=s, R=R, t=t)
    check_trailing_shape(R, "R", (3, 3))
    check_trailing_shape(t, "t", (3,))
    s, R, t = align_batch((s, 0, "s"), (R, 2, "R"), (t, 1, "t"))
    return _assemble(s[..., None, None] * R, t)


def scale(S: ArrayLike) -> jax.Array:
    """The (...) scales `s` of similarities `[[s R, t], [0, 1]]` (the Frobenius norm of `s R`
    over `sqrt(3)`)."""
    return _scale_and_rotation(_frame_arg(S, "S"))[0]


def rotation(S: ArrayLike) -> jax.Array:
    """The (..., 3, 3) rotations `R` of similarities `[[s R, t], [0, 1]]` (the translation is
    `jaxframes.translation(S)`)."""
    return _scale_and_rotation(_frame_arg(S, "S"))[1]
