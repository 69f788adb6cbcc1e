"""The covariance of a refined camera pose (first order, Gauss-Newton)."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from ._matrix import transpose
from ._pnp import _correspondences, _flatten
from ._pose import LOSSES, _collinear, _linearise, _Options, _problem
from ._validation import as_float_arrays, check_trailing_shape

__all__ = ["covariance"]


def covariance(
    K: ArrayLike,
    T_cam_world: ArrayLike,
    points_world: ArrayLike,
    pixels: ArrayLike,
    *,
    mask: ArrayLike | None = None,
    distortion: ArrayLike | None = None,
    loss: str = "l2",
    loss_scale: ArrayLike = 1.0,
    pixel_sigma: ArrayLike | None = None,
    distortion_model: str = "opencv",
) -> jax.Array:
    """The 6x6 covariance of a pose's right perturbation at a reprojection-error optimum.

    With `J` the Jacobian of the residuals `project(K, T exp(delta) p_i) - u_i` in
    `delta = (v, omega)` (CONVENTIONS.md: right perturbation, translation first) and `W` the
    robust loss's weights `rho'(|r_i|^2)` (the iteratively reweighted form; Ceres uses the same
    for Huber and Cauchy, whose `rho''` is never positive), the covariance is
    `sigma^2 (J^T W J)^-1`: the Gauss-Newton approximation for pixel noise of standard
    deviation `sigma` per coordinate. Evaluate it at `refine`'s result, on its inliers.

    COLMAP (`return_covariance=True`) reports `(J^T W J)^-1` (`pixel_sigma=1`) for the
    perturbation `(omega_q, delta_t)` of its quaternion and translation, `R_new = exp(2
    omega_q) R`, `t_new = t + delta_t`: to first order `omega_q = R omega / 2` and `delta_t = R
    v`, so `Sigma_colmap = A Sigma A^T` with `A = [[0, R / 2], [R, 0]]`.

    Args:
      K: (..., 3, 3) intrinsics, pixels.
      T_cam_world: (..., 4, 4) the pose (the optimum), its batch axes broadcasting to those
        of the correspondences.
      points_world: (..., N, 3) world points, N >= 4.
      pixels: (..., N, 2) their pixels.
      mask: optional (..., N) booleans; false entries (outliers, padding) are left out.
      distortion: optional coefficients of `distortion_model` (OpenCV's (..., 4 | 5 | 8) by
        default).
      loss: "l2", "huber" or "cauchy", as in `refine`.
      loss_scale: (...) the robust loss's scale, pixels.
      pixel_sigma: (...) the pixel noise's standard deviation; None estimates it from the
        residuals, `sigma^2 = sum_i m_i rho(|r_i|^2) / (2 n - 6)` over the n usable points.
      distortion_model: the lens model, a name in `camera.DISTORTION_MODELS`.

    Returns:
      (..., 6, 6) covariances in the (v, omega) order; NaN where fewer than 4 points are usable
      or `J^T W J` is singular (collinear points).

    Raises:
      ValueError: bad shapes, N < 4, an unknown loss.
      TypeError: a non-float array or a non-boolean mask.
    """
    if loss not in LOSSES:
        raise ValueError(f"loss must be one of {LOSSES}, got {loss!r}")
    batch, dtype, arrays = _correspondences(
        "covariance", K, points_world, pixels, mask, distortion, distortion_model
    )
    K_, P, uv, mask_, dist = _flatten(batch, dtype, *arrays)
    (T,) = as_float_arrays(T_cam_world=T_cam_world)
    check_trailing_shape(T, "T_cam_world", (4, 4))
    try:
        T = jnp.broadcast_to(T, batch + (4, 4))
    except ValueError as err:
        raise ValueError(
            f"T_cam_world {tuple(T.shape)} does not broadcast to the correspondences' batch {batch}"
        ) from err
    T = T.reshape((-1, 4, 4)).astype(P.dtype)
    size = T.shape[0]
    c = jnp.broadcast_to(jnp.asarray(loss_scale, P.dtype), batch).reshape(size)
    sigma = None
    if pixel_sigma is not None:
        sigma = jnp.broadcast_to(jnp.asarray(pixel_sigma, P.dtype), batch).reshape(size)
    Sigma = _covariance((loss, distortion_model), K_, T, P, uv, mask_, dist, c, sigma)
    return Sigma.reshape(batch + (6, 6))


@functools.partial(jax.jit, static_argnums=0)
def _covariance(statics, K, T, P, uv, mask, dist, loss_scale, sigma):
    """`covariance` on flattened (B, ...) inputs; `statics` is `(loss, distortion_model)`."""
    loss, distortion_model = statics
    problem = _problem(K, P, uv, mask, dist, loss_scale)
    options = _Options(loss, 1, 0.0, 0.0, 0.0, 0.0, distortion_model)
    R = T[:, :3, :3]
    linear = _linearise(problem, R, T[:, :3, 3], options)
    # H' = D H D^T with D = diag(R, R) (`_linearise`), so H^-1 = D^T H'^-1 D.
    D = jnp.zeros((R.shape[0], 6, 6), R.dtype).at[:, :3, :3].set(R).at[:, 3:, 3:].set(R)
    inverse = jnp.linalg.inv(linear.H)
    Sigma = transpose(D) @ inverse @ D
    n = jnp.sum(problem.weight, axis=-1)
    if sigma is None:
        variance = 2 * linear.cost / jnp.maximum(2 * n - 6, 1)
    else:
        variance = sigma * sigma
    Sigma = Sigma * variance[:, None, None]
    usable = (n >= 4) & ~_collinear(problem) & jnp.all(jnp.isfinite(Sigma), axis=(-2, -1))
    return jnp.where(usable[:, None, None], Sigma, jnp.nan)
