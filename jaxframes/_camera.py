"""Pinhole cameras with OpenCV's conventions and lens-distortion model.

Camera frame: x right, y down, z forward (the optical axis). Extrinsics are `T_cam_world`
(world -> camera), as OpenCV's `rvec, tvec` describe. Intrinsics
`K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]]` in pixels; pixel `(0, 0)` is the centre of the
top-left pixel. Distortion coefficients are OpenCV's `(k1, k2, p1, p2[, k3[, k4, k5, k6]])`
(4, 5 or 8 of them) with OpenCV's model (the `cv::projectPoints` documentation):

    r2 = x^2 + y^2
    radial = (1 + k1 r2 + k2 r2^2 + k3 r2^3) / (1 + k4 r2 + k5 r2^2 + k6 r2^3)
    x_d = x radial + 2 p1 x y + p2 (r2 + 2 x^2)
    y_d = y radial + p1 (r2 + 2 y^2) + 2 p2 x y

OpenGL / Blender / NeRF cameras (x right, y up, z backward) are reached only through the
explicit converters `opencv_to_opengl` / `opengl_to_opencv`.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from ._frames import _assemble, apply
from ._matrix import cross, dot
from ._numerics import eps, horner
from ._validation import HostOrDeviceArray, align_batch, as_float_arrays, check_trailing_shape

__all__ = [
    "DISTORTION_MODELS",
    "equirectangular_project",
    "equirectangular_unproject",
    "intrinsics",
    "project",
    "unproject",
    "distort",
    "undistort",
    "in_front",
    "look_at",
    "opencv_to_opengl",
    "opengl_to_opencv",
    "reprojection_residuals",
]


def intrinsics(
    fx: ArrayLike, fy: ArrayLike, cx: ArrayLike, cy: ArrayLike, skew: ArrayLike = 0.0
) -> jax.Array:
    """The intrinsic matrix `K = [[fx, skew, cx], [0, fy, cy], [0, 0, 1]]`, in pixels.

    Args:
      fx, fy: (...) focal lengths in pixels.
      cx, cy: (...) principal point in pixels (pixel (0, 0) is the top-left pixel's centre).
      skew: (...) axis skew, 0 for all common cameras.

    Returns:
      (..., 3, 3) intrinsic matrices; the leading axes of the arguments broadcast.
    """
    fx, fy, cx, cy, skew = as_float_arrays(fx=fx, fy=fy, cx=cx, cy=cy, skew=skew)
    args = align_batch(
        (fx, 0, "fx"), (fy, 0, "fy"), (cx, 0, "cx"), (cy, 0, "cy"), (skew, 0, "skew")
    )
    shape = jnp.broadcast_shapes(*(a.shape for a in args))
    fx, fy, cx, cy, skew = (jnp.broadcast_to(a, shape) for a in args)
    zero, one = jnp.zeros_like(fx), jnp.ones_like(fx)
    rows = [[fx, skew, cx], [zero, fy, cy], [zero, zero, one]]
    return jnp.stack([jnp.stack(r, axis=-1) for r in rows], axis=-2)


def _intrinsics_arg(K: jax.Array) -> None:
    check_trailing_shape(K, "K", (3, 3))


#: The lens models of `distortion_model=` and their numbers of coefficients (COLMAP's names in
#: brackets; CONVENTIONS.md, "Cameras"):
#: "opencv": OpenCV's `(k1, k2, p1, p2[, k3[, k4, k5, k6]])` (SIMPLE_RADIAL, RADIAL, OPENCV,
#:   FULL_OPENCV); "fisheye": Kannala-Brandt `(k1, k2, k3, k4)`, OpenCV's `cv2.fisheye`
#:   (OPENCV_FISHEYE; SIMPLE_RADIAL_FISHEYE and RADIAL_FISHEYE with the others zero); "fov":
#:   Devernay and Faugeras' field-of-view model `(omega,)` (FOV); "division": Fitzgibbon's
#:   division model `(k,)` (SIMPLE_DIVISION, DIVISION); "eucm": the enhanced unified camera
#:   model `(alpha, beta)` (EUCM); "thin_prism_fisheye": COLMAP's THIN_PRISM_FISHEYE `(k1, k2,
#:   p1, p2, k3, k4, sx1, sy1)`; "rad_tan_thin_prism_fisheye": COLMAP's RAD_TAN_THIN_PRISM_FISHEYE
#:   `(k0, ..., k5, p0, p1, s0, ..., s3)`. SIMPLE_FISHEYE and FISHEYE are "fisheye" with zeros.
DISTORTION_MODELS = {
    "opencv": (4, 5, 8),
    "fisheye": (4,),
    "fov": (1,),
    "division": (1,),
    "eucm": (2,),
    "thin_prism_fisheye": (8,),
    "rad_tan_thin_prism_fisheye": (12,),
}

_MODEL_COEFFICIENTS = {
    "opencv": "OpenCV's k1, k2, p1, p2[, k3[, k4, k5, k6]]",
    "fisheye": "Kannala-Brandt k1, k2, k3, k4",
    "fov": "the field of view omega",
    "division": "the division coefficient k",
    "eucm": "alpha, beta",
    "thin_prism_fisheye": "k1, k2, p1, p2, k3, k4, sx1, sy1",
    "rad_tan_thin_prism_fisheye": "k0, k1, k2, k3, k4, k5, p0, p1, s0, s1, s2, s3",
}


def _model_arg(model: str) -> None:
    if model not in DISTORTION_MODELS:
        raise ValueError(
            f"distortion_model must be one of {tuple(DISTORTION_MODELS)}, got {model!r}"
        )


def _distortion_arg(distortion: HostOrDeviceArray, model: str = "opencv") -> None:
    _model_arg(model)
    sizes = DISTORTION_MODELS[model]
    if distortion.ndim < 1 or distortion.shape[-1] not in sizes:
        shapes = " or ".join(f"(..., {n})" for n in sizes)
        raise ValueError(
            f"distortion of the {model!r} model must have shape {shapes} "
            f"({_MODEL_COEFFICIENTS[model]}), got {tuple(distortion.shape)}"
        )


def _padded_coefficients(distortion: jax.Array) -> list[jax.Array]:
    """The eight coefficients k1, k2, p1, p2, k3, k4, k5, k6 as (..., 1) arrays (zeros padded)."""
    n = distortion.shape[-1]
    coefficients = [distortion[..., i : i + 1] for i in range(n)]
    zero = jnp.zeros_like(distortion[..., :1])
    return coefficients + [zero] * (8 - n)


def distort(xy: ArrayLike, distortion: ArrayLike, *, distortion_model: str = "opencv") -> jax.Array:
    """Applies a lens model's distortion to normalised image coordinates.

    Args:
      xy: (..., 2) normalised coordinates `(X / Z, Y / Z)` in the camera frame.
      distortion: the model's coefficients (`DISTORTION_MODELS`): OpenCV's (..., 4), (..., 5)
        or (..., 8) `(k1, k2, p1, p2[, k3[, k4, k5, k6]])` by default; leading axes broadcast
        against `xy`.
      distortion_model: the lens model, a name in `DISTORTION_MODELS` ("opencv", "fisheye"
        for Kannala-Brandt, ...).

    Returns:
      (..., 2) distorted normalised coordinates.
    """
    xy, distortion = as_float_arrays(xy=xy, distortion=distortion)
    check_trailing_shape(xy, "xy", (2,))
    _distortion_arg(distortion, distortion_model)
    xy, distortion = align_batch((xy, 1, "xy"), (distortion, 1, "distortion"))
    return _distort(xy, distortion, distortion_model)


def _distort(xy: jax.Array, distortion: jax.Array, model: str = "opencv") -> jax.Array:
    return _distort_with_jacobian(xy, distortion, model)[0]


def _atan_ratio(w: jax.Array) -> jax.Array:
    """`atan(sqrt(w)) / sqrt(w)` for `w >= 0`, its series `1 - w/3 + w^2/5 - w^3/7` below
    `sqrt(eps)` (double where: exact values and gradients at 0)."""
    small = w < eps(w.dtype) ** 0.5
    r = jnp.sqrt(jnp.where(small, 1.0, w))
    return jnp.where(small, horner(w, (1.0, -1 / 3, 1 / 5, -1 / 7)), jnp.arctan(r) / r)


def _tan_half_ratio(omega: jax.Array) -> jax.Array:
    """`2 tan(omega / 2) / omega`, its series `1 + w/12 + w^2/120 + 17 w^3/20160` (w =
    omega^2) below `sqrt(eps)`."""
    w = omega * omega
    small = w < eps(w.dtype) ** 0.5
    safe = jnp.where(small, 1.0, omega)
    series = horner(w, (1.0, 1 / 12, 1 / 120, 17 / 20160))
    return jnp.where(small, series, 2 * jnp.tan(0.5 * safe) / safe)


def _radial_factor(model: str, u: jax.Array, c: list[jax.Array]) -> jax.Array:
    """`f(u)` with `xy_d = f(|xy|^2) xy` for the radially symmetric models, `u = |xy|^2`:
    fisheye `theta_d / r` with `theta = atan(r)`, `theta_d = theta (1 + k1 theta^2 + ... + k4
    theta^8)` (Kannala and Brandt 2006; OpenCV's `cv::fisheye`); fov `atan(2 r tan(omega / 2))
    / (omega r)` (Devernay and Faugeras 2001; COLMAP's FOV); division `2 / (1 + sqrt(1 - 4 k
    r^2))`, the distorted radius of Fitzgibbon's `r = r_d / (1 + k r_d^2)` (Fitzgibbon 2001;
    COLMAP's DIVISION); eucm `1 / (alpha sqrt(beta r^2 + 1) + 1 - alpha)`, the projection
    `X / (alpha d + (1 - alpha) Z)`, `d = sqrt(beta (X^2 + Y^2) + Z^2)`, in normalised
    coordinates (Khomutenko et al. 2016; COLMAP's EUCM)."""
    if model == "division":
        (k,) = c
        return 2 / (1 + jnp.sqrt(1 - 4 * k * u))
    if model == "eucm":
        alpha, beta = c
        return 1 / (alpha * jnp.sqrt(beta * u + 1) + 1 - alpha)
    if model == "fisheye":
        a = _atan_ratio(u)  # theta / r
        theta_sq = a * a * u
        k1, k2, k3, k4 = c
        return a * (1 + theta_sq * (k1 + theta_sq * (k2 + theta_sq * (k3 + theta_sq * k4))))
    (omega,) = c
    ratio = _tan_half_ratio(omega)  # 2 tan(omega / 2) / omega
    return _atan_ratio(u * (omega * ratio) ** 2) * ratio


def _thin_prism_fisheye(xy: jax.Array, c: list[jax.Array]) -> jax.Array:
    """COLMAP's THIN_PRISM_FISHEYE (Weng et al. 1992's thin prism on the equidistant fisheye):
    `(u, v) = theta xy / r`, `theta = atan(r)`, then OpenCV's radial and tangential terms in
    `theta^2 = u^2 + v^2` (radial `k1 theta^2 + ... + k4 theta^8`) and the thin prism `(sx1,
    sy1) theta^2`."""
    k1, k2, p1, p2, k3, k4, sx1, sy1 = c
    x, y = xy[..., 0:1], xy[..., 1:2]
    a = _atan_ratio(x * x + y * y)  # theta / r
    u, v = a * x, a * y
    t2 = u * u + v * v
    radial = t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))
    du = u * radial + 2 * p1 * u * v + p2 * (t2 + 2 * u * u) + sx1 * t2
    dv = v * radial + 2 * p2 * u * v + p1 * (t2 + 2 * v * v) + sy1 * t2
    return jnp.concatenate([u + du, v + dv], axis=-1)


def _rad_tan_thin_prism_fisheye(xy: jax.Array, c: list[jax.Array]) -> jax.Array:
    """COLMAP's RAD_TAN_THIN_PRISM_FISHEYE (Meta's Project Aria model): the Kannala-Brandt
    radius `theta_d = theta (1 + k0 theta^2 + ... + k5 theta^12)`, `(u, v) = theta_d xy / r`,
    then with `s = u^2 + v^2` the tangential terms `(p0 (s + 2 u^2) + 2 p1 u v, 2 p0 u v + p1
    (s + 2 v^2))` and the thin prism `(s0 s + s1 s^2, s2 s + s3 s^2)`."""
    x, y = xy[..., 0:1], xy[..., 1:2]
    a = _atan_ratio(x * x + y * y)  # theta / r
    t2 = a * a * (x * x + y * y)  # theta^2
    series = c[5]
    for k in reversed(c[:5]):
        series = k + t2 * series
    radial = 1 + t2 * series  # theta_d / theta
    u, v = a * radial * x, a * radial * y
    p0, p1, s0, s1, s2, s3 = c[6:]
    s = u * u + v * v
    du = p0 * (s + 2 * u * u) + 2 * p1 * u * v + s * (s0 + s * s1)
    dv = 2 * p0 * u * v + p1 * (s + 2 * v * v) + s * (s2 + s * s3)
    return jnp.concatenate([u + du, v + dv], axis=-1)


# The lens models that are not radially symmetric, and their distortion functions.
_GENERAL_MODELS = {
    "thin_prism_fisheye": _thin_prism_fisheye,
    "rad_tan_thin_prism_fisheye": _rad_tan_thin_prism_fisheye,
}


def _distort_with_jacobian(xy: jax.Array, distortion: jax.Array, model: str = "opencv"):
    """Distorted coordinates and the entries `(j_xx, j_xy, j_yx, j_yy)` of their 2x2 Jacobian,
    `j_ab = d a_d / d b`.

    For the radially symmetric models `xy_d = f(u) xy`, `u = |xy|^2`, the Jacobian `f I + 2
    f'(u) xy xy^T` is symmetric; `f'` comes by forward-mode autodiff of `_radial_factor`. The
    thin prisms' are not symmetric; their two columns come by forward-mode autodiff.

    The Jacobian of OpenCV's model is symmetric (`d x_d / d y == d y_d / d x`):
    `j_xx = rad + 2 x^2 rad' + 2 p1 y + 6 p2 x`, `j_xy = 2 x y rad' + 2 p1 x + 2 p2 y`,
    `j_yy = rad + 2 y^2 rad' + 6 p1 y + 2 p2 x`, with `rad'` the derivative of the radial
    factor with respect to `r2`. Entries have a trailing unit axis.
    """
    x, y = xy[..., 0:1], xy[..., 1:2]
    if model in _GENERAL_MODELS:
        c = [distortion[..., i : i + 1] for i in range(distortion.shape[-1])]

        def distorted_of(xy):
            return _GENERAL_MODELS[model](xy, c)

        unit = jnp.zeros_like(xy)
        distorted, d_x = jax.jvp(distorted_of, (xy,), (unit.at[..., 0].set(1),))
        _, d_y = jax.jvp(distorted_of, (xy,), (unit.at[..., 1].set(1),))
        return distorted, (d_x[..., 0:1], d_y[..., 0:1], d_x[..., 1:2], d_y[..., 1:2])
    if model != "opencv":
        coefficients = [distortion[..., i : i + 1] for i in range(distortion.shape[-1])]
        u = x * x + y * y
        f, df = jax.jvp(lambda u: _radial_factor(model, u, coefficients), (u,), (jnp.ones_like(u),))
        g = 2 * df
        jacobian = (f + g * x * x, g * x * y, g * x * y, f + g * y * y)
        return jnp.concatenate([f * x, f * y], axis=-1), jacobian
    k1, k2, p1, p2, k3, k4, k5, k6 = _padded_coefficients(distortion)
    r2 = x * x + y * y
    numerator = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    denominator = 1 + r2 * (k4 + r2 * (k5 + r2 * k6))
    radial = numerator / denominator
    d_numerator = k1 + r2 * (2 * k2 + 3 * r2 * k3)
    d_denominator = k4 + r2 * (2 * k5 + 3 * r2 * k6)
    d_radial = (d_numerator - radial * d_denominator) / denominator
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    j_xx = radial + 2 * x * x * d_radial + 2 * p1 * y + 6 * p2 * x
    j_xy = 2 * x * y * d_radial + 2 * p1 * x + 2 * p2 * y
    j_yy = radial + 2 * y * y * d_radial + 6 * p1 * y + 2 * p2 * x
    return jnp.concatenate([xd, yd], axis=-1), (j_xx, j_xy, j_xy, j_yy)


def undistort(
    xy_distorted: ArrayLike,
    distortion: ArrayLike,
    *,
    iterations: int = 20,
    distortion_model: str = "opencv",
) -> jax.Array:
    """Inverts `distort` by a fixed number of Newton steps (differentiable, jit-friendly).

    Starts from the distorted coordinates and takes `iterations` Newton steps on
    `distort(xy) = xy_distorted` with the exact (analytic) 2x2 Jacobian, so it
    converges quadratically where OpenCV's fixed-point iteration converges linearly; 20 steps
    reach machine precision for any lens OpenCV can calibrate within its field of view. Outside
    the region where the model is invertible the result is meaningless, as in OpenCV.
    Gradients are those of the exact inverse, by implicit differentiation of
    `distort(xy) = xy_distorted` (not through the unrolled steps).

    Args:
      xy_distorted: (..., 2) distorted normalised coordinates (`K^-1` applied to pixels).
      distortion: the model's coefficients (see `distort`); leading axes broadcast.
      iterations: number of Newton steps.
      distortion_model: the lens model, a name in `DISTORTION_MODELS`.

    Returns:
      (..., 2) undistorted normalised coordinates.
    """
    xy_distorted, distortion = as_float_arrays(xy_distorted=xy_distorted, distortion=distortion)
    check_trailing_shape(xy_distorted, "xy_distorted", (2,))
    _distortion_arg(distortion, distortion_model)
    xy_distorted, distortion = align_batch(
        (xy_distorted, 1, "xy_distorted"), (distortion, 1, "distortion")
    )
    return _undistort(xy_distorted, distortion, iterations, distortion_model)


def _undistort(
    target: jax.Array, distortion: jax.Array, iterations: int, model: str = "opencv"
) -> jax.Array:
    shape = jnp.broadcast_shapes(target.shape, distortion.shape[:-1] + (2,))
    target = jnp.broadcast_to(target, shape)
    coefficients = jnp.broadcast_to(distortion, shape[:-1] + distortion.shape[-1:])
    return _newton_undistort(target, coefficients, iterations, model)


def _solve_2x2(jacobian, r: jax.Array) -> jax.Array:
    """`J^-1 r` for the Jacobian entries `(j_xx, j_xy, j_yx, j_yy)` of `_distort`."""
    j_xx, j_xy, j_yx, j_yy = jacobian
    r_x, r_y = r[..., 0:1], r[..., 1:2]
    det = j_xx * j_yy - j_xy * j_yx
    return jnp.concatenate([j_yy * r_x - j_xy * r_y, j_xx * r_y - j_yx * r_x], axis=-1) / det


@functools.partial(jax.custom_jvp, nondiff_argnums=(2, 3))
def _newton_undistort(
    target: jax.Array, coefficients: jax.Array, iterations: int, model: str
) -> jax.Array:
    """Newton's method on `distort(xy) = target` (arguments of one batch shape)."""
    xy = target
    for _ in range(iterations):
        distorted, jacobian = _distort_with_jacobian(xy, coefficients, model)
        xy = xy - _solve_2x2(jacobian, distorted - target)
    return xy


@_newton_undistort.defjvp
def _newton_undistort_jvp(iterations, model, primals, tangents):
    # Implicit differentiation of distort(xy, c) = target at the solution:
    # J d xy + (d distort / d c) dc = d target. Differentiating through the unrolled Newton
    # steps gives the same values at convergence but compiles far slower (benchmarks/NOTES.md,
    # "camera").
    target, coefficients = primals
    d_target, d_coefficients = tangents
    xy = _newton_undistort(target, coefficients, iterations, model)
    _, jacobian = _distort_with_jacobian(xy, coefficients, model)
    _, d_distorted = jax.jvp(lambda c: _distort(xy, c, model), (coefficients,), (d_coefficients,))
    return xy, _solve_2x2(jacobian, d_target - d_distorted)


def _equirectangular_size(size: ArrayLike, like: jax.Array, name: str) -> jax.Array:
    (size,) = as_float_arrays(size=size)
    check_trailing_shape(size, "size", (2,))
    return align_batch((size, 1, "size"), (like, 1, name))[0].astype(like.dtype)


def equirectangular_project(size: ArrayLike, points_cam: ArrayLike) -> jax.Array:
    """Pixels of directions on an equirectangular (360 degree) image, COLMAP's EQUIRECTANGULAR:
    `u = (lon / (2 pi) + 1/2) w - 1/2`, `v = (lat / pi + 1/2) h - 1/2`, `lon = atan2(X, Z)`,
    `lat = atan2(Y, sqrt(X^2 + Z^2))` (x right, y down, z forward; pixel (0, 0) the centre of
    the top-left pixel, COLMAP's pixels minus 0.5).

    Args:
      size: (..., 2) the panorama's `(w, h)` in pixels (COLMAP's two parameters).
      points_cam: (..., 3) points or directions in the camera frame, any distance (behind the
        camera too); leading axes broadcast against `size`.

    Returns:
      (..., 2) pixels; the origin has none (NaN-free but meaningless: (w, h) / 2 - 1/2).
    """
    (points_cam,) = as_float_arrays(points_cam=points_cam)
    check_trailing_shape(points_cam, "points_cam", (3,))
    size = _equirectangular_size(size, points_cam, "points_cam")
    x, y, z = points_cam[..., 0], points_cam[..., 1], points_cam[..., 2]
    lon = jnp.arctan2(x, z)
    lat = jnp.arctan2(y, jnp.sqrt(x * x + z * z))
    u = (lon / (2 * jnp.pi) + 0.5) * size[..., 0] - 0.5
    v = (lat / jnp.pi + 0.5) * size[..., 1] - 0.5
    return jnp.stack([u, v], axis=-1)


def equirectangular_unproject(size: ArrayLike, pixels: ArrayLike) -> jax.Array:
    """Unit camera-frame rays of equirectangular pixels, the inverse of
    `equirectangular_project`: `(cos(lat) sin(lon), sin(lat), cos(lat) cos(lon))`.

    Args:
      size: (..., 2) the panorama's `(w, h)` in pixels.
      pixels: (..., 2) pixels; leading axes broadcast against `size`.

    Returns:
      (..., 3) unit rays.
    """
    (pixels,) = as_float_arrays(pixels=pixels)
    check_trailing_shape(pixels, "pixels", (2,))
    size = _equirectangular_size(size, pixels, "pixels")
    lon = ((pixels[..., 0] + 0.5) / size[..., 0] - 0.5) * (2 * jnp.pi)
    lat = ((pixels[..., 1] + 0.5) / size[..., 1] - 0.5) * jnp.pi
    c = jnp.cos(lat)
    return jnp.stack([c * jnp.sin(lon), jnp.sin(lat), c * jnp.cos(lon)], axis=-1)


def in_front(points_cam: ArrayLike) -> jax.Array:
    """Whether points are in front of the camera: `Z > eps`-scaled threshold.

    A point counts as in front when `Z > sqrt(eps) * |p|` (in the dtype of the points): points
    on or behind the image plane through the centre of projection have no pixel.

    Args:
      points_cam: (..., 3) points in the camera frame (OpenCV: z forward).

    Returns:
      (...) booleans.
    """
    (points_cam,) = as_float_arrays(points_cam=points_cam)
    check_trailing_shape(points_cam, "points_cam", (3,))
    return _in_front(points_cam)


def _in_front(p: jax.Array) -> jax.Array:
    return p[..., 2] > eps(p.dtype) ** 0.5 * jnp.sqrt(dot(p, p))


def _normalized_from_pixels(K: jax.Array, pixels: jax.Array) -> jax.Array:
    """(..., 2) normalised (still distorted) coordinates `K^-1 (u, v, 1)` of pixels; the
    inverse of `_pixels_from_normalized`."""
    y = (pixels[..., 1] - K[..., 1, 2]) / K[..., 1, 1]
    x = (pixels[..., 0] - K[..., 0, 2] - K[..., 0, 1] * y) / K[..., 0, 0]
    return jnp.stack([x, y], axis=-1)


def _pixels_from_normalized(K: jax.Array, xy: jax.Array) -> jax.Array:
    x, y = xy[..., 0], xy[..., 1]
    u = K[..., 0, 0] * x + K[..., 0, 1] * y + K[..., 0, 2]
    v = K[..., 1, 1] * y + K[..., 1, 2]
    return jnp.stack([u, v], axis=-1)


def project(
    K: ArrayLike,
    points_cam: ArrayLike,
    *,
    distortion: ArrayLike | None = None,
    distortion_model: str = "opencv",
) -> jax.Array:
    """Projects camera-frame points to pixels, as `cv2.projectPoints` with zero extrinsics.

    `(u, v) = K distort(X / Z, Y / Z)`. Points not in front of the camera (see `in_front`)
    have no image: their pixels are NaN, so they can never be mistaken for a projection. The
    gradient there is zero, not NaN (double where), so masked losses stay finite.

    Args:
      K: (..., 3, 3) intrinsic matrices, pixels.
      points_cam: (..., 3) points in the camera frame (OpenCV: x right, y down, z forward).
      distortion: optional coefficients of `distortion_model` (see `distort`): OpenCV's
        (..., 4), (..., 5) or (..., 8) by default. Leading axes of all arguments broadcast.
      distortion_model: the lens model, a name in `DISTORTION_MODELS` ("opencv", "fisheye"
        for Kannala-Brandt, ...).

    Returns:
      (..., 2) pixel coordinates `(u, v)`.
    """
    K, points_cam, distortion = _with_optional_distortion(
        distortion, distortion_model, K=K, points_cam=points_cam
    )
    _intrinsics_arg(K)
    check_trailing_shape(points_cam, "points_cam", (3,))
    pairs = [(K, 2, "K"), (points_cam, 1, "points_cam")]
    if distortion is not None:
        pairs.append((distortion, 1, "distortion"))
    K, points_cam, *rest = align_batch(*pairs)
    return _project(K, points_cam, rest[0] if rest else None, distortion_model)


def _project(
    K: jax.Array, p: jax.Array, distortion: jax.Array | None, model: str = "opencv"
) -> jax.Array:
    """`project` after argument checks; NaN pixels for points not in front of the camera."""
    valid = _in_front(p)
    z = jnp.where(valid, p[..., 2], 1.0)
    xy = p[..., :2] / z[..., None]
    if distortion is not None:
        xy = _distort(xy, distortion, model)
    pixels = _pixels_from_normalized(K, xy)
    return jnp.where(valid[..., None], pixels, jnp.nan)


def unproject(
    K: ArrayLike,
    pixels: ArrayLike,
    depth: ArrayLike,
    *,
    distortion: ArrayLike | None = None,
    distortion_model: str = "opencv",
) -> jax.Array:
    """Camera-frame points at a given depth behind each pixel: the inverse of `project`.

    Args:
      K: (..., 3, 3) intrinsic matrices, pixels.
      pixels: (..., 2) pixel coordinates `(u, v)`.
      depth: (...) depth `Z` along the optical axis (not the distance along the ray).
      distortion: optional coefficients of `distortion_model`; distortion is removed with
        `undistort`. Leading axes of all arguments broadcast.
      distortion_model: the lens model, a name in `DISTORTION_MODELS`.

    Returns:
      (..., 3) points `(x Z, y Z, Z)` in the camera frame.
    """
    K, pixels, depth, distortion = _with_optional_distortion(
        distortion, distortion_model, K=K, pixels=pixels, depth=depth
    )
    _intrinsics_arg(K)
    check_trailing_shape(pixels, "pixels", (2,))
    K, pixels, depth = align_batch((K, 2, "K"), (pixels, 1, "pixels"), (depth, 0, "depth"))
    xy = _normalized_from_pixels(K, pixels)
    if distortion is not None:
        xy = undistort(xy, distortion, distortion_model=distortion_model)
    ones = jnp.ones_like(xy[..., :1])
    return jnp.concatenate([xy, ones], axis=-1) * depth[..., None]


_GL_FROM_CV = (1.0, -1.0, -1.0)


def opencv_to_opengl(T_world_cam: ArrayLike) -> jax.Array:
    """`T_world_cam_gl = T_world_cam_cv @ diag(1, -1, -1, 1)`: flips the camera's y and z axes.

    OpenGL, Blender and NeRF (`transform_matrix`) cameras look down their -z axis with y up.

    Args:
      T_world_cam: (..., 4, 4) camera-to-world frames of OpenCV cameras.

    Returns:
      (..., 4, 4) camera-to-world frames of the same cameras in the OpenGL convention.
    """
    (T_world_cam,) = as_float_arrays(T_world_cam=T_world_cam)
    check_trailing_shape(T_world_cam, "T_world_cam", (4, 4))
    flip = jnp.asarray(_GL_FROM_CV + (1.0,), dtype=T_world_cam.dtype)
    return T_world_cam * flip.reshape((1,) * (T_world_cam.ndim - 1) + (4,))


def opengl_to_opencv(T_world_cam_gl: ArrayLike) -> jax.Array:
    """The inverse of `opencv_to_opengl` (the same flip: it is its own inverse).

    Args:
      T_world_cam_gl: (..., 4, 4) camera-to-world frames of OpenGL / Blender / NeRF cameras.

    Returns:
      (..., 4, 4) camera-to-world frames in the OpenCV convention.
    """
    (T_world_cam_gl,) = as_float_arrays(T_world_cam_gl=T_world_cam_gl)
    check_trailing_shape(T_world_cam_gl, "T_world_cam_gl", (4, 4))
    return opencv_to_opengl(T_world_cam_gl)


def look_at(
    eye: ArrayLike, target: ArrayLike, up: ArrayLike, *, convention: str = "opencv"
) -> jax.Array:
    """The camera-to-world frame of a camera at `eye` looking at `target`.

    OpenCV: z (forward) points from `eye` to `target`, x (right) is `z x up` normalised,
    y (down) is `z x x`, so `up` appears upwards in the image. `convention="opengl"` returns
    the same camera with y up and z backward (Blender, NeRF).

    Args:
      eye: (..., 3) camera centre in world coordinates.
      target: (..., 3) point the optical axis passes through.
      up: (..., 3) world direction that should appear up in the image; not parallel to the
        viewing direction (a parallel `up` has no answer and gives NaN).
      convention: "opencv" or "opengl".

    Returns:
      (..., 4, 4) frames `T_world_cam`.
    """
    if convention not in ("opencv", "opengl"):
        raise ValueError(f"convention must be 'opencv' or 'opengl', got {convention!r}")
    eye, target, up = as_float_arrays(eye=eye, target=target, up=up)
    for name, value in (("eye", eye), ("target", target), ("up", up)):
        check_trailing_shape(value, name, (3,))
    eye, target, up = align_batch((eye, 1, "eye"), (target, 1, "target"), (up, 1, "up"))
    shape = jnp.broadcast_shapes(eye.shape, target.shape, up.shape)
    eye, target, up = (jnp.broadcast_to(a, shape) for a in (eye, target, up))

    def normalized(v):
        n = jnp.sqrt(dot(v, v))[..., None]
        return v / jnp.where(n > 0, n, jnp.nan)

    z = normalized(target - eye)
    x = cross(z, up)
    # A vanishing x means up is parallel to the viewing direction: no answer (NaN).
    x_norm = jnp.sqrt(dot(x, x))[..., None]
    parallel = x_norm <= eps(x.dtype) ** 0.5 * jnp.sqrt(dot(up, up))[..., None]
    x = x / jnp.where(parallel, jnp.nan, x_norm)
    y = cross(z, x)
    T = _assemble(jnp.stack([x, y, z], axis=-1), eye)
    return opencv_to_opengl(T) if convention == "opengl" else T


def reprojection_residuals(
    K: ArrayLike,
    T_cam_world: ArrayLike,
    points_world: ArrayLike,
    pixels: ArrayLike,
    *,
    distortion: ArrayLike | None = None,
    distortion_model: str = "opencv",
) -> tuple[jax.Array, jax.Array]:
    """Reprojection residuals `project(K, T_cam_world p) - pixels`, and which are valid.

    Args:
      K: (..., 3, 3) intrinsic matrices.
      T_cam_world: (..., 4, 4) world-to-camera frames (OpenCV extrinsics).
      points_world: (..., N, 3) points in world coordinates.
      pixels: (..., N, 2) observed pixels.
      distortion: optional coefficients of `distortion_model` (OpenCV's (..., 4 | 5 | 8) by
        default). Leading axes broadcast; `K`, `T_cam_world` and `distortion` are per camera.
      distortion_model: the lens model, a name in `DISTORTION_MODELS`.

    Returns:
      `(residuals, valid)`: (..., N, 2) residuals in pixels (NaN where the point is behind the
      camera) and (..., N) booleans, true where the point is in front of the camera.
    """
    K, T_cam_world, points_world, pixels, distortion = _with_optional_distortion(
        distortion,
        distortion_model,
        K=K,
        T_cam_world=T_cam_world,
        points_world=points_world,
        pixels=pixels,
    )
    _intrinsics_arg(K)
    check_trailing_shape(T_cam_world, "T_cam_world", (4, 4))
    check_trailing_shape(points_world, "points_world", (3,))
    check_trailing_shape(pixels, "pixels", (2,))
    if points_world.ndim < 2 or pixels.ndim < 2 or points_world.shape[-2] != pixels.shape[-2]:
        raise ValueError(
            "points_world (..., N, 3) and pixels (..., N, 2) must have the same N, got "
            f"{tuple(points_world.shape)} and {tuple(pixels.shape)}"
        )
    points_cam = apply(T_cam_world[..., None, :, :], points_world)
    pairs = [(K[..., None, :, :], 2, "K"), (points_cam, 1, "points_world"), (pixels, 1, "pixels")]
    if distortion is not None:
        pairs.append((distortion[..., None, :], 1, "distortion"))
    K, points_cam, pixels, *rest = align_batch(*pairs)
    residuals = _project(K, points_cam, rest[0] if rest else None, distortion_model) - pixels
    return residuals, _in_front(points_cam)


def _with_optional_distortion(distortion, model: str, **named):
    """`as_float_arrays` over the named arguments and `distortion` (None stays None), checked
    against `model`."""
    if distortion is None:
        _model_arg(model)
        return (*as_float_arrays(**named), None)
    *arrays, distortion = as_float_arrays(**named, distortion=distortion)
    _distortion_arg(distortion, model)
    return (*arrays, distortion)
