"""Uncertain poses `(T, Sigma)`: composition, inverse, relative pose, fusion, distance, sampling.

Convention (CONVENTIONS.md, "Uncertainty"): a covariance belongs to the RIGHT perturbation of
its pose, in the tangent's order: `T_true = T @ se3.exp(eps)`, `eps ~ N(0, Sigma)`, `Sigma`
(..., 6, 6) in `(v, omega)` order (translation first). `eps` is a twist in the frame `b` of
`T = T_a_b`. Left perturbations and `(omega, v)` orders (COLMAP, GTSAM) are reached by the
converters in `jaxframes.convert`.

The derivations use `exp(x) @ T = T @ exp(Ad(T^-1) x)` (`Ad = se3.adjoint`):

* inverse: `(T exp(eps))^-1 = exp(-eps) T^-1 = T^-1 exp(-Ad(T) eps)`, so the inverse's
  covariance is `Ad(T) Sigma Ad(T)^T`, exactly (a linear map of `eps`).
* composition: `T_a exp(eps_a) T_b exp(eps_b) = T_a T_b exp(Ad(T_b^-1) eps_a) exp(eps_b)`, so
  the product's error is `BCH(e_1, e_2)`, the Baker-Campbell-Hausdorff combination
  `log(exp(e_1) exp(e_2))` of `e_1 = Ad(T_b^-1) eps_a` and `e_2 = eps_b`. To first order it
  is `e_1 + e_2`: `Sigma = Ad(T_b^-1) Sigma_a Ad(T_b^-1)^T + Sigma_b`.

The fourth-order covariance of the composition is that of Barfoot and Furgale, "Associating
Uncertainty With Three-Dimensional Poses for Use in Estimation Problems", IEEE T-RO 30(3),
2014, sec. III ("Compounding poses"). They perturb on the LEFT, `T = exp(xi^) T_bar` with
`xi = (rho, phi)`, translation first, and write `T_1 T_2 = exp(xi_1) exp(xi_2') T_1_bar
T_2_bar`, `xi_2' = Ad(T_1_bar) xi_2`: their result is the covariance of `BCH(xi_1, xi_2')`
for independent zero-mean Gaussians, a function of `Sigma_1` and `Sigma_2'` only. Our error is
`BCH(e_1, e_2)` of the same kind, and their twist order and `Ad` are ours, so their formula
applies with their `Sigma_1` read as `cov(e_1) = Ad(T_b^-1) Sigma_a Ad(T_b^-1)^T` (the left
factor) and their `Sigma_2'` as `cov(e_2) = Sigma_b`. (Equivalently: convert to left
perturbations with `Ad(T)`, apply their formula, convert back; `BCH` commutes with `Ad`.)

Fusion (`fuse`) minimises `sum_i |log(T_i^-1 T)|^2_{Sigma_i^-1}` by Gauss-Newton on the
manifold, as Barfoot and Furgale's sec. IV ("Fusing poses") does in the left convention (the
two objectives are the same function of `T`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from . import _se3
from ._averaging import mean_frames
from ._frames import compose as _compose_frames
from ._frames import invert_rigid
from ._matrix import eye_like, matmul, matvec, trace, transpose
from ._validation import align_batch, as_float_arrays, check_trailing_shape

__all__ = ["compose", "invert", "relative", "fuse", "mahalanobis", "sample"]

#: The orders of `compose` and `relative`: first order and Barfoot and Furgale's fourth.
ORDERS = (1, 4)

_FRAME = (4, 4)
_COVARIANCE = (6, 6)


def _checked(**named: tuple[ArrayLike, tuple[int, ...]]) -> tuple[jax.Array, ...]:
    """Named `(argument, trailing shape)` pairs as arrays of one float dtype, their trailing
    shapes checked and their batch axes aligned (`align_batch`)."""
    arrays = as_float_arrays(**{name: value for name, (value, _) in named.items()})
    pairs = []
    for array, (name, (_, trailing)) in zip(arrays, named.items(), strict=True):
        check_trailing_shape(array, name, trailing)
        pairs.append((array, len(trailing), name))
    return align_batch(*pairs)


def _congruence(A: jax.Array, Sigma: jax.Array) -> jax.Array:
    """`A Sigma A^T`, symmetrised (the two triangles agree to rounding only)."""
    S = matmul(matmul(A, Sigma), transpose(A))
    return 0.5 * (S + transpose(S))


def _to_left(T: jax.Array, Sigma: jax.Array) -> jax.Array:
    """The covariance of the left perturbation `exp(xi) T` of a right one: `T exp(eps) =
    exp(Ad(T) eps) T`, so `Ad(T) Sigma Ad(T)^T` (both in `(v, omega)` order)."""
    return _congruence(_se3.adjoint(T), Sigma)


def _from_left(T: jax.Array, Sigma_left: jax.Array) -> jax.Array:
    """Inverse of `_to_left`: `Ad(T^-1) Sigma_left Ad(T^-1)^T`."""
    return _congruence(_se3.adjoint(invert_rigid(T)), Sigma_left)


def _brackets(A: jax.Array) -> jax.Array:
    """Barfoot and Furgale's `<<A>> = -tr(A) 1 + A` of (..., 3, 3) matrices."""
    return A - trace(A)[..., None, None] * eye_like(A)


def _brackets2(A: jax.Array, B: jax.Array) -> jax.Array:
    """Barfoot and Furgale's `<<A, B>> = <<A>> <<B>> + <<B A>>`."""
    return matmul(_brackets(A), _brackets(B)) + _brackets(matmul(B, A))


def _brackets6(S: jax.Array) -> jax.Array:
    """Barfoot and Furgale's 6x6 `<<S>> = [[<<S_pp>>, <<S_rp + S_rp^T>>], [0, <<S_pp>>]]` of a
    covariance in `(rho, phi)` = `(v, omega)` order (`S_rp` its upper-right block)."""
    pp = _brackets(S[..., 3:, 3:])
    rp = _brackets(S[..., :3, 3:] + transpose(S[..., :3, 3:]))
    top = jnp.concatenate([pp, rp], axis=-1)
    bottom = jnp.concatenate([jnp.zeros_like(pp), pp], axis=-1)
    return jnp.concatenate([top, bottom], axis=-2)


def _fourth_order(S1: jax.Array, S2: jax.Array) -> jax.Array:
    """The covariance of `BCH(x_1, x_2) = log(exp(x_1) exp(x_2))` for independent
    `x_i ~ N(0, S_i)`, to fourth order (Barfoot and Furgale 2014, sec. III; their `Sigma_1`
    is `S1` and their `Sigma_2'` is `S2`):

        S1 + S2 + (A1 S2 + S2 A1^T + A2 S1 + S1 A2^T) / 12 + B / 4,
        A_i = <<S_i>>,  B = [[B_rr, B_rp], [B_rp^T, B_pp]],
        B_rr = <<S1_pp, S2_rr>> + <<S1_rp^T, S2_rp>> + <<S1_rp, S2_rp^T>> + <<S1_rr, S2_pp>>,
        B_rp = <<S1_pp, S2_rp^T>> + <<S1_rp^T, S2_pp>>,
        B_pp = <<S1_pp, S2_pp>>.
    """
    rr1, rp1, pp1 = S1[..., :3, :3], S1[..., :3, 3:], S1[..., 3:, 3:]
    rr2, rp2, pp2 = S2[..., :3, :3], S2[..., :3, 3:], S2[..., 3:, 3:]
    B_rr = (
        _brackets2(pp1, rr2)
        + _brackets2(transpose(rp1), rp2)
        + _brackets2(rp1, transpose(rp2))
        + _brackets2(rr1, pp2)
    )
    B_rp = _brackets2(pp1, transpose(rp2)) + _brackets2(transpose(rp1), pp2)
    B_pp = _brackets2(pp1, pp2)
    B = jnp.concatenate(
        [
            jnp.concatenate([B_rr, B_rp], axis=-1),
            jnp.concatenate([transpose(B_rp), B_pp], axis=-1),
        ],
        axis=-2,
    )
    A1, A2 = _brackets6(S1), _brackets6(S2)
    A1_S2, A2_S1 = matmul(A1, S2), matmul(A2, S1)
    cross = A1_S2 + transpose(A1_S2) + A2_S1 + transpose(A2_S1)
    S = S1 + S2 + cross / 12 + B / 4
    return 0.5 * (S + transpose(S))


def _compose(T_a, Sigma_a, T_b, Sigma_b, Sigma_ab, order):
    """`compose` on checked arguments of one rank."""
    A = _se3.adjoint(invert_rigid(T_b))  # e_1 = Ad(T_b^-1) eps_a
    S1 = _congruence(A, Sigma_a)
    if order == 4:
        Sigma = _fourth_order(S1, Sigma_b)
    else:
        Sigma = S1 + Sigma_b
        if Sigma_ab is not None:  # cov(e_1, e_2) = A Sigma_ab and its transpose
            C = matmul(A, Sigma_ab)
            Sigma = Sigma + C + transpose(C)
    T = _compose_frames(T_a, T_b)
    batch = jnp.broadcast_shapes(T.shape[:-2], Sigma.shape[:-2])  # Sigma ignores T_a
    return jnp.broadcast_to(T, batch + (4, 4)), jnp.broadcast_to(Sigma, batch + (6, 6))


def _pair_args(T_a, Sigma_a, T_b, Sigma_b, Sigma_ab, order: int):
    """The checked arguments of `compose` and `relative` (`Sigma_ab` None or an array)."""
    if order not in ORDERS:
        raise ValueError(f"order must be one of {ORDERS}, got {order!r}")
    named = dict(
        T_a=(T_a, _FRAME),
        Sigma_a=(Sigma_a, _COVARIANCE),
        T_b=(T_b, _FRAME),
        Sigma_b=(Sigma_b, _COVARIANCE),
    )
    if Sigma_ab is None:
        return *_checked(**named), None
    if order != 1:
        raise ValueError(
            f"Sigma_ab (correlated errors) is supported with order=1 only, got order={order}"
        )
    return _checked(**named, Sigma_ab=(Sigma_ab, _COVARIANCE))


def compose(
    T_a: ArrayLike,
    Sigma_a: ArrayLike,
    T_b: ArrayLike,
    Sigma_b: ArrayLike,
    *,
    order: int = 1,
    Sigma_ab: ArrayLike | None = None,
) -> tuple[jax.Array, jax.Array]:
    """The uncertain product `T = T_a @ T_b` (`T_x_z = T_x_y @ T_y_z`).

    Right perturbations, `(v, omega)` order: `T_a exp(eps_a) T_b exp(eps_b) = T exp(eps)`,
    `eps_a ~ N(0, Sigma_a)`, `eps_b ~ N(0, Sigma_b)`. To first order
    `Sigma = Ad(T_b^-1) Sigma_a Ad(T_b^-1)^T + Sigma_b`. `order=4` adds the fourth-order terms
    of Barfoot and Furgale (IEEE T-RO 2014, sec. III) for independent errors: more accurate
    for large uncertainties (rotation standard deviations of tenths of a radian).

    Args:
      T_a: (..., 4, 4) rigid frames.
      Sigma_a: (..., 6, 6) covariances of their right perturbations.
      T_b: (..., 4, 4) rigid frames.
      Sigma_b: (..., 6, 6) covariances of their right perturbations. Leading axes of all
        arguments broadcast.
      order: 1 (first order) or 4 (fourth order, independent errors only).
      Sigma_ab: optional (..., 6, 6) cross-covariances `E[eps_a eps_b^T]` of correlated errors
        (first order only); None means independent errors.

    Returns:
      `(T, Sigma)`: (..., 4, 4) frames `T_a @ T_b` and (..., 6, 6) covariances of their right
      perturbations.

    Raises:
      ValueError: bad shapes, batch shapes that do not broadcast, an order other than 1 or 4,
        `Sigma_ab` with `order=4`.
      TypeError: a boolean, complex or non-numeric argument.
    """
    T_a, Sigma_a, T_b, Sigma_b, Sigma_ab = _pair_args(T_a, Sigma_a, T_b, Sigma_b, Sigma_ab, order)
    return _compose(T_a, Sigma_a, T_b, Sigma_b, Sigma_ab, order)


def invert(T: ArrayLike, Sigma: ArrayLike) -> tuple[jax.Array, jax.Array]:
    """The uncertain inverse `T^-1` (`T_b_a` of `T_a_b`).

    Right perturbations, `(v, omega)` order: `(T exp(eps))^-1 = T^-1 exp(-Ad(T) eps)`, so the
    inverse's covariance is `Ad(T) Sigma Ad(T)^T`, exactly (no approximation).

    Args:
      T: (..., 4, 4) rigid frames.
      Sigma: (..., 6, 6) covariances of their right perturbations; leading axes broadcast.

    Returns:
      `(T_inv, Sigma_inv)`: (..., 4, 4) frames `T^-1` and (..., 6, 6) covariances of their
      right perturbations.

    Raises:
      ValueError: bad shapes, batch shapes that do not broadcast.
      TypeError: a boolean, complex or non-numeric argument.
    """
    T, Sigma = _checked(T=(T, _FRAME), Sigma=(Sigma, _COVARIANCE))
    return invert_rigid(T), _congruence(_se3.adjoint(T), Sigma)


def relative(
    T_a: ArrayLike,
    Sigma_a: ArrayLike,
    T_b: ArrayLike,
    Sigma_b: ArrayLike,
    *,
    order: int = 1,
    Sigma_ab: ArrayLike | None = None,
) -> tuple[jax.Array, jax.Array]:
    """The uncertain relative pose `T_a^-1 @ T_b` (`T_a_b` of `T_w_a` and `T_w_b`).

    `compose(invert(T_a, Sigma_a), (T_b, Sigma_b))`: right perturbations, `(v, omega)` order;
    to first order `Sigma = Ad(T_b^-1 T_a) Sigma_a Ad(T_b^-1 T_a)^T + Sigma_b`
    (the inverse is exact, so `order=4` is the fourth order of the composition).

    Args:
      T_a: (..., 4, 4) rigid frames `T_w_a`.
      Sigma_a: (..., 6, 6) covariances of their right perturbations.
      T_b: (..., 4, 4) rigid frames `T_w_b`.
      Sigma_b: (..., 6, 6) covariances of their right perturbations. Leading axes broadcast.
      order: 1 or 4, as in `compose` (4 for independent errors only).
      Sigma_ab: optional (..., 6, 6) cross-covariances `E[eps_a eps_b^T]` (first order only).

    Returns:
      `(T_a_b, Sigma)`: (..., 4, 4) frames and (..., 6, 6) covariances of their right
      perturbations.

    Raises:
      ValueError: bad shapes, batch shapes that do not broadcast, an order other than 1 or 4,
        `Sigma_ab` with `order=4`.
      TypeError: a boolean, complex or non-numeric argument.
    """
    T_a, Sigma_a, T_b, Sigma_b, Sigma_ab = _pair_args(T_a, Sigma_a, T_b, Sigma_b, Sigma_ab, order)
    Ad_a = _se3.adjoint(T_a)
    if Sigma_ab is not None:  # the inverse's error is -Ad(T_a) eps_a
        Sigma_ab = -matmul(Ad_a, Sigma_ab)
    return _compose(invert_rigid(T_a), _congruence(Ad_a, Sigma_a), T_b, Sigma_b, Sigma_ab, order)


def _spd_inverse(S: jax.Array) -> jax.Array:
    """Inverses of (..., n, n) symmetric positive definite matrices (Cholesky; NaN where `S`
    is not positive definite)."""
    L = jnp.linalg.cholesky(S)
    identity = jnp.broadcast_to(eye_like(S), S.shape)
    inverse = jax.scipy.linalg.cho_solve((L, True), identity)
    return 0.5 * (inverse + transpose(inverse))


def _linearise(T: jax.Array, T_i: jax.Array, information: jax.Array):
    """The Gauss-Newton normal equations of `sum_i |r_i|^2_{Omega_i}`, `r_i = log(T_i^-1 T)`,
    in the right perturbation `T exp(d)`: `r_i(d) ~= r_i + Jr^-1(r_i) d`. Returns `(H, g)`,
    `H = sum_i J_i^T Omega_i J_i` and `g = sum_i J_i^T Omega_i r_i` ((..., 6, 6), (..., 6))."""
    r = _se3.log(matmul(invert_rigid(T_i), T[..., None, :, :]))  # (..., N, 6)
    J = _se3.right_jacobian_inverse(r)  # (..., N, 6, 6)
    JtW = matmul(transpose(J), information)
    H = jnp.sum(matmul(JtW, J), axis=-3)
    g = jnp.sum(matvec(JtW, r), axis=-2)
    return 0.5 * (H + transpose(H)), g


def fuse(T: ArrayLike, Sigma: ArrayLike, *, iterations: int = 10) -> tuple[jax.Array, jax.Array]:
    """The information-weighted fusion of N uncertain estimates `(T_i, Sigma_i)` of one pose.

    Right perturbations, `(v, omega)` order: each estimate says `T_true = T_i exp(eps_i)`,
    `eps_i ~ N(0, Sigma_i)`, independently. The fused pose minimises
    `sum_i |log(T_i^-1 T)|^2_{Sigma_i^-1}`, found by `iterations` Gauss-Newton steps on the
    manifold (`T <- T exp(d)`) from the chordal mean of the `T_i` (`se3.mean`); its
    covariance is the inverse Gauss-Newton Hessian `(sum_i J_i^T Sigma_i^-1 J_i)^-1` at the
    result, `J_i = Jr^-1(log(T_i^-1 T))` (Barfoot and Furgale 2014, sec. IV, in the right
    convention). With equal means it is `(sum_i Sigma_i^-1)^-1`. The steps converge fast when
    the estimates agree within their uncertainties; far apart ones need more iterations.

    Args:
      T: (..., N, 4, 4) rigid frames, the N estimates along axis -3.
      Sigma: (..., N, 6, 6) covariances of their right perturbations, positive definite;
        leading axes broadcast against those of `T`.
      iterations: the number of Gauss-Newton steps (fixed, so the loop is traced once).

    Returns:
      `(T, Sigma)`: (..., 4, 4) fused frames and (..., 6, 6) covariances of their right
      perturbations. NaN where a `Sigma_i` is not positive definite. Differentiable in both
      modes: the fused frame's derivative is that of the exact minimiser (implicit
      differentiation at the result, with the cost's exact Hessian), not that of the steps,
      so it holds once the steps have converged, whatever `iterations`.

    Raises:
      ValueError: bad shapes, N differing between `T` and `Sigma`, iterations < 1.
      TypeError: a boolean, complex or non-numeric argument.
    """
    if iterations < 1:
        raise ValueError(f"iterations must be >= 1, got {iterations}")
    T_i, Sigma_i = as_float_arrays(T=T, Sigma=Sigma)
    check_trailing_shape(T_i, "T", _FRAME)
    check_trailing_shape(Sigma_i, "Sigma", _COVARIANCE)
    if T_i.ndim < 3 or Sigma_i.ndim < 3 or T_i.shape[-3] != Sigma_i.shape[-3]:
        raise ValueError(
            "T and Sigma must have shapes (..., N, 4, 4) and (..., N, 6, 6) with one N, got "
            f"{tuple(T_i.shape)} and {tuple(Sigma_i.shape)}"
        )
    T_i, Sigma_i = align_batch((T_i, 3, "T"), (Sigma_i, 3, "Sigma"))
    batch = jnp.broadcast_shapes(T_i.shape[:-3], Sigma_i.shape[:-3])
    T_i = jnp.broadcast_to(T_i, batch + T_i.shape[-3:])
    information = _spd_inverse(Sigma_i)
    T_fused = _gauss_newton(jax.lax.stop_gradient((T_i, information)), iterations)
    T_fused = _optimum(T_fused, T_i, information)
    H, _ = _linearise(T_fused, T_i, information)
    return T_fused, _spd_inverse(H)


def _gauss_newton(estimates: tuple[jax.Array, jax.Array], iterations: int) -> jax.Array:
    """`iterations` Gauss-Newton steps of the fusion's cost from the chordal mean."""
    T_i, information = estimates

    def step(_, T_fused):
        H, g = _linearise(T_fused, T_i, information)
        d = jnp.linalg.solve(H, -g[..., None])[..., 0]
        return _se3.retract(T_fused, d)

    return jax.lax.fori_loop(0, iterations, step, mean_frames(T_i))


@jax.custom_jvp
def _optimum(T_fused: jax.Array, T_i: jax.Array, information: jax.Array) -> jax.Array:
    """`T_fused`, the minimiser of the fusion's cost, differentiated as the exact minimiser of
    the estimates `(T_i, information)` (`_optimum_jvp`), not through the steps that found it."""
    return T_fused


@_optimum.defjvp
def _optimum_jvp(primals, tangents):
    # Implicit differentiation of the optimality condition g = sum_i g_i(r_i) = 0 at T*, with
    # g_i(r) = Jr^-1(r)^T Omega_i r the cost's gradient in T*'s right perturbation and
    # r_i = log(T_i^-1 T*): T* + dT* = T* exp(delta), delta = -H^-1 dg, where
    # dg = sum_i M_i dr_i + Jr^-1(r_i)^T dOmega_i r_i, M_i = dg_i/dr_i, and
    # H = sum_i M_i Jr^-1(r_i), the derivative of g along T* exp(d) (dr_i/dd = Jr^-1(r_i));
    # it differs from the cost's Hessian in d by terms in g, zero at the optimum. The steps'
    # own derivative agrees at convergence but compiles slower, the more so the more
    # iterations (benchmarks/NOTES.md, "Log").
    _, T_i, information = primals
    _, d_T_i, d_information = tangents
    # The rule's own use of T* is differentiated as the minimiser too (second derivatives).
    T_fused = _optimum(*primals)
    r, d_r = jax.jvp(
        lambda T_i: _se3.log(matmul(invert_rigid(T_i), T_fused[..., None, :, :])), (T_i,), (d_T_i,)
    )
    J = _se3.right_jacobian_inverse(r)

    def g_i(r):
        return matvec(transpose(_se3.right_jacobian_inverse(r)), matvec(information, r))

    def column(e):  # M e, the same direction for every estimate
        return jax.jvp(g_i, (r,), (jnp.broadcast_to(e, r.shape),))[1]

    M = jax.vmap(column, out_axes=-1)(jnp.eye(6, dtype=r.dtype))
    H = jnp.sum(matmul(M, J), axis=-3)
    d_g = jnp.sum(matvec(M, d_r) + matvec(transpose(J), matvec(d_information, r)), axis=-2)
    delta = -jnp.linalg.solve(H, d_g[..., None])[..., 0]
    return T_fused, matmul(T_fused, _se3.hat(delta))  # d/dt T* exp(t delta) at t = 0


def mahalanobis(
    T: ArrayLike, Sigma: ArrayLike, T_other: ArrayLike, *, squared: bool = False
) -> jax.Array:
    """The Mahalanobis distance of `T_other` from the uncertain pose `(T, Sigma)`.

    `sqrt(eps^T Sigma^-1 eps)` with `eps = se3.local(T, T_other) = log(T^-1 T_other)`, the
    right perturbation in `(v, omega)` order that takes `T` to `T_other`. Under the model
    `T_other = T exp(eps)`, `eps ~ N(0, Sigma)`, the squared distance is chi-square with 6
    degrees of freedom. The gradient at `T_other = T` is zero (not NaN).

    Args:
      T: (..., 4, 4) rigid frames.
      Sigma: (..., 6, 6) covariances of their right perturbations, positive definite.
      T_other: (..., 4, 4) rigid frames. Leading axes of all three broadcast.
      squared: return `eps^T Sigma^-1 eps` instead of its square root.

    Returns:
      (...) distances (NaN where `Sigma` is not positive definite).

    Raises:
      ValueError: bad shapes, batch shapes that do not broadcast.
      TypeError: a boolean, complex or non-numeric argument.
    """
    T, Sigma, T_other = _checked(
        T=(T, _FRAME), Sigma=(Sigma, _COVARIANCE), T_other=(T_other, _FRAME)
    )
    eps = _se3.log(_compose_frames(invert_rigid(T), T_other))
    batch = jnp.broadcast_shapes(eps.shape[:-1], Sigma.shape[:-2])
    L = jnp.broadcast_to(jnp.linalg.cholesky(Sigma), batch + (6, 6))
    eps = jnp.broadcast_to(eps, batch + (6,))
    z = jax.scipy.linalg.solve_triangular(L, eps[..., None], lower=True)[..., 0]
    d2 = jnp.sum(z * z, axis=-1)
    if squared:
        return d2
    positive = d2 > 0  # double where: sqrt's derivative is infinite at 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, d2, 1.0)), 0.0)


def sample(
    key: jax.Array, T: ArrayLike, Sigma: ArrayLike, shape: int | tuple[int, ...] = ()
) -> jax.Array:
    """Draws of the uncertain pose `(T, Sigma)`: `T @ exp(eps)`, `eps ~ N(0, Sigma)`.

    `eps = L z` with `L` the Cholesky factor of `Sigma` (`L L^T = Sigma`) and `z` standard
    normal from `jax.random.normal(key, ...)`: the same key gives the same draws. Right
    perturbations, `(v, omega)` order.

    Args:
      key: a `jax.random` key.
      T: (..., 4, 4) rigid frames.
      Sigma: (..., 6, 6) covariances of their right perturbations, positive definite
        (positive semi-definite ones give NaN); leading axes broadcast against `T`.
      shape: the shape of independent draws, put before the batch axes.

    Returns:
      (*shape, ..., 4, 4) rigid frames, `...` the broadcast batch shape of `T` and `Sigma`.

    Raises:
      ValueError: bad shapes, batch shapes that do not broadcast.
      TypeError: a boolean, complex or non-numeric argument.
    """
    shape = (shape,) if isinstance(shape, int) else tuple(shape)
    T, Sigma = _checked(T=(T, _FRAME), Sigma=(Sigma, _COVARIANCE))
    batch = jnp.broadcast_shapes(T.shape[:-2], Sigma.shape[:-2])
    z = jax.random.normal(key, shape + batch + (6,), T.dtype)
    lead = (1,) * len(shape)
    L = jnp.linalg.cholesky(Sigma).reshape(lead + Sigma.shape)
    return _se3.retract(T.reshape(lead + T.shape), matvec(L, z))
