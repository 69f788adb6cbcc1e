"""Bundle adjustment: `lsq.reprojection`, `lsq.bal_reprojection`, the Schur-complement solver
and `lsq.colmap_problem`, against COLMAP's own Ceres bundle adjuster (pycolmap) on its
synthetic reconstructions, OpenCV's projection and a NumPy BAL camera."""

from __future__ import annotations

import dataclasses

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _colmap import ceres_adjust, synthetic_model
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

import jaxframes as jf
from jaxframes import _lsq, convert, io, lsq

pytestmark = pytest.mark.float64("compares optima with Ceres' float64 ones")


def _model(directory):
    return (
        io.read_colmap_cameras(directory / "cameras.txt"),
        io.read_colmap_images(directory / "images.txt"),
        io.read_colmap_points3D(directory / "points3D.txt"),
    )


def _fixed(problem, count=2):
    return {"poses": np.arange(len(problem.image_ids)) < count}


# Every lens model in one reconstruction: seven lens models of `camera.DISTORTION_MODELS`.
MIXED = (
    "PINHOLE",
    "OPENCV_FISHEYE",
    "FOV",
    "THIN_PRISM_FISHEYE",
    "RAD_TAN_THIN_PRISM_FISHEYE",
    "EUCM",
    "DIVISION",
    "FULL_OPENCV",
    "SIMPLE_RADIAL_FISHEYE",
    "SIMPLE_RADIAL",
)


@pytest.mark.parametrize(
    ("models", "refine_intrinsics"),
    (
        ((), False),
        ((), True),
        (("OPENCV_FISHEYE",), False),
        (("OPENCV_FISHEYE",), True),
        (("THIN_PRISM_FISHEYE",), True),
        (MIXED, False),
    ),
    ids=(
        "simple_radial",
        "simple_radial-intrinsics",
        "fisheye",
        "fisheye-intrinsics",
        "thin-prism-intrinsics",
        "mixed",
    ),
)
def test_colmap_bundle_adjustment_equals_ceres(tmp_path, models, refine_intrinsics):
    pycolmap = pytest.importorskip("pycolmap")
    # Wide-angle lenses over a wide field of view (about 100 degrees across), where their
    # higher coefficients are well determined.
    focal = 1280.0 if models in ((), ("SIMPLE_RADIAL",)) else 450.0
    reconstruction = synthetic_model(pycolmap, tmp_path, 10, 300, models=models, focal=focal)
    problem = lsq.colmap_problem(*_model(tmp_path), refine_intrinsics=refine_intrinsics)
    assert sum(f.indices[0].shape[0] for f in problem.factors) == 3000
    lenses = {convert.from_colmap_camera(c)[2] for c in problem.cameras.values()}
    assert len(problem.factors) == (1 if refine_intrinsics else len(lenses))
    summary = ceres_adjust(pycolmap, reconstruction, refine_intrinsics).ceres_summary
    assert summary.termination_type.name == "CONVERGENCE"
    result = lsq.solve(problem.values, problem.factors, fixed=_fixed(problem), eliminate="points")
    assert bool(result.ok)
    # Both costs are 1/2 sum |r|^2 in pixels; the fixed poses fix the gauge, so the optimum
    # itself is unique too; its flattest directions (a lens with eight refined coefficients)
    # leave it equal to about 1e-6 relative where the costs agree to 1e-12.
    np.testing.assert_allclose(float(result.cost), summary.final_cost, rtol=1e-9)
    cameras, images, points3D = problem.to_colmap(result.values)
    for i, point in points3D.items():
        np.testing.assert_allclose(point.xyz, reconstruction.points3D[i].xyz, rtol=1e-5, atol=1e-6)
    for i, image in images.items():
        T = reconstruction.image(i).cam_from_world().matrix()
        np.testing.assert_allclose(image.tvec, T[:, 3], rtol=1e-5, atol=1e-6)
        R = Rotation.from_quat(image.qvec[[1, 2, 3, 0]]).as_matrix()
        np.testing.assert_allclose(R, T[:, :3], atol=1e-7)
    # Focal length and the higher distortion terms trade off along directions of almost flat
    # cost, so the refined cameras are compared by what they do: their projections of the
    # points their images see, to 1e-4 px (the keypoint noise is 1 px).
    points = reconstruction.points3D
    for i, camera in cameras.items():
        reference = reconstruction.cameras[i]
        ours = pycolmap.Camera(
            model=camera.model, width=camera.width, height=camera.height, params=camera.params
        )
        for image in reconstruction.images.values():
            if image.camera_id == i:
                X = [points[p.point3D_id].xyz for p in image.points2D if p.has_point3D()]
                P = image.cam_from_world() * np.asarray(X)
                np.testing.assert_allclose(
                    ours.img_from_cam(P), reference.img_from_cam(P), rtol=0, atol=1e-4
                )
    if not refine_intrinsics:
        assert all(cameras[i] is problem.cameras[i] for i in cameras)
    # The adjusted model written as text reads back to the same problem.
    io.write_colmap_images(tmp_path / "images.txt", images)
    io.write_colmap_points3D(tmp_path / "points3D.txt", points3D)
    io.write_colmap_cameras(tmp_path / "cameras.txt", cameras)
    again = lsq.colmap_problem(*_model(tmp_path), refine_intrinsics=refine_intrinsics)
    for name, value in again.values.items():
        np.testing.assert_allclose(value, result.values[name], atol=1e-12)


@pytest.fixture(scope="module")
def small_model(tmp_path_factory):
    pycolmap = pytest.importorskip("pycolmap")
    directory = tmp_path_factory.mktemp("model")
    synthetic_model(pycolmap, directory, images=4, points=40, seed=1)
    return _model(directory)


def test_schur_steps_equal_the_sparse_cholesky(small_model):
    problem = lsq.colmap_problem(*small_model, refine_intrinsics=True)
    fixed = _fixed(problem)
    schur = lsq.solve(problem.values, problem.factors, fixed=fixed, eliminate="points")
    cholesky = lsq.solve(problem.values, problem.factors, fixed=fixed, linear_solver="cholesky")
    assert int(schur.iterations) == int(cholesky.iterations)
    np.testing.assert_allclose(schur.cost_history, cholesky.cost_history, rtol=1e-10)
    for name in problem.values:
        np.testing.assert_allclose(schur.values[name], cholesky.values[name], atol=1e-9)
    # The fixed poses do not move.
    np.testing.assert_array_equal(schur.values["poses"][:2], problem.values["poses"][:2])


def test_implicit_schur_equals_the_dense_one(small_model, monkeypatch):
    problem = lsq.colmap_problem(*small_model, refine_intrinsics=True)
    fixed = _fixed(problem)
    dense = lsq.solve(problem.values, problem.factors, fixed=fixed, eliminate="points")
    # "auto" takes the conjugate gradients once the dense systems exceed their limit.
    monkeypatch.setattr(_lsq, "_SCHUR_LIMIT", 100)
    implicit = lsq.solve(problem.values, problem.factors, fixed=fixed, eliminate="points")
    assert bool(implicit.ok) and int(implicit.linear_iterations) > 0
    assert int(dense.linear_iterations) == 0
    np.testing.assert_allclose(float(implicit.cost), float(dense.cost), rtol=1e-12)
    for name in problem.values:
        np.testing.assert_allclose(implicit.values[name], dense.values[name], atol=1e-7)


def test_reprojection_equals_opencv():
    rng = np.random.default_rng(0)
    m = 20
    rvec, tvec = rng.normal(size=(3, 3)) * 0.3, rng.normal(size=(3, 3)) * 0.2
    T = np.tile(np.eye(4), (3, 1, 1))
    T[:, :3, :3] = Rotation.from_rotvec(rvec).as_matrix()
    T[:, :3, 3] = tvec
    X = rng.normal(size=(m, 3)) * 0.5 + [0, 0, 4]
    rows = rng.integers(0, 3, m)
    K = np.array([[800.0, 0, 320], [0, 780, 240], [0, 0, 1]])
    distortion = np.array([0.1, -0.05, 0.001, 0.002, 0.01])
    uv = rng.normal(size=(m, 2))
    f = lsq.reprojection("poses", "points", rows, np.arange(m), uv, K, distortion)
    r = jax.vmap(f.residual)(jnp.asarray(T[rows]), jnp.asarray(X), f.data)
    for k in range(m):
        expected, _ = cv2.projectPoints(X[k], rvec[rows[k]], tvec[rows[k]], K, distortion)
        np.testing.assert_allclose(r[k], expected.reshape(2) - uv[k], atol=1e-9)


def _bal_numpy(cameras, X, uv):
    """BAL's residuals in NumPy and SciPy, one per row of the arguments."""
    P = Rotation.from_rotvec(cameras[:, :3]).apply(X) + cameras[:, 3:6]
    p = -P[:, :2] / P[:, 2:]
    n2 = np.sum(p * p, axis=1, keepdims=True)
    scale = cameras[:, 6:7] * (1 + cameras[:, 7:8] * n2 + cameras[:, 8:9] * n2**2)
    return scale * p - uv


@pytest.mark.parametrize("dtype", (np.float32, np.float64))
@pytest.mark.parametrize("coefficients", (0, 4, 8))
def test_reprojection_jacobians_equal_autodiff(dtype, coefficients):
    rng = np.random.default_rng(coefficients)
    n, p, m = 3, 10, 24
    T = np.asarray(jf.se3.exp(jnp.asarray(rng.normal(size=(n, 6)) * 0.3))).astype(dtype)
    X = (rng.normal(size=(p, 3)) * 0.5 + [0, 0, 4]).astype(dtype)
    rows = (rng.integers(0, n, m), rng.integers(0, p, m))
    K = np.array([[800.0, 0.5, 320], [0, 780, 240], [0, 0, 1]], dtype)
    distortion = (rng.normal(size=coefficients) * 0.05).astype(dtype) if coefficients else None
    uv = rng.normal(size=(m, 2)).astype(dtype)
    analytic = lsq.reprojection("poses", "points", *rows, uv, K, distortion)
    assert analytic.linearise is not None
    autodiff = lsq.factor(_lsq._reprojection_residual, ("poses", "points"), rows, analytic.data)
    values = {"poses": jnp.asarray(T), "points": jnp.asarray(X)}
    layout = _lsq._layout(values)
    free = jnp.ones((layout.size,), dtype)
    (a, _), (b, _) = (_lsq._linearise_group(f, layout, values, free) for f in (analytic, autodiff))
    scale = np.abs(np.asarray(b.J)).max()
    tolerance = 1e-12 if dtype == np.float64 else 1e-5
    np.testing.assert_allclose(a.r, b.r, atol=tolerance * 1e3)
    np.testing.assert_allclose(a.J, b.J, atol=tolerance * scale)


def test_refined_intrinsics_jacobians_equal_autodiff(small_model):
    problem = lsq.colmap_problem(*small_model, refine_intrinsics=True)
    (analytic,) = problem.factors
    autodiff = dataclasses.replace(analytic, linearise=None)
    values = {name: jnp.asarray(v) for name, v in problem.values.items()}
    layout = _lsq._layout(values)
    free = jnp.ones((layout.size,), jnp.float64)
    (a, _), (b, _) = (_lsq._linearise_group(f, layout, values, free) for f in (analytic, autodiff))
    np.testing.assert_allclose(a.r, b.r, atol=1e-9)
    np.testing.assert_allclose(a.J, b.J, rtol=1e-10, atol=1e-9 * np.abs(np.asarray(b.J)).max())
    # Equal problems are equal factors: one compiled solve serves both.
    again = lsq.colmap_problem(*small_model, refine_intrinsics=True).factors[0]
    assert again.linearise == analytic.linearise and again.residual == analytic.residual


def test_bal_camera_equals_numpy():
    rng = np.random.default_rng(1)
    m = 16
    cameras = np.concatenate(
        [rng.normal(size=(m, 3)) * 0.5, rng.normal(size=(m, 3)), [[500.0, -0.1, 0.02]] * m], 1
    )
    X = rng.normal(size=(m, 3)) + [0, 0, -5]  # BAL's cameras look down -z
    uv = rng.normal(size=(m, 2))
    f = lsq.bal_reprojection("cameras", "points", np.arange(m), np.arange(m), uv)
    r = jax.vmap(f.residual)(jnp.asarray(cameras), jnp.asarray(X), f.data)
    np.testing.assert_allclose(r, _bal_numpy(cameras, X, uv), rtol=1e-12, atol=1e-9)


def test_bal_file_solves_to_scipys_optimum(tmp_path):
    rng = np.random.default_rng(2)
    n, p = 4, 25
    cameras = np.concatenate(
        [rng.normal(size=(n, 3)) * 0.1, rng.normal(size=(n, 3)) * 0.3 + [0, 0, -6]], 1
    )
    cameras = np.concatenate([cameras, [[500.0, -0.05, 0.01]] * n], 1)
    X = rng.uniform(-1, 1, size=(p, 3))
    camera_index, point_index = (a.ravel() for a in np.meshgrid(np.arange(n), np.arange(p)))
    uv = _bal_numpy(cameras[camera_index], X[point_index], 0) + rng.normal(size=(n * p, 2))
    start = io.BALProblem(
        cameras + rng.normal(size=cameras.shape) * ([0.01] * 3 + [0.05] * 3 + [5, 0.01, 0.001]),
        X + rng.normal(size=X.shape) * 0.05,
        camera_index,
        point_index,
        uv,
    )
    io.write_bal(tmp_path / "problem.txt", start)
    bal = io.read_bal(tmp_path / "problem.txt")
    factors = [
        lsq.bal_reprojection(
            "cameras", "points", bal.camera_index, bal.point_index, bal.observations
        )
    ]
    values = {"cameras": bal.cameras, "points": bal.points}
    result = lsq.solve(values, factors, eliminate="points", cost_tolerance=1e-15)
    assert bool(result.ok)

    def residuals(x):
        c, q = x[: 9 * n].reshape(n, 9), x[9 * n :].reshape(p, 3)
        return _bal_numpy(c[bal.camera_index], q[bal.point_index], bal.observations).ravel()

    x0 = np.concatenate([bal.cameras.ravel(), bal.points.ravel()])
    scipy = least_squares(residuals, x0, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15)
    # The optimum is a 7-dimensional family (a similarity of the scene); its cost is unique.
    np.testing.assert_allclose(float(result.cost), scipy.cost, rtol=1e-9)
    assert float(result.cost) < 0.5 * np.sum(residuals(x0) ** 2) / 10


def test_bundle_adjustment_rejects_bad_input(small_model):
    cameras, images, points3D = small_model
    problem = lsq.colmap_problem(cameras, images, points3D)
    values, factors = problem.values, problem.factors
    with pytest.raises(ValueError, match=r"eliminate= one of \['points', 'poses'\], got 'pts'"):
        lsq.solve(values, factors, eliminate="pts")
    with pytest.raises(ValueError, match=r"needs eliminate= one of"):
        lsq.solve(values, factors, linear_solver="schur")
    with pytest.raises(ValueError, match=r"eliminate= is for linear_solver='schur' or 'schur_"):
        lsq.solve(values, factors, linear_solver="pcg", eliminate="points")
    pair = lsq.factor(lambda a, b, _: a - b, ("points", "points"), ([0], [1]))
    with pytest.raises(ValueError, match=r"factors\[1\] reads 2 variables of 'points'"):
        lsq.solve(values, (*factors, pair), eliminate="points")
    many = {"poses": np.tile(np.eye(4), (1700, 1, 1)), "points": values["points"]}
    unread = {"poses": np.arange(1700) >= len(values["poses"])}
    with pytest.raises(ValueError, match=r"reduced system \(10200 unknowns\).*use 'schur_pcg'"):
        lsq.solve(many, factors, fixed=unread, linear_solver="schur", eliminate="points")
    with pytest.raises(ValueError, match=r"observations must have shape \(m, 2\)"):
        lsq.reprojection("poses", "points", [0], [0], np.zeros((1, 3)), np.eye(3))
    with pytest.raises(ValueError, match=r"K must have shape \(3, 3\) or \(1, 3, 3\)"):
        lsq.reprojection("poses", "points", [0], [0], np.zeros((1, 2)), np.eye(4))
    with pytest.raises(ValueError, match=r"distortion must have shape \(k,\) or \(1, k\)"):
        lsq.reprojection("poses", "points", [0], [0], np.zeros((1, 2)), np.eye(3), np.zeros(3))
    # A point no keypoint observes stays out of the problem, and as it was in the model.
    lonely = io.ColmapPoint3D(10**6, np.ones(3), np.zeros(3, np.int64), 0.0, *[np.zeros(0)] * 2)
    more = lsq.colmap_problem(cameras, images, {**points3D, lonely.point3D_id: lonely})
    np.testing.assert_array_equal(more.point3D_ids, problem.point3D_ids)
    assert more.to_colmap(more.values)[2][lonely.point3D_id] is lonely
    # The model's own consistency.
    first = next(iter(points3D.values()))
    wrong = dict(points3D)
    wrong[first.point3D_id] = io.ColmapPoint3D(
        first.point3D_id, first.xyz, first.rgb, 0.0, first.image_ids, first.point2D_idxs + 1
    )
    with pytest.raises(ValueError, match=rf"point {first.point3D_id}: keypoint"):
        lsq.colmap_problem(cameras, images, wrong)
    sphere = dict(cameras)
    camera = next(iter(cameras.values()))
    sphere[camera.camera_id] = io.ColmapCamera(
        camera.camera_id, "EQUIRECTANGULAR", 640, 480, np.array([640.0, 480.0])
    )
    with pytest.raises(ValueError, match=r"COLMAP model EQUIRECTANGULAR is not supported"):
        lsq.colmap_problem(sphere, images, points3D)
    pinhole = dict(cameras)
    pinhole[camera.camera_id] = io.ColmapCamera(camera.camera_id, "PINHOLE", 640, 480, np.ones(4))
    with pytest.raises(ValueError, match=r"share one model, got \['PINHOLE', 'SIMPLE_RADIAL'\]"):
        lsq.colmap_problem(pinhole, images, points3D, refine_intrinsics=True)


@pytest.mark.parametrize(
    "solver", ({"linear_solver": "cholesky"}, {"eliminate": "points"}), ids=("cholesky", "schur")
)
def test_gradients_of_a_bundle_adjustment_equal_central_differences(small_model, solver):
    """`jax.grad` of a loss of the optimised points and poses with respect to the keypoints
    and the cameras' intrinsic matrices (implicit differentiation, its adjoint system solved
    by the sparse Cholesky or by the Schur complement of the exact Hessian; two poses fixed)
    equals central differences of re-solved problems along random directions, relative to
    |gradient| |direction|."""
    problem = lsq.colmap_problem(*small_model)
    (f,) = problem.factors
    uv, K, distortion = f.data
    fixed = _fixed(problem)
    rng = np.random.default_rng(5)
    W_points = rng.normal(size=problem.values["points"].shape)
    W_poses = rng.normal(size=problem.values["poses"].shape)
    tight = dict(cost_tolerance=1e-15, step_tolerance=1e-14, gradient_tolerance=1e-14)

    def objective(uv_, K_):
        g = lsq.reprojection("poses", "points", *f.indices, uv_, K_, distortion)
        result = lsq.solve(problem.values, [g], fixed=fixed, **solver, **tight)
        values = result.values
        return jnp.sum(W_points * values["points"]) + jnp.sum(W_poses * values["poses"])

    gradient = jax.jit(jax.grad(objective, argnums=(0, 1)))
    value = jax.jit(objective)
    grad_uv, grad_K = gradient(uv, K)
    assert np.all(np.isfinite(grad_uv)) and np.all(np.isfinite(grad_K))
    h = 1e-4
    d_uv = rng.normal(size=uv.shape)
    d_K = np.zeros(K.shape)
    d_K[:, [0, 1, 0, 1], [0, 1, 2, 2]] = rng.normal(size=(4,)) * [10, 10, 1, 1]  # f, c
    for grad, direction, at in ((grad_uv, d_uv, 0), (grad_K, d_K, 1)):
        args = [[uv, K], [uv, K]]
        args[0][at] = args[0][at] + h * direction
        args[1][at] = args[1][at] - h * direction
        by_differences = (value(*args[0]) - value(*args[1])) / (2 * h)
        error = abs(np.sum(np.asarray(grad) * direction) - by_differences)
        assert error <= 1e-5 * np.linalg.norm(grad) * np.linalg.norm(direction), (at, error)
