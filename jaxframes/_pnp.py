"""A closed-form initial camera pose from 3D-2D correspondences (normalised DLT).

For points in general position the 3x4 matrix `[R | t]` is the null vector of the direct
linear transform on normalised image coordinates (Hartley & Zisserman, "Multiple View
Geometry", 2nd ed., sec. 7.1, with the data normalisation of sec. 4.4.4). For (nearly) planar
point sets that system is rank deficient, so the plane-to-image homography is estimated
instead and decomposed (Zhang 2000, "A flexible new technique for camera calibration",
sec. 3.1). Rotations are projected onto SO(3) and the translation is then re-estimated by
linear least squares for the fixed rotation.
"""

from __future__ import annotations

import dataclasses
import math
from typing import cast

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from ._camera import _distortion_arg, _model_arg, _normalized_from_pixels, _undistort
from ._frames import _assemble
from ._matrix import cross, det3, dot, transpose
from ._numerics import eps
from ._pose import Status, _ok
from ._so3 import _nearest_rotation
from ._validation import check_mask, check_trailing_shape, common_float_dtype

__all__ = ["PnPResult", "pnp"]


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class PnPResult:
    """The outcome of `pnp` (leading batch axes `...`).

    Attributes:
      T_cam_world: (..., 4, 4) world-to-camera poses (NaN-free, identity where it failed).
      planar: (...) bool, true where the planar (homography) branch was used.
      ok: (...) bool, true where the result is usable: `status == Status.SUCCESS`.
      status: (...) int32 `Status` codes: SUCCESS, TOO_FEW_POINTS, INVALID_INPUT,
        POINTS_BEHIND or DEGENERATE.
    """

    T_cam_world: jax.Array
    planar: jax.Array
    ok: jax.Array
    status: jax.Array


def _smallest_eigenvector(A: jax.Array) -> jax.Array:
    """Unit eigenvector of the smallest eigenvalue of symmetric (n, n) matrices."""
    _, vectors = jnp.linalg.eigh(A)
    return vectors[..., :, 0]


def _translation_for_rotation(R, P, x, y, w):
    """Least-squares `t` of `x (r3.p + tz) = r1.p + tx`, `y (r3.p + tz) = r2.p + ty`."""
    q = jnp.einsum("ij,nj->ni", R, P)
    # Rows [-1, 0, x] t = q1 - x q3 and [0, -1, y] t = q2 - y q3.
    zero, one = jnp.zeros_like(x), jnp.ones_like(x)
    A = jnp.concatenate([jnp.stack([-one, zero, x], -1), jnp.stack([zero, -one, y], -1)], 0)
    b = jnp.concatenate([q[:, 0] - x * q[:, 2], q[:, 1] - y * q[:, 2]], 0)
    ww = jnp.concatenate([w, w], 0)
    normal = jnp.einsum("ki,kj->ij", A * ww[:, None], A)
    return jnp.linalg.solve(normal, jnp.einsum("ki,k->i", A * ww[:, None], b))


def _pnp_one(K, P, uv, mask, distortion, model="opencv"):
    dtype = P.dtype
    finite = jnp.all(jnp.isfinite(P), -1) & jnp.all(jnp.isfinite(uv), -1)
    invalid = jnp.any(mask & ~finite) | ~jnp.all(jnp.isfinite(K))
    w = (mask & finite).astype(dtype)
    P = cast(jax.Array, jnp.where(w[:, None] > 0, P, 0.0))
    uv = cast(jax.Array, jnp.where(w[:, None] > 0, uv, 0.0))
    count = jnp.sum(w)
    # Normalised image coordinates.
    xy = _normalized_from_pixels(K, uv)
    if distortion is not None:
        xy = _undistort(xy, distortion[None, :], 20, model)
    x, y = xy[:, 0], xy[:, 1]
    # World points centred and scaled (Hartley's normalisation), principal axes by PCA.
    centroid = jnp.sum(w[:, None] * P, 0) / jnp.maximum(count, 1)
    D = (P - centroid[None, :]) * w[:, None]
    covariance = D.T @ D / jnp.maximum(count, 1)
    values, axes = jnp.linalg.eigh(covariance)  # ascending
    scale = jnp.sqrt(jnp.maximum(values[2], jnp.finfo(dtype).tiny))
    collinear = values[1] <= eps(dtype) ** 0.5 * values[2]
    planar = values[0] <= 1e-4 * values[2]
    Pn = D / scale

    # General position: the 2N x 12 DLT system for P' = k [s R | R c + t].
    ones = w
    Xh = jnp.concatenate([Pn, ones[:, None]], -1) * w[:, None]
    zeros = jnp.zeros_like(Xh)
    rows = jnp.concatenate(
        [
            jnp.concatenate([-Xh, zeros, x[:, None] * Xh], -1),
            jnp.concatenate([zeros, -Xh, y[:, None] * Xh], -1),
        ],
        0,
    )
    p = _smallest_eigenvector(rows.T @ rows).reshape(3, 4)
    A = p[:, :3]  # p[:, 3] (R c + t, scaled) is re-estimated below for the final R
    sigma = jnp.cbrt(det3(A))  # k s, with the sign that makes det R = +1
    sigma = jnp.where(sigma == 0, 1.0, sigma)
    R_general = _nearest_rotation(A / sigma)

    # Planar: the homography from plane coordinates (a, b, 1) to (x, y, 1).
    plane = Pn @ axes  # columns: coordinates along the principal axes, the last ~ 0
    q = jnp.concatenate([plane[:, 1:], ones[:, None]], -1) * w[:, None]  # axes 1, 2 span it
    zq = jnp.zeros_like(q)
    rows_h = jnp.concatenate(
        [
            jnp.concatenate([-q, zq, x[:, None] * q], -1),
            jnp.concatenate([zq, -q, y[:, None] * q], -1),
        ],
        0,
    )
    h = _smallest_eigenvector(rows_h.T @ rows_h).reshape(3, 3)
    h1, h2, h3 = h[:, 0], h[:, 1], h[:, 2]
    m = (jnp.sqrt(dot(h1, h1)) + jnp.sqrt(dot(h2, h2))) / 2 * jnp.where(h3[2] < 0, -1.0, 1.0)
    m = jnp.where(m == 0, 1.0, m)
    r1, r2 = h1 / m, h2 / m  # R e1 and R e2 for the in-plane axes e1, e2
    e1, e2 = axes[:, 1], axes[:, 2]
    V = jnp.stack([e1, e2, cross(e1, e2)], -1)
    B = jnp.stack([r1, r2, cross(r1, r2)], -1)  # R V
    R_planar = _nearest_rotation(B @ transpose(V))

    R = jnp.where(planar, R_planar, R_general)
    t = _translation_for_rotation(R, P, x, y, w)
    depth = (jnp.einsum("ij,nj->ni", R, P) + t[None, :])[:, 2]
    behind = jnp.any((w > 0) & (depth <= 0))
    needed = jnp.where(planar, 4, 6)
    status = jnp.select(
        [invalid, count < needed, collinear, behind],
        [
            jnp.int32(s)
            for s in (
                Status.INVALID_INPUT,
                Status.TOO_FEW_POINTS,
                Status.DEGENERATE,
                Status.POINTS_BEHIND,
            )
        ],
        jnp.int32(Status.SUCCESS),
    )
    ok = _ok(status)
    T = _assemble(R, t)
    T = jnp.where(ok & jnp.all(jnp.isfinite(T)), T, jnp.eye(4, dtype=dtype))
    return PnPResult(T, planar, ok, status)


def _correspondences(solver: str, K, points_world, pixels, mask, distortion, model="opencv"):
    """The 3D-2D inputs of `solver` (`pnp`, `ransac`, `covariance`), checked without device
    work: `(batch, dtype, (K, P, uv, mask, distortion))`, the arrays as given (host or device;
    mask and distortion None where not given), their broadcast batch shape and common float
    dtype, for `_flatten`."""
    named = dict(K=K, points_world=points_world, pixels=pixels)
    if distortion is not None:
        named["distortion"] = distortion
    dtype, values = common_float_dtype(**named)
    arrays = dict(zip(named, values, strict=True))
    K, P, uv = arrays["K"], arrays["points_world"], arrays["pixels"]
    dist = arrays.get("distortion")
    check_trailing_shape(K, "K", (3, 3))
    check_trailing_shape(P, "points_world", (3,))
    check_trailing_shape(uv, "pixels", (2,))
    if dist is not None:
        _distortion_arg(dist, model)
    else:
        _model_arg(model)
    if P.ndim < 2 or uv.ndim < 2 or P.shape[-2] != uv.shape[-2]:
        raise ValueError(
            "points_world (..., N, 3) and pixels (..., N, 2) must have the same N, got "
            f"{tuple(P.shape)} and {tuple(uv.shape)}"
        )
    n = P.shape[-2]
    if n < 4:
        raise ValueError(
            f"{solver} needs at least 4 points per problem, got N = {n} {tuple(P.shape)}"
        )
    mask = None if mask is None else check_mask(mask, n)
    parts = [K.shape[:-2], P.shape[:-2], uv.shape[:-2]]
    parts += [] if mask is None else [mask.shape[:-1]]
    parts += [] if dist is None else [dist.shape[:-1]]
    batch = tuple(jnp.broadcast_shapes(*parts))
    return batch, dtype, (K, P, uv, mask, dist)


def _flatten(batch: tuple[int, ...], dtype, K, P, uv, mask, dist):
    """`_correspondences`' arrays as (B, ...) arrays of `dtype` (B the batch's size; the mask
    all true where None); traceable."""
    size = math.prod(batch)

    def flat(a, core):
        tail = a.shape[a.ndim - core :]
        return jnp.broadcast_to(a, batch + tail).reshape((size,) + tail)

    mask = jnp.ones(P.shape[:-1], bool) if mask is None else jnp.asarray(mask)
    K, P, uv = (flat(jnp.asarray(a, dtype), 2) for a in (K, P, uv))
    dist = None if dist is None else flat(jnp.asarray(dist, dtype), 1)
    return K, P, uv, flat(mask, 1), dist


def pnp(
    K: ArrayLike,
    points_world: ArrayLike,
    pixels: ArrayLike,
    *,
    mask: ArrayLike | None = None,
    distortion: ArrayLike | None = None,
    distortion_model: str = "opencv",
) -> PnPResult:
    """A closed-form camera pose from 3D points and their pixels: a start for `refine`.

    Uses the normalised DLT for points in general position (at least 6) and a homography
    decomposition for (nearly) planar points (at least 4; planar when the smallest principal
    spread is below 1% of the largest). The result minimises an algebraic error, not the
    reprojection error: pass it to `refine`. Not differentiable (use `refine`'s implicit
    gradients).

    Args:
      K: (..., 3, 3) intrinsics, pixels.
      points_world: (..., N, 3) world points, N >= 4.
      pixels: (..., N, 2) observed pixels.
      mask: optional (..., N) booleans; false entries are ignored.
      distortion: optional coefficients of `distortion_model` (OpenCV's (..., 4 | 5 | 8) by
        default), removed before solving.
      distortion_model: the lens model, a name in `camera.DISTORTION_MODELS`.

    Returns:
      A `PnPResult`; too few points (TOO_FEW_POINTS), collinear points (DEGENERATE),
      inconsistent data (POINTS_BEHIND: no pose puts the points in front) and non-finite input
      (INVALID_INPUT) are reported in `status` (`pose.Status`, the codes of `refine`), with
      `ok` false and an identity pose.

    Raises:
      ValueError: bad shapes (the mask's included), N < 4, batch axes that do not broadcast.
      TypeError: a boolean, complex or non-numeric array argument, or a mask that is not
        boolean.
    """
    batch, dtype, arrays = _correspondences(
        "pnp", K, points_world, pixels, mask, distortion, distortion_model
    )
    K, P, uv, mask, dist = _flatten(batch, dtype, *arrays)
    if dist is None:
        solve = jax.vmap(lambda K_, P_, uv_, mask_: _pnp_one(K_, P_, uv_, mask_, None))
        args = (K, P, uv, mask)
    else:

        def solve_one(K_, P_, uv_, mask_, dist_):
            return _pnp_one(K_, P_, uv_, mask_, dist_, distortion_model)

        solve = jax.vmap(solve_one)
        args = (K, P, uv, mask, dist)
    result = solve(*jax.lax.stop_gradient(args))
    return jax.tree_util.tree_map(lambda a: a.reshape(batch + a.shape[1:]), result)
