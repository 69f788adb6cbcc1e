"""Tests of `jaxframes.camera`: OpenCV pinhole projection, lens distortion and camera frames.

References are independent of jaxframes: OpenCV (`cv2.projectPoints`, `cv2.undistortPoints`,
`cv2.Rodrigues`) in float64, float64 NumPy formulas written out here (for the skew term, which
OpenCV ignores, and for the camera axes of `look_at`), and central finite differences for
gradients. Float32 results are compared with the float64 reference of the same float32-rounded
inputs. OpenCV is optional: the tests that need it are skipped without it.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _samples import assert_close, assert_finite, rigid_frames, unit_vectors

import jaxframes as jf
import jaxframes.camera as camera

DTYPES = (np.float64, np.float32)

# A 640 x 480 camera; fy != fx and an off-centre principal point so that swapped entries show.
FX, FY, CX, CY = 500.0, 510.0, 321.5, 239.25
K = np.array([[FX, 0.0, CX], [0.0, FY, CY], [0.0, 0.0, 1.0]])

# Realistic lens distortion, OpenCV order (k1, k2, p1, p2[, k3[, k4, k5, k6]]).
DISTORTIONS = {
    "none": None,
    "4": np.array([-0.28, 0.07, 1e-3, -2e-3]),
    "5": np.array([-0.28, 0.07, 1e-3, -2e-3, 0.01]),
    "8": np.array([-0.28, 0.07, 1e-3, -2e-3, 0.01, 2e-3, -1e-3, 5e-4]),
}
DISTORTED = tuple(k for k in DISTORTIONS if k != "none")

# Pixel accuracy against OpenCV in float64: required 1e-9 px, measured ~1e-13 px.
PIXEL_TOL_64 = 1e-9
# Float32: pixels are ~600 in size, where the float32 spacing is 6e-5 px; the products with K
# and the distortion polynomial add a few roundings (measured max 1.2e-4 px, 61 us at 640 px).
PIXEL_TOL_32 = 3e-4

N = 200  # points per sample set (one shape for every jitted call below)

_project = jax.jit(camera.project)
_undistort = jax.jit(camera.undistort)
_distort = jax.jit(camera.distort)
_unproject = jax.jit(camera.unproject)
_residuals = jax.jit(camera.reprojection_residuals)
_look_at = jax.jit(camera.look_at, static_argnames="convention")
_apply = jax.jit(jf.apply)
_invert_rigid = jax.jit(jf.invert_rigid)


def _cv2():
    return pytest.importorskip("cv2")


def _points_cam(rng, n=N, z_range=(0.5, 8.0)):
    """Camera-frame points whose undistorted image fills a 640 x 480 image (and a bit more)."""
    z = rng.uniform(*z_range, n)
    u = rng.uniform(-20, 660, n)
    v = rng.uniform(-20, 500, n)
    return np.stack([(u - CX) / FX * z, (v - CY) / FY * z, z], axis=-1)


def _cv_project(points, rvec, tvec, K_, distortion):
    cv2 = _cv2()
    d = np.zeros(5) if distortion is None else np.asarray(distortion, np.float64)
    out, _ = cv2.projectPoints(
        np.asarray(points, np.float64),
        np.asarray(rvec, np.float64),
        np.asarray(tvec, np.float64),
        np.asarray(K_, np.float64),
        d,
    )
    return out[:, 0, :]


def _rodrigues_frame(rvec, tvec):
    cv2 = _cv2()
    R, _ = cv2.Rodrigues(np.asarray(rvec, np.float64))
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, tvec
    return T


def _cast(dtype, *arrays):
    return tuple(None if a is None else np.asarray(a, dtype) for a in arrays)


# ----------------------------------------------------------------------------------------------
# project vs cv2.projectPoints


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("dist", list(DISTORTIONS))
def test_project_matches_opencv_zero_extrinsics(dist, dtype):
    rng = np.random.default_rng(0)
    K_, p, d = _cast(dtype, K, _points_cam(rng), DISTORTIONS[dist])
    got = _project(K_, p) if d is None else _project(K_, p, distortion=d)
    assert got.dtype == dtype and got.shape == (N, 2)
    expected = _cv_project(p, np.zeros(3), np.zeros(3), K_, d)
    tolerance = PIXEL_TOL_64 if dtype == np.float64 else PIXEL_TOL_32
    assert_close(got, expected, atol=tolerance)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("dist", list(DISTORTIONS))
def test_project_matches_opencv_with_extrinsics(dist, dtype):
    rng = np.random.default_rng(1)
    rvec = np.array([0.3, -1.1, 2.0])
    tvec = np.array([0.4, -0.2, 1.5])
    T_cam_world = _rodrigues_frame(rvec, tvec)
    p_world = (_points_cam(rng) - tvec) @ T_cam_world[:3, :3]  # R^T (p_cam - t)
    K_, T_, p_world, d = _cast(dtype, K, T_cam_world, p_world, DISTORTIONS[dist])
    p_cam = _apply(T_, p_world)
    got = _project(K_, p_cam) if d is None else _project(K_, p_cam, distortion=d)
    assert got.dtype == dtype
    # The reference uses the same float32-rounded pose (rvec of the rounded rotation).
    rvec_ref, _ = _cv2().Rodrigues(T_[:3, :3].astype(np.float64))
    expected = _cv_project(p_world, rvec_ref, T_[:3, 3], K_, d)
    # Float32: the rotation is applied in float32 too (points ~8 m, spacing 1e-6 relative), one
    # more rounding of the normalised coordinates than in the zero-extrinsics test.
    tolerance = PIXEL_TOL_64 if dtype == np.float64 else 2 * PIXEL_TOL_32
    assert_close(got, expected, atol=tolerance)


@pytest.mark.parametrize("dtype", DTYPES)
def test_project_skew_matches_formula(dtype):
    # OpenCV ignores K[0, 1]; the formula u = fx x + s y + cx, v = fy y + cy in float64 NumPy.
    rng = np.random.default_rng(2)
    p = _points_cam(rng)
    skew = 3.7
    K_s = K.copy()
    K_s[0, 1] = skew
    d = DISTORTIONS["5"]
    K_c, p_c, d_c = _cast(dtype, K_s, p, d)
    got = _project(K_c, p_c, distortion=d_c)
    xy_d = _cv_project(p_c, np.zeros(3), np.zeros(3), np.eye(3), d_c)  # K = I: distorted xy
    x, y = xy_d[:, 0], xy_d[:, 1]
    k = K_c.astype(np.float64)
    expected = np.stack([k[0, 0] * x + k[0, 1] * y + k[0, 2], k[1, 1] * y + k[1, 2]], -1)
    assert_close(got, expected, atol=PIXEL_TOL_64 if dtype == np.float64 else PIXEL_TOL_32)


def test_project_broadcasting_jit_vmap():
    rng = np.random.default_rng(3)
    Ks = np.stack([K, K * np.array([[1.1], [0.9], [1.0]])])[:, None]  # (2, 1, 3, 3)
    p = _points_cam(rng, 15).reshape(3, 5, 3)[None]  # (1, 3, 5, 3)
    d = np.stack([DISTORTIONS["5"], 0.5 * DISTORTIONS["5"], np.zeros(5)])[:, None]  # (3, 1, 5)
    got = camera.project(Ks[..., None, :, :], p, distortion=d)
    assert got.shape == (2, 3, 5, 2)
    for i in range(2):
        for j in range(3):
            expected = _cv_project(p[0, j], np.zeros(3), np.zeros(3), Ks[i, 0], d[j, 0])
            assert_close(got[i, j], expected, atol=PIXEL_TOL_64)
    jitted = jax.jit(camera.project)(Ks[..., None, :, :], p, distortion=d)
    assert_close(jitted, got, atol=1e-12)
    vmapped = jax.vmap(lambda k, q: camera.project(k, q, distortion=d[0, 0]))(
        np.broadcast_to(Ks[:, 0], (2, 3, 3)), p[0, 0, :2]
    )
    assert_close(vmapped, np.stack([got[0, 0, 0], got[1, 0, 1]]), atol=1e-12)


def test_project_python_lists_and_integers():
    got = camera.project([[500, 0, 320], [0, 500, 240], [0, 0, 1]], [1, 2, 4])
    assert got.dtype == jnp.zeros((), float).dtype
    assert_close(got, [500 * 0.25 + 320, 500 * 0.5 + 240], atol=1e-12)


# ----------------------------------------------------------------------------------------------
# undistort vs cv2.undistortPoints, distort, unproject


def _distorted_normalised(rng, d):
    """Distorted normalised coordinates (from OpenCV) of points across the image."""
    p = _points_cam(rng)
    uv = _cv_project(p, np.zeros(3), np.zeros(3), K, d)
    xy_d = (uv - K[:2, 2]) / np.array([FX, FY])
    return p, uv, xy_d


@pytest.mark.parametrize("dist", DISTORTED)
def test_undistort_matches_opencv(dist):
    cv2 = _cv2()
    d = DISTORTIONS[dist]
    _, uv, _ = _distorted_normalised(np.random.default_rng(4), d)
    # Undistorted normalised coordinates from OpenCV's iteration, run to convergence.
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-16)
    expected = cv2.undistortPoints(uv[:, None], K, d, None, None, None, criteria)[:, 0]
    # jaxframes takes normalised distorted coordinates, K^-1 applied to the pixels (no skew).
    xy_d = (uv - K[:2, 2]) / np.array([FX, FY])
    got = np.asarray(_undistort(xy_d, d))
    assert_close(got * np.array([FX, FY]), expected * np.array([FX, FY]), atol=PIXEL_TOL_64)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("dist", DISTORTED)
def test_undistort_inverts_distort(dist, dtype):
    p, _, xy_d = _distorted_normalised(np.random.default_rng(5), DISTORTIONS[dist])
    xy_d, d = _cast(dtype, xy_d, DISTORTIONS[dist])
    xy = _undistort(xy_d, d)
    assert xy.dtype == dtype
    # Against the true undistorted coordinates (the points' X/Z, Y/Z), and round trip.
    if dtype == np.float64:
        tolerance = 1e-13  # |xy| <= 0.8, measured 2e-16
    else:
        # Float32: Newton's fixed point is only determined to the float32 rounding of the
        # residual distort(xy) - target, amplified by |J^-1| <= 1 / 0.6 (measured 1.8e-7).
        tolerance = 6e-7
    assert_close(xy, p[:, :2] / p[:, 2:], atol=tolerance)
    assert_close(_distort(xy, d), xy_d, atol=tolerance)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("dist", list(DISTORTIONS))
def test_unproject_inverts_project(dist, dtype):
    rng = np.random.default_rng(6)
    K_, p, d = _cast(dtype, K, _points_cam(rng), DISTORTIONS[dist])
    uv = _project(K_, p) if d is None else _project(K_, p, distortion=d)
    back = _unproject(K_, uv, p[:, 2]) if d is None else _unproject(K_, uv, p[:, 2], distortion=d)
    assert back.dtype == dtype and back.shape == (N, 3)
    # Relative to the point's depth (|p| <= 8 m): float64 a few eps, float32 the 3e-4 px of a
    # float32 pixel (1e-6 of the focal length) and the undistortion's 6e-7 (see above).
    rtol = 1e-13 if dtype == np.float64 else 2e-6
    err = np.abs(np.asarray(back, np.float64) - p) / p[:, 2:]
    assert err.max() <= rtol, err.max()


def test_unproject_skew_and_broadcast():
    K_s = K.copy()
    K_s[0, 1] = 2.5
    p = np.array([[0.3, -0.2, 2.0], [-1.0, 0.4, 5.0]])
    uv = _project(K_s, p)
    back = _unproject(K_s, uv, np.array([[2.0, 5.0], [4.0, 10.0]]))  # depths (2, 2)
    assert back.shape == (2, 2, 3)
    assert_close(back[0], p, atol=1e-14)
    assert_close(back[1], 2 * p, atol=1e-14)


@jax.jit
def _undistort_derivatives(xy_d, d, weights):
    """Forward-mode Jacobians, one reverse-mode gradient and the distortion Jacobian at the
    solution, in one compiled call (compiling the unrolled Newton steps dominates)."""
    n, k = xy_d.shape[0], d.shape[0]
    # Directions 0, 1 perturb xy_d; directions 2 .. k + 1 perturb the coefficients.
    eye = jnp.eye(2 + k, dtype=d.dtype)
    xy_b = jnp.broadcast_to(xy_d, (2 + k, n, 2))
    d_b = jnp.broadcast_to(d, (2 + k, 1, k))
    t_xy = jnp.broadcast_to(eye[:, None, :2], (2 + k, n, 2))
    t_d = eye[:, None, 2:]
    xy, tangents = jax.jvp(camera.undistort, (xy_b, d_b), (t_xy, t_d))
    J = jnp.moveaxis(tangents, 0, -1)  # (n, 2, 2 + k)
    grads = jax.grad(lambda a, c: jnp.sum(weights * camera.undistort(a, c)), argnums=(0, 1))(
        xy_d, d
    )
    J_distort = jax.vmap(jax.jacfwd(lambda a: camera.distort(a, d)))(xy[0])
    return J, grads, J_distort


@pytest.mark.parametrize("dist", DISTORTED)
def test_undistort_gradients(dist):
    d = DISTORTIONS[dist]
    k = len(d)
    xy_d = np.array([[0.0, 0.0], [0.01, -0.02], [0.35, 0.2], [-0.5, 0.38], [0.62, -0.45]])
    n = len(xy_d)
    weights = np.random.default_rng(12).normal(size=(n, 2))
    J, (g_xy, g_d), J_distort = _undistort_derivatives(xy_d, d, weights)
    J = np.asarray(J)
    # Central differences, all perturbed inputs in one call: rows (point, direction, sign).
    h = 1e-6
    steps = h * np.eye(2 + k)
    xy_rows = np.concatenate([xy_d[:, None, None] + s * steps[None, :, None, :2] for s in (1, -1)])
    d_rows = d + np.concatenate(
        [s * np.broadcast_to(steps[:, None, 2:], (n, 2 + k, 1, k)) for s in (1, -1)]
    )
    values = np.asarray(_undistort(xy_rows.reshape(-1, 2), d_rows.reshape(-1, k)))
    values = values.reshape(2, n, 2 + k, 2)
    fd = np.swapaxes(values[0] - values[1], -1, -2) / (2 * h)  # (n, 2, 2 + k)
    # Central differences with h = 1e-6 on O(1) functions: truncation ~h^2, rounding
    # ~eps/h = 2e-10; 1e-8 absolute leaves margin for the curvature of the model.
    assert_close(J, fd, atol=1e-8)
    # Reverse mode equals forward mode.
    assert_close(g_xy, np.einsum("ni,nij->nj", weights, J[..., :2]), atol=1e-12)
    assert_close(g_d, np.einsum("ni,nij->j", weights, J[..., 2:]), atol=1e-12)
    # d undistort / d xy_d is the inverse of d distort / d xy at the solution (implicit
    # function theorem): an identity up to rounding.
    assert_close(J[..., :2], np.linalg.inv(np.asarray(J_distort)), atol=1e-12)
    assert_finite((J, g_xy, g_d))


# ----------------------------------------------------------------------------------------------
# points behind the camera


BEHIND = np.array(
    [
        [0.1, 0.2, -1.0],  # behind
        [0.5, -0.3, 0.0],  # on the plane z = 0
        [0.0, 0.0, 0.0],  # the centre of projection
        [1.0, 1.0, -1e-300],  # just behind
        [3.0, 0.0, 1e-12],  # in front but 3e11 focal lengths off axis: treated as not in front
        [0.2, 0.1, 2.0],  # in front
        [-0.4, 0.3, 5.0],  # in front
    ]
)
BEHIND_VALID = np.array([False, False, False, False, False, True, True])


@jax.jit
def _behind_outputs(K_, points, d):
    """Pixels, masks, residuals and gradients of masked losses, in one compiled call."""
    pixels = jnp.zeros(points.shape[:-1] + (2,), points.dtype)
    T = jnp.eye(4, dtype=points.dtype)

    def masked_loss(points, K_):
        uv = camera.project(K_, points, distortion=d)
        valid = camera.in_front(points)
        r2 = jnp.sum(jnp.where(valid[:, None], uv - K_[None, :2, 2], 0.0) ** 2, axis=-1)
        return jnp.sum(jnp.where(valid, r2, 0.0))

    def masked_residual_loss(points, K_):
        r, valid = camera.reprojection_residuals(K_, T, points, pixels, distortion=d)
        return jnp.sum(jnp.where(valid[:, None], r, 0.0) ** 2)

    residuals, valid_r = camera.reprojection_residuals(K_, T, points, pixels, distortion=d)
    return (
        camera.project(K_, points, distortion=d),
        camera.in_front(points),
        residuals,
        valid_r,
        jax.grad(masked_loss, argnums=(0, 1))(points, K_),
        jax.grad(masked_residual_loss, argnums=(0, 1))(points, K_),
    )


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("dist", ["none", "5"])
def test_points_behind_give_nan(dist, dtype):
    K_, p, d = _cast(dtype, K, BEHIND, DISTORTIONS[dist])
    uv, valid, residuals, valid_r, grads, grads_r = _behind_outputs(K_, p, d)
    uv = np.asarray(uv)
    assert uv.dtype == dtype
    assert np.all(np.isnan(uv[~BEHIND_VALID]))
    assert np.all(np.isfinite(uv[BEHIND_VALID]))
    np.testing.assert_array_equal(np.asarray(valid), BEHIND_VALID)
    np.testing.assert_array_equal(np.asarray(valid_r), BEHIND_VALID)
    assert np.all(np.isnan(np.asarray(residuals)[~BEHIND_VALID]))
    # Gradients of masked losses are finite everywhere and zero at the masked points.
    assert_finite((grads, grads_r), "masked projection losses")
    for g_p, _ in (grads, grads_r):
        np.testing.assert_array_equal(np.asarray(g_p)[~BEHIND_VALID], 0.0)
        assert np.all(np.abs(np.asarray(g_p)[BEHIND_VALID]).sum(-1) > 0)


def test_in_front_threshold_and_batch():
    p = np.array([[[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]], [[1e-3, 0.0, 1.0], [0.0, 0.0, 0.0]]])
    np.testing.assert_array_equal(np.asarray(camera.in_front(p)), [[True, False], [True, False]])
    assert camera.in_front(p).shape == (2, 2)


# ----------------------------------------------------------------------------------------------
# intrinsics


@pytest.mark.parametrize("dtype", DTYPES)
def test_intrinsics_layout(dtype):
    K_ = camera.intrinsics(dtype(500.0), dtype(510.0), dtype(321.5), dtype(239.25), dtype(1.5))
    assert K_.dtype == dtype and K_.shape == (3, 3)
    np.testing.assert_array_equal(
        np.asarray(K_), [[500.0, 1.5, 321.5], [0.0, 510.0, 239.25], [0.0, 0.0, 1.0]]
    )
    np.testing.assert_array_equal(
        np.asarray(camera.intrinsics(FX, FY, CX, CY)), K
    )  # skew defaults to 0


def test_intrinsics_broadcasting():
    fx = np.array([[400.0], [500.0], [600.0]])  # (3, 1)
    cy = np.array([200.0, 210.0, 220.0, 230.0, 240.0])  # (5,)
    K_ = camera.intrinsics(fx, 450, 320, cy)
    assert K_.shape == (3, 5, 3, 3)
    for i in range(3):
        for j in range(5):
            expected = [[fx[i, 0], 0, 320], [0, 450, cy[j]], [0, 0, 1]]
            np.testing.assert_array_equal(np.asarray(K_[i, j]), expected)
    K_i = camera.intrinsics(500, 500, 320, 240)  # integers are promoted to float
    assert jnp.issubdtype(K_i.dtype, jnp.floating)
    with pytest.raises(ValueError, match="cx"):
        camera.intrinsics(np.ones(3), 1.0, np.ones(4), 1.0)


# ----------------------------------------------------------------------------------------------
# look_at and the OpenGL converters


def _look_at_reference(eye, target, up):
    z = target - eye
    z = z / np.linalg.norm(z, axis=-1, keepdims=True)
    x = np.cross(z, up)
    x = x / np.linalg.norm(x, axis=-1, keepdims=True)
    y = np.cross(z, x)
    T = np.zeros(eye.shape[:-1] + (4, 4))
    T[..., :3, 0], T[..., :3, 1], T[..., :3, 2], T[..., :3, 3] = x, y, z, eye
    T[..., 3, 3] = 1
    return T


@pytest.mark.parametrize("dtype", DTYPES)
def test_look_at_opencv(dtype):
    rng = np.random.default_rng(7)
    eye = rng.normal(scale=5, size=(50, 3))
    target = rng.normal(scale=5, size=(50, 3))
    up = unit_vectors(rng, (50,))
    eye, target, up = _cast(dtype, eye, target, up)
    T = _look_at(eye, target, up)
    assert T.dtype == dtype and T.shape == (50, 4, 4)
    T = np.asarray(T, np.float64)
    e, t, u = (a.astype(np.float64) for a in (eye, target, up))
    # Float32: unit axes from a few float32 roundings, amplified by 1 / sin(angle(z, up)).
    sin = np.linalg.norm(np.cross(t - e, u), axis=-1) / np.linalg.norm(t - e, axis=-1)
    tolerance = 1e-13 if dtype == np.float64 else 2e-6 / sin.min()
    assert_close(T, _look_at_reference(e, t, u), atol=tolerance * 10)
    R = T[:, :3, :3]
    assert_close(np.swapaxes(R, -1, -2) @ R, np.broadcast_to(np.eye(3), R.shape), atol=tolerance)
    assert_close(np.linalg.det(R), np.ones(50), atol=tolerance)
    assert np.all(np.asarray(jf.is_rigid(T.astype(dtype))))
    # z toward the target, x = z cross up (perpendicular to up), y down (against up).
    z = (t - e) / np.linalg.norm(t - e, axis=-1, keepdims=True)
    assert_close(R[:, :, 2], z, atol=tolerance)
    assert_close(np.sum(R[:, :, 0] * u, -1), np.zeros(50), atol=tolerance)
    assert np.all(np.sum(R[:, :, 1] * u, -1) < 0)
    assert_close(T[:, :3, 3], e, atol=0)


def test_look_at_target_projects_to_principal_point():
    rng = np.random.default_rng(8)
    eye = rng.normal(scale=3, size=(20, 3))
    target = rng.normal(scale=3, size=(20, 3))
    up = np.array([0.0, 0.0, 1.0])
    T_world_cam = _look_at(eye, target, np.broadcast_to(up, (20, 3)))
    T_cam_world = _invert_rigid(T_world_cam)
    uv = _project(K, _apply(T_cam_world, target))
    assert_close(uv, np.broadcast_to([CX, CY], (20, 2)), atol=1e-9)
    # A point above the target (world up) appears above the principal point (smaller v).
    uv_up = _project(K, _apply(T_cam_world, target + 0.1 * up))
    assert np.all(np.asarray(uv_up)[:, 1] < CY)


def test_look_at_opengl_and_broadcasting():
    rng = np.random.default_rng(9)
    eye = rng.normal(size=(3, 1, 3))
    target = rng.normal(size=(5, 3)) + 4.0
    up = np.array([0.0, 1.0, 0.0])
    T_cv = _look_at(eye, target, up)
    assert T_cv.shape == (3, 5, 4, 4)
    expected = _look_at_reference(
        np.broadcast_to(eye, (3, 5, 3)), np.broadcast_to(target, (3, 5, 3)), up
    )
    assert_close(T_cv, expected, atol=1e-13)
    T_gl = _look_at(eye, target, up, convention="opengl")
    assert_close(T_gl, np.asarray(camera.opencv_to_opengl(T_cv)), atol=0)
    # OpenGL: the camera looks down its -z axis, y up.
    z = (expected[..., :3, 3] * 0 + np.broadcast_to(target, (3, 5, 3))) - expected[..., :3, 3]
    z = z / np.linalg.norm(z, axis=-1, keepdims=True)
    assert_close(-np.asarray(T_gl)[..., :3, 2], z, atol=1e-13)
    with pytest.raises(ValueError, match="convention"):
        _look_at(eye, target, up, convention="blender")


@pytest.mark.parametrize("dtype", DTYPES)
def test_look_at_degenerate_up_gives_nan(dtype):
    eye = np.zeros(3, dtype)
    for target, up in [
        ([0.0, 0.0, 5.0], [0.0, 0.0, 1.0]),  # up along the viewing direction
        ([0.0, 0.0, 5.0], [0.0, 0.0, -2.0]),  # up opposite to it
        ([1.0, 2.0, 3.0], [2.0, 4.0, 6.0]),  # parallel, not axis-aligned
        ([1.0, 2.0, 3.0], [0.0, 0.0, 0.0]),  # no up at all
    ]:
        T = np.asarray(_look_at(eye, np.asarray(target, dtype), np.asarray(up, dtype)))
        # x and y are undefined (z, the viewing direction, is not); any use of the frame is NaN.
        assert np.all(np.isnan(T[:3, :2])), (target, up, T)
        assert np.all(np.isnan(np.asarray(_apply(T, np.ones(3, dtype)))))
    T = np.asarray(_look_at(eye, eye, np.array([0.0, 1.0, 0.0], dtype)))  # eye == target
    assert np.all(np.isnan(T[:3, :3]))


@pytest.mark.parametrize("dtype", DTYPES)
def test_opengl_converters(dtype):
    rng = np.random.default_rng(10)
    T = rigid_frames(rng, 24).reshape(2, 3, 4, 4, 4).astype(dtype)
    flip = np.diag([1.0, -1.0, -1.0, 1.0]).astype(dtype)
    gl = camera.opencv_to_opengl(T)
    assert gl.dtype == dtype and gl.shape == T.shape
    np.testing.assert_array_equal(np.asarray(gl), T @ flip)  # sign flips are exact
    np.testing.assert_array_equal(np.asarray(camera.opengl_to_opencv(T)), T @ flip)
    np.testing.assert_array_equal(np.asarray(camera.opengl_to_opencv(gl)), T)
    np.testing.assert_array_equal(
        np.asarray(camera.opencv_to_opengl(camera.opengl_to_opencv(T))), T
    )
    with pytest.raises(ValueError, match="T_world_cam"):
        camera.opencv_to_opengl(np.eye(3))
    with pytest.raises(ValueError, match="T_world_cam_gl"):
        camera.opengl_to_opencv(np.eye(3))


# ----------------------------------------------------------------------------------------------
# reprojection_residuals


@pytest.mark.parametrize("dist", ["none", "5", "8"])
def test_reprojection_residuals_batch(dist):
    rng = np.random.default_rng(11)
    B, n = 4, 30
    rvecs = rng.normal(scale=0.5, size=(B, 3))
    tvecs = rng.normal(size=(B, 3))
    T_cam_world = np.stack([_rodrigues_frame(r, t) for r, t in zip(rvecs, tvecs, strict=True)])
    p_cam = np.stack([_points_cam(rng, n) for _ in range(B)])
    p_cam[:, :3, 2] *= -1  # three points per camera behind it
    R, t = T_cam_world[:, :3, :3], T_cam_world[:, :3, 3]
    p_world = np.einsum("bji,bnj->bni", R, p_cam - t[:, None])  # R^T (p_cam - t)
    pixels = rng.uniform(0, 640, size=(B, n, 2))
    Ks = np.stack([K * np.array([[s], [s], [1.0]]) for s in (0.8, 1.0, 1.2, 1.5)])
    d = DISTORTIONS[dist]
    ds = None if d is None else np.stack([d * s for s in (0.0, 0.5, 1.0, 1.2)])
    residuals, valid = _residuals(Ks, T_cam_world, p_world, pixels, distortion=ds)
    assert residuals.shape == (B, n, 2) and valid.shape == (B, n) and valid.dtype == jnp.bool_
    expected_valid = np.ones((B, n), bool)
    expected_valid[:, :3] = False
    np.testing.assert_array_equal(np.asarray(valid), expected_valid)
    residuals = np.asarray(residuals)
    assert np.all(np.isnan(residuals[~expected_valid]))
    for b in range(B):
        keep = expected_valid[b]
        expected = (
            _cv_project(p_world[b][keep], rvecs[b], tvecs[b], Ks[b], None if ds is None else ds[b])
            - pixels[b][keep]
        )
        assert_close(residuals[b][keep], expected, atol=PIXEL_TOL_64)
    # One camera for all points broadcasts against per-camera points.
    r1, v1 = _residuals(K, T_cam_world[0], p_world, pixels, distortion=None if d is None else d)
    assert r1.shape == (B, n, 2) and v1.shape == (B, n)
    r_ref, _ = _residuals(
        K, T_cam_world[0], p_world[2], pixels[2], distortion=None if d is None else d
    )
    assert_close(np.asarray(r1)[2], np.asarray(r_ref), atol=0, err_msg="broadcast camera")


# ----------------------------------------------------------------------------------------------
# bad input


def test_bad_shapes_raise_with_argument_name():
    p = np.ones((5, 3))
    with pytest.raises(ValueError, match=r"K.*\(3, 4\)"):
        camera.project(np.ones((3, 4)), p)
    with pytest.raises(ValueError, match=r"points_cam.*\(5, 2\)"):
        camera.project(K, np.ones((5, 2)))
    with pytest.raises(ValueError, match="batch dimensions"):
        camera.project(np.broadcast_to(K, (2, 3, 3)), np.ones((3, 3)))
    with pytest.raises(ValueError, match=r"xy_distorted.*\(5, 3\)"):
        camera.undistort(p, DISTORTIONS["4"])
    with pytest.raises(ValueError, match=r"xy.*\(5, 3\)"):
        camera.distort(p, DISTORTIONS["4"])
    with pytest.raises(ValueError, match="pixels"):
        camera.unproject(K, p, np.ones(5))
    with pytest.raises(ValueError, match="points_cam"):
        camera.in_front(np.ones((5, 4)))
    for name, kwargs in [
        ("eye", dict(eye=np.ones(2), target=np.ones(3), up=np.ones(3))),
        ("target", dict(eye=np.ones(3), target=np.ones(4), up=np.ones(3))),
        ("up", dict(eye=np.ones(3), target=np.ones(3), up=np.ones((2, 2)))),
    ]:
        with pytest.raises(ValueError, match=name):
            camera.look_at(**kwargs)
    T = np.eye(4)
    with pytest.raises(ValueError, match="T_cam_world"):
        camera.reprojection_residuals(K, np.eye(3), p, np.ones((5, 2)))
    with pytest.raises(ValueError, match="points_world"):
        camera.reprojection_residuals(K, T, np.ones((5, 2)), np.ones((5, 2)))
    with pytest.raises(ValueError, match=r"same N.*\(5, 3\).*\(4, 2\)"):
        camera.reprojection_residuals(K, T, p, np.ones((4, 2)))
    with pytest.raises(ValueError, match="pixels"):
        camera.reprojection_residuals(K, T, p, np.ones((5, 3)))


@pytest.mark.parametrize("length", [0, 1, 3, 6, 7, 9])
def test_bad_distortion_length_raises(length):
    d = np.zeros(length)
    xy = np.zeros((5, 2))
    for call in (
        lambda: camera.project(K, np.ones((5, 3)), distortion=d),
        lambda: camera.distort(xy, d),
        lambda: camera.undistort(xy, d),
        lambda: camera.unproject(K, xy, np.ones(5), distortion=d),
        lambda: camera.reprojection_residuals(
            K, np.eye(4), np.ones((5, 3)), np.ones((5, 2)), distortion=d
        ),
    ):
        with pytest.raises(ValueError, match=rf"distortion.*\({length},\)"):
            call()
    with pytest.raises(ValueError, match="distortion"):
        camera.project(K, np.ones((5, 3)), distortion=np.float64(0.1))  # a scalar


@pytest.mark.parametrize("bad_dtype", [np.complex64, np.complex128, np.bool_])
def test_bad_dtypes_raise_with_argument_name(bad_dtype):
    bad = functools.partial(np.asarray, dtype=bad_dtype)
    p = np.ones((5, 3))
    with pytest.raises(TypeError, match="K"):
        camera.project(bad(K), p)
    with pytest.raises(TypeError, match="points_cam"):
        camera.project(K, bad(p))
    with pytest.raises(TypeError, match="distortion"):
        camera.project(K, p, distortion=bad(np.ones(5)))
    with pytest.raises(TypeError, match="xy_distorted"):
        camera.undistort(bad(np.ones((5, 2))), np.zeros(4))
    with pytest.raises(TypeError, match="fx"):
        camera.intrinsics(bad(1.0), 1.0, 1.0, 1.0)
    with pytest.raises(TypeError, match="up"):
        camera.look_at(np.zeros(3), np.ones(3), bad(np.ones(3)))
    with pytest.raises(TypeError, match="pixels"):
        camera.reprojection_residuals(K, np.eye(4), p, bad(np.ones((5, 2))))
