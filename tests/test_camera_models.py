"""The lens models of `distortion_model=` ("opencv", "fisheye", "fov") against COLMAP's own
cameras (pycolmap's `img_from_cam` / `cam_from_img`), OpenCV's `cv2.fisheye` and pycolmap's
`refine_absolute_pose`, through `convert.from_colmap_camera`: thousands of points over the
whole image, fisheye rays out to 89 degrees off the axis."""

from __future__ import annotations

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxframes as jf
from jaxframes.io import ColmapCamera

pycolmap = pytest.importorskip("pycolmap")

WIDTH, HEIGHT = 1280, 960
# COLMAP's parameters of each model (COLMAP's pixel convention: cx, cy about the image centre).
CAMERAS = {
    "SIMPLE_RADIAL": [600.0, 640.5, 480.5, -0.08],
    "RADIAL": [600.0, 640.5, 480.5, -0.08, 0.01],
    "OPENCV": [600.0, 610.0, 640.5, 480.5, -0.08, 0.01, 1e-3, -2e-3],
    "FULL_OPENCV": [600.0, 610.0, 640.5, 480.5, -0.08, 0.01, 1e-3, -2e-3, 1e-3, 0.01, 2e-3, 1e-4],
    "OPENCV_FISHEYE": [380.0, 385.0, 640.5, 480.5, 0.05, -0.01, 2e-3, -1e-4],
    "SIMPLE_RADIAL_FISHEYE": [380.0, 640.5, 480.5, 0.04],
    "RADIAL_FISHEYE": [380.0, 640.5, 480.5, 0.04, -0.005],
    "FOV": [500.0, 505.0, 640.5, 480.5, 0.9],
    "SIMPLE_FISHEYE": [380.0, 640.5, 480.5],
    "FISHEYE": [380.0, 385.0, 640.5, 480.5],
    "SIMPLE_DIVISION": [600.0, 640.5, 480.5, -0.15],
    "DIVISION": [600.0, 610.0, 640.5, 480.5, -0.15],
    "EUCM": [500.0, 505.0, 640.5, 480.5, 0.6, 1.1],
    "RAD_TAN_THIN_PRISM_FISHEYE": [
        380.0,
        385.0,
        640.5,
        480.5,
        0.05,
        -0.01,
        2e-3,
        -1e-4,
        1e-5,
        -1e-6,
    ]
    + [1e-3, -2e-3, 3e-3, -1e-3, 2e-3, 5e-4],
    "THIN_PRISM_FISHEYE": [
        380.0,
        385.0,
        640.5,
        480.5,
        0.05,
        -0.01,
        1e-3,
        -2e-3,
        2e-3,
        -1e-4,
        1e-3,
        -5e-4,
    ],
}


def _rays(rng, n, max_angle_deg):
    """n camera-frame points in directions up to `max_angle_deg` off the optical axis (uniform
    in the angle and the azimuth), at depths 0.5-20."""
    theta = np.deg2rad(rng.uniform(0, max_angle_deg, n))
    phi = rng.uniform(-np.pi, np.pi, n)
    d = np.column_stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)])
    return d * rng.uniform(0.5, 20, (n, 1))


def _camera(model):
    colmap = pycolmap.Camera(model=model, width=WIDTH, height=HEIGHT, params=CAMERAS[model])
    K, distortion, distortion_model = jf.convert.from_colmap_camera(
        ColmapCamera(1, model, WIDTH, HEIGHT, np.asarray(CAMERAS[model]))
    )
    return colmap, K, distortion, distortion_model


def _inside(pixels):
    return (
        (pixels[:, 0] > -0.5)
        & (pixels[:, 0] < WIDTH - 0.5)
        & (pixels[:, 1] > -0.5)
        & (pixels[:, 1] < HEIGHT - 0.5)
    )


@pytest.mark.parametrize("model", sorted(CAMERAS))
def test_projection_and_unprojection_equal_colmap(model):
    """Projection equals COLMAP's `img_from_cam` to 1e-9 px (COLMAP's pixels are ours + 0.5);
    our unprojection reprojects to its pixel within 1e-9 px, and COLMAP's `cam_from_img`
    agrees with it within COLMAP's own iteration tolerance."""
    rng = np.random.default_rng(0)
    colmap, K, distortion, distortion_model = _camera(model)
    wide = "fisheye" in distortion_model
    points = _rays(rng, 5000, 89.0 if wide else 60.0)
    ours = np.asarray(
        jf.camera.project(K, points, distortion=distortion, distortion_model=distortion_model)
    )
    theirs = colmap.img_from_cam(points) - 0.5
    keep = _inside(theirs) if not wide else np.ones(len(points), bool)
    if model == "FOV":
        # COLMAP's FOV truncates its series for |xy|^2 < 1e-4 (up to 1e-8 px off here); there
        # the reference is the closed form atan(2 r tan(omega / 2)) / (omega r) in NumPy (no
        # cancellation at small r).
        xy = points[:, :2] / points[:, 2:]
        r = np.linalg.norm(xy, axis=1, keepdims=True)
        omega = distortion[0]
        exact = K[:2, :2] @ (xy * np.arctan(2 * r * np.tan(omega / 2)) / (omega * r)).T
        central = r[:, 0] ** 2 < 1e-4
        assert central.sum() > 10
        np.testing.assert_allclose(ours[central], exact.T[central] + K[:2, 2], atol=1e-9)
        keep &= ~central
    assert keep.sum() > 2000
    np.testing.assert_allclose(ours[keep], theirs[keep], rtol=0, atol=1e-9)
    # Unprojection: pixels spread over the whole image (for a fisheye, whose corners lie
    # beyond 90 degrees here, over its image of the hemisphere up to 89 degrees).
    pixels = np.column_stack([rng.uniform(0, WIDTH - 1, 3000), rng.uniform(0, HEIGHT - 1, 3000)])
    if wide:
        pixels = ours[:3000]
    xy = np.asarray(
        jf.camera.unproject(
            K,
            pixels,
            np.ones(len(pixels)),
            distortion=distortion,
            distortion_model=distortion_model,
        )
    )
    back = np.asarray(
        jf.camera.project(K, xy, distortion=distortion, distortion_model=distortion_model)
    )
    np.testing.assert_allclose(back, pixels, rtol=0, atol=1e-9)
    colmap_xy = colmap.cam_from_img(pixels + 0.5)
    np.testing.assert_allclose(xy[:, :2], colmap_xy, rtol=0, atol=1e-8 * (1 + np.abs(xy).max()))


def test_fisheye_equals_opencv_fisheye():
    """`cv2.fisheye.projectPoints` / `undistortPoints` (Kannala-Brandt) to 1e-9 px."""
    rng = np.random.default_rng(1)
    K = np.array([[380.0, 0.0, 640.0], [0.0, 385.0, 480.0], [0.0, 0.0, 1.0]])
    k = np.array([0.05, -0.01, 2e-3, -1e-4])
    points = _rays(rng, 5000, 85.0)
    ours = np.asarray(jf.camera.project(K, points, distortion=k, distortion_model="fisheye"))
    theirs, _ = cv2.fisheye.projectPoints(points[None], np.zeros(3), np.zeros(3), K, k)
    np.testing.assert_allclose(ours, theirs[0], rtol=0, atol=1e-9)
    xy = np.asarray(
        jf.camera.unproject(K, ours, np.ones(len(ours)), distortion=k, distortion_model="fisheye")
    )
    np.testing.assert_allclose(xy[:, :2], points[:, :2] / points[:, 2:], rtol=1e-12, atol=1e-12)
    # OpenCV's undistortPoints iterates a fixed point that fails for rays beyond about 83
    # degrees with these coefficients (measured: 80 of these 5000, from 83.5 degrees on, off
    # by up to 873 px); below 80 degrees it converges, and there it equals ours.
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-15)
    angle = np.degrees(np.arctan2(np.linalg.norm(points[:, :2], axis=1), points[:, 2]))
    within = angle < 80
    undistorted = cv2.fisheye.undistortPoints(ours[None, within], K, k, criteria=criteria)[0]
    # In pixels: normalised coordinates times the focal length.
    np.testing.assert_allclose(380 * xy[within, :2], 380 * undistorted, rtol=0, atol=1e-9)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
@pytest.mark.parametrize(
    "model, coefficients",
    [
        ("fisheye", [0.05, -0.01, 2e-3, -1e-4]),
        ("fov", [0.9]),
        ("division", [-0.15]),
        ("eucm", [0.6, 1.1]),
        ("thin_prism_fisheye", [0.05, -0.01, 1e-3, -2e-3, 2e-3, -1e-4, 1e-3, -5e-4]),
        (
            "rad_tan_thin_prism_fisheye",
            [0.05, -0.01, 2e-3, -1e-4, 1e-5, -1e-6, 1e-3, -2e-3] + [3e-3, -1e-3, 2e-3, 5e-4],
        ),
    ],
)
def test_undistort_converges_with_finite_gradients(model, coefficients, dtype):
    """Newton's undistortion reaches the dtype's precision in float32 and float64, at the
    image centre exactly (r = 0) too; gradients of distort and undistort by autodiff are
    finite and equal central differences (float64)."""
    rng = np.random.default_rng(2)
    xy = np.concatenate([np.zeros((1, 2)), rng.uniform(-1.5, 1.5, (200, 2))]).astype(dtype)
    c = np.asarray(coefficients, dtype)
    distorted = jf.camera.distort(xy, c, distortion_model=model)
    assert distorted.dtype == dtype
    back = np.asarray(jf.camera.undistort(distorted, c, distortion_model=model))
    tolerance = 1e-12 if dtype == np.float64 else 2e-5
    np.testing.assert_allclose(back, xy, rtol=0, atol=tolerance)

    def loss(xy, c):
        d = jf.camera.distort(xy, c, distortion_model=model)
        return jnp.sum(d**2) + jnp.sum(jf.camera.undistort(d * 0.9, c, distortion_model=model))

    g_xy, g_c = jax.grad(loss, argnums=(0, 1))(jnp.asarray(xy[:5]), jnp.asarray(c))
    assert np.isfinite(g_xy).all() and np.isfinite(g_c).all()
    if dtype == np.float64:
        h = 1e-6
        for i in range(len(c)):
            e = np.zeros_like(c)
            e[i] = h
            numeric = (loss(xy[:5], c + e) - loss(xy[:5], c - e)) / (2 * h)
            np.testing.assert_allclose(float(g_c[i]), float(numeric), rtol=1e-6, atol=1e-7)
        e = np.zeros_like(xy[:5])
        e[3, 1] = h
        numeric = (loss(xy[:5] + e, c) - loss(xy[:5] - e, c)) / (2 * h)
        np.testing.assert_allclose(float(g_xy[3, 1]), float(numeric), rtol=1e-6, atol=1e-7)


def test_refine_with_a_fisheye_reaches_colmaps_optimum():
    """`pose.refine` with OPENCV_FISHEYE: COLMAP's `refine_absolute_pose` (least squares:
    `loss_function_scale=1e6`) started at our optimum stays there, and our cost is no higher
    than that of COLMAP's own result from the same start."""
    rng = np.random.default_rng(3)
    colmap, K, k, model = _camera("OPENCV_FISHEYE")
    T_true = np.asarray(jf.se3.exp(np.array([0.1, -0.2, 0.3, 0.1, 0.2, -0.1])))
    points_cam = _rays(rng, 150, 80.0)
    points = np.asarray(jf.apply(np.linalg.inv(T_true), points_cam))
    pixels = np.array(jf.camera.project(K, points_cam, distortion=k, distortion_model=model))
    pixels += rng.normal(size=pixels.shape)
    T0 = T_true @ np.asarray(jf.se3.exp(0.05 * rng.normal(size=6)))
    result = jf.pose.refine(
        K, T0, points, pixels, distortion=k, distortion_model=model, step_tolerance=1e-14
    )
    assert bool(result.ok)
    ours = np.asarray(result.T_cam_world)
    options = pycolmap.AbsolutePoseRefinementOptions()
    options.refine_focal_length = False
    options.refine_extra_params = False
    options.loss_function_scale = 1e6
    options.gradient_tolerance = 1e-14
    mask = np.ones(len(points), bool)

    def colmap_refine(T):
        refined = pycolmap.refine_absolute_pose(
            pycolmap.Rigid3d(T[:3]), pixels + 0.5, points, mask, colmap, options
        )
        return np.vstack([refined["cam_from_world"].matrix(), [0.0, 0.0, 0.0, 1.0]])

    np.testing.assert_allclose(colmap_refine(ours), ours, atol=1e-9)

    def cost(T):
        r, _ = jf.camera.reprojection_residuals(
            K, T, points, pixels, distortion=k, distortion_model=model
        )
        return 0.5 * float(np.sum(np.asarray(r) ** 2))

    assert cost(ours) <= cost(colmap_refine(T0)) * (1 + 1e-12)
    np.testing.assert_allclose(float(result.cost), cost(ours), rtol=1e-10)


def test_colmap_cameras_convert_both_ways_and_bad_input():
    for model in (
        "OPENCV_FISHEYE",
        "FOV",
        "DIVISION",
        "EUCM",
        "THIN_PRISM_FISHEYE",
        "RAD_TAN_THIN_PRISM_FISHEYE",
    ):
        _, K, d, distortion_model = _camera(model)
        back = jf.convert.to_colmap_camera(
            K, WIDTH, HEIGHT, distortion=d, distortion_model=distortion_model
        )
        assert back.model == model
        assert back.params.tobytes() == np.asarray(CAMERAS[model]).tobytes()
    _, _, d, model = _camera("SIMPLE_RADIAL_FISHEYE")
    assert model == "fisheye" and d.tolist() == [0.04, 0.0, 0.0, 0.0]
    with pytest.raises(ValueError, match=r"'fisheye' model must have shape \(\.\.\., 4\)"):
        jf.camera.project(np.eye(3), np.ones(3), distortion=np.zeros(5), distortion_model="fisheye")
    with pytest.raises(ValueError, match="distortion_model must be one of"):
        jf.camera.project(np.eye(3), np.ones(3), distortion_model="kb")
    with pytest.raises(ValueError, match=r"'fov' model must have shape \(\.\.\., 1\)"):
        jf.pose.refine(
            np.eye(3),
            np.eye(4),
            np.ones((4, 3)),
            np.ones((4, 2)),
            distortion=np.zeros(4),
            distortion_model="fov",
        )


def test_pnp_ransac_and_covariance_with_a_fisheye():
    """A wide fisheye scene with 40 % outliers: `pose.ransac` finds the inliers and the pose
    that `refine` reaches from the truth; `pose.pnp` on the inliers starts within reach; the
    covariance equals the one at that optimum computed through `camera.project` by autodiff."""
    rng = np.random.default_rng(4)
    _, K, k, model = _camera("OPENCV_FISHEYE")
    T_true = np.asarray(jf.se3.exp(np.array([0.3, -0.1, 0.2, 0.05, -0.1, 0.2])))
    n = 200
    points_cam = _rays(rng, n, 80.0)
    points = np.asarray(jf.apply(np.linalg.inv(T_true), points_cam))
    pixels = np.array(jf.camera.project(K, points_cam, distortion=k, distortion_model=model))
    pixels += 0.5 * rng.normal(size=pixels.shape)
    outliers = rng.random(n) < 0.4
    pixels[outliers] = rng.uniform([0, 0], [WIDTH, HEIGHT], (outliers.sum(), 2))
    result = jf.pose.ransac(
        K, points, pixels, key=jax.random.key(0), distortion=k, distortion_model=model
    )
    assert bool(result.ok), int(result.status)
    found = np.asarray(result.inliers)
    assert np.mean(found[~outliers]) > 0.97 and not np.any(found & outliers)
    best = jf.pose.refine(
        K, T_true, points, pixels, mask=~outliers, distortion=k, distortion_model=model
    )
    np.testing.assert_allclose(
        np.asarray(result.T_cam_world), np.asarray(best.T_cam_world), atol=1e-3
    )
    start = jf.pose.pnp(K, points, pixels, mask=~outliers, distortion=k, distortion_model=model)
    assert bool(start.ok)
    angle = np.linalg.norm(np.asarray(jf.so3.log(start.T_cam_world[:3, :3].T @ T_true[:3, :3])))
    assert angle < 0.02
    T = np.asarray(best.T_cam_world)
    Sigma = np.asarray(
        jf.pose.covariance(
            K,
            T,
            points,
            pixels,
            mask=~outliers,
            distortion=k,
            distortion_model=model,
            pixel_sigma=1.0,
        )
    )

    def residuals(delta):
        r, _ = jf.camera.reprojection_residuals(
            K,
            jf.se3.retract(T, delta),
            points[~outliers],
            pixels[~outliers],
            distortion=k,
            distortion_model=model,
        )
        return r.reshape(-1)

    J = np.asarray(jax.jacfwd(residuals)(jnp.zeros(6)))
    np.testing.assert_allclose(Sigma, np.linalg.inv(J.T @ J), rtol=1e-8, atol=1e-14)


def test_lsq_reprojection_with_a_fisheye_equals_refine():
    """One camera against fixed points through `lsq.reprojection(..., distortion_model=)`: the
    same optimum as `pose.refine` with the fisheye, and the same residual differentiated by
    autodiff (`lsq.factor`) instead of the analytic linearisation reaches it too."""
    rng = np.random.default_rng(5)
    _, K, k, model = _camera("OPENCV_FISHEYE")
    T_true = np.asarray(jf.se3.exp(np.array([0.1, 0.2, -0.1, 0.1, -0.05, 0.1])))
    points_cam = _rays(rng, 60, 80.0)
    points = np.asarray(jf.apply(np.linalg.inv(T_true), points_cam))
    pixels = np.array(jf.camera.project(K, points_cam, distortion=k, distortion_model=model))
    pixels += 0.5 * rng.normal(size=pixels.shape)
    T0 = T_true @ np.asarray(jf.se3.exp(0.02 * rng.normal(size=6)))
    rows = (np.zeros(60, np.int64), np.arange(60))
    f = jf.lsq.reprojection("T", "X", *rows, pixels, K, k, distortion_model=model)
    values = {"T": T0[None], "X": points}
    fixed = {"X": np.ones(60, bool)}
    result = jf.lsq.solve(values, [f], fixed=fixed, step_tolerance=1e-14)
    refined = jf.pose.refine(
        K, T0, points, pixels, distortion=k, distortion_model=model, step_tolerance=1e-14
    )
    np.testing.assert_allclose(
        np.asarray(result.values["T"][0]), np.asarray(refined.T_cam_world), atol=1e-9
    )
    autodiff = jf.lsq.factor(f.residual, ("T", "X"), rows, f.data)
    again = jf.lsq.solve(values, [autodiff], fixed=fixed, step_tolerance=1e-14)
    np.testing.assert_allclose(
        np.asarray(again.values["T"][0]), np.asarray(result.values["T"][0]), atol=1e-9
    )


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_equirectangular_equals_colmap(dtype):
    """`camera.equirectangular_project` equals COLMAP's EQUIRECTANGULAR `img_from_cam` (minus
    its half pixel) to 1e-9 px over the whole sphere, behind the camera too; unprojection
    gives the unit rays back and COLMAP's `cam_from_img` where it has one (in front)."""
    rng = np.random.default_rng(6)
    size = np.array([2048.0, 1024.0])
    colmap = pycolmap.Camera(model="EQUIRECTANGULAR", width=2048, height=1024, params=size)
    rays = rng.normal(size=(5000, 3))
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    points = rays * rng.uniform(0.1, 100, (5000, 1))
    ours = np.asarray(jf.camera.equirectangular_project(size.astype(dtype), points.astype(dtype)))
    assert ours.dtype == dtype
    theirs = colmap.img_from_cam(points) - 0.5
    np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-9 if dtype == np.float64 else 2e-3)
    back = np.asarray(jf.camera.equirectangular_unproject(size, theirs))
    np.testing.assert_allclose(back, rays, atol=1e-12)
    front = rays[:, 2] > 0.1
    colmap_xy = colmap.cam_from_img(theirs[front] + 0.5)
    np.testing.assert_allclose(back[front, :2] / back[front, 2:], colmap_xy, atol=1e-9)
    g = jax.jacfwd(jf.camera.equirectangular_project, argnums=1)(size, jnp.asarray(points[0]))
    assert np.isfinite(np.asarray(g)).all()
    with pytest.raises(ValueError, match=r"size must have shape \(\.\.\., 2\)"):
        jf.camera.equirectangular_project(np.ones(3), points)
