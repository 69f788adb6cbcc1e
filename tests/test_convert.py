"""Tests of `jaxframes.convert` against the peer libraries installed here (SciPy, OpenCV,
jaxlie: their versions are printed in pytest's header, see conftest.py) and, for COLMAP, NeRF
and PyTorch3D, against their documented formulas written out in NumPy."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy
from _samples import assert_close, rigid_frames
from scipy.spatial.transform import Rotation

import jaxframes.convert as cv

cv2 = pytest.importorskip("cv2")
jaxlie = pytest.importorskip("jaxlie")

# The conversions between arrays are JAX functions in their input's dtype (float32 under JAX's
# defaults); these tests compare them in float64, test_round_trips_float64_and_float32 in both.
IN_FLOAT64 = "compares a JAX conversion of float64 arrays with its reference at 1e-12"


@pytest.fixture(scope="module")
def frames():
    rng = np.random.default_rng(0)
    T = rigid_frames(rng, 200)
    # The delicate rotations too: identity, tiny, half-turns.
    T[0, :3, :3] = np.eye(3)
    T[1, :3, :3] = Rotation.from_rotvec([1e-9, 0, 0]).as_matrix()
    T[2, :3, :3] = Rotation.from_rotvec([np.pi, 0, 0]).as_matrix()
    T[3, :3, :3] = Rotation.from_rotvec(np.pi * np.array([0.6, 0.8, 0.0])).as_matrix()
    return T


@pytest.mark.float64(IN_FLOAT64)
def test_opencv_rvec_tvec_vs_rodrigues(frames):
    rvec, tvec = (np.asarray(a) for a in cv.to_opencv_rvec_tvec(frames))
    for T, r, t in zip(frames, rvec, tvec, strict=True):
        R_cv, _ = cv2.Rodrigues(r)
        assert_close(R_cv, T[:3, :3], atol=1e-12)
        r_cv, _ = cv2.Rodrigues(T[:3, :3])
        # Same rotation vector except at a half-turn, where +-axis are the same rotation, and
        # for the 1e-9 rad rotation, which OpenCV's Rodrigues returns as exactly 0 (ours gives
        # 1e-9; the matrix comparison above covers it).
        if 1e-6 < np.linalg.norm(r_cv) < np.pi - 1e-6:
            assert_close(r, r_cv[:, 0], atol=1e-12)
        assert_close(t, T[:3, 3], atol=0)
    back = np.asarray(cv.from_opencv_rvec_tvec(rvec[..., None], tvec[..., None]))  # (3, 1) too
    assert_close(back, frames, atol=1e-12)
    # A point projected by OpenCV with rvec/tvec equals our world -> camera transform.
    p = np.array([[0.3, -0.2, 5.0]])
    K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
    for T, r, t in zip(frames[4:10], rvec[4:10], tvec[4:10], strict=True):
        uv, _ = cv2.projectPoints(p, r, t, K, None)
        q = T[:3, :3] @ p[0] + T[:3, 3]
        if q[2] > 0:
            assert_close(uv[0, 0], (K @ q)[:2] / q[2], atol=1e-9)


@pytest.mark.float64(IN_FLOAT64)
def test_colmap_qvec_tvec(frames):
    qvec, tvec = (np.asarray(a) for a in cv.to_colmap_qvec_tvec(frames))
    assert np.all(qvec[:, 0] >= 0)
    # COLMAP's qvec2rotmat (its documented formula), written out.
    w, x, y, z = qvec.T
    R = np.stack(
        [
            np.stack([1 - 2 * y**2 - 2 * z**2, 2 * x * y - 2 * w * z, 2 * z * x + 2 * w * y], -1),
            np.stack([2 * x * y + 2 * w * z, 1 - 2 * x**2 - 2 * z**2, 2 * y * z - 2 * w * x], -1),
            np.stack([2 * z * x - 2 * w * y, 2 * y * z + 2 * w * x, 1 - 2 * x**2 - 2 * y**2], -1),
        ],
        -2,
    )
    assert_close(R, frames[:, :3, :3], atol=1e-12)
    assert_close(np.asarray(cv.from_colmap_qvec_tvec(qvec, tvec)), frames, atol=1e-12)
    # SciPy agrees on the quaternion (xyzw there), up to sign.
    q_sp = Rotation.from_matrix(frames[:, :3, :3]).as_quat()[:, [3, 0, 1, 2]]
    q_sp *= np.sign(q_sp[:, :1] + (q_sp[:, :1] == 0))
    assert_close(np.abs(qvec), np.abs(q_sp), atol=1e-12)


@pytest.mark.parametrize(
    ("model", "params", "distortion"),
    [
        ("SIMPLE_PINHOLE", [500.0, 320.5, 240.5], None),
        ("PINHOLE", [500.0, 510.0, 320.5, 240.5], None),
        ("SIMPLE_RADIAL", [500.0, 320.5, 240.5, -0.1], [-0.1, 0, 0, 0]),
        ("RADIAL", [500.0, 320.5, 240.5, -0.1, 0.02], [-0.1, 0.02, 0, 0]),
        (
            "OPENCV",
            [500.0, 510.0, 320.5, 240.5, -0.1, 0.02, 1e-3, -2e-3],
            [-0.1, 0.02, 1e-3, -2e-3],
        ),
        (
            "FULL_OPENCV",
            [500.0, 510.0, 320.5, 240.5, -0.1, 0.02, 1e-3, -2e-3, 1e-3, 0.01, 2e-3, 1e-4],
            [-0.1, 0.02, 1e-3, -2e-3, 1e-3, 0.01, 2e-3, 1e-4],
        ),
    ],
)
def test_colmap_camera_moves_the_principal_point_half_a_pixel(model, params, distortion):
    from jaxframes.io import ColmapCamera

    single_focal = model in ("SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL")
    fx, fy = (params[0], params[0]) if single_focal else (params[0], params[1])
    cx, cy = params[1:3] if single_focal else params[2:4]
    K, d, distortion_model = cv.from_colmap_camera(
        ColmapCamera(1, model, 640, 480, np.asarray(params))
    )
    assert distortion_model == "opencv"
    # COLMAP puts pixel centres at +0.5, so OpenCV's principal point is 0.5 smaller.
    assert_close(K, [[fx, 0, cx - 0.5], [0, fy, cy - 0.5], [0, 0, 1]], atol=0)
    if distortion is None:
        assert d is None
    else:
        assert_close(d, distortion, atol=0)
    # A point through OpenCV with the converted camera lands 0.5 px from COLMAP's pixel
    # `u = f x + c` (normalised coordinates (0.15, -0.1), distorted by OpenCV's model).
    p, coefficients = np.array([[0.3, -0.2, 2.0]]), np.asarray([] if d is None else d)
    pixel, _ = cv2.projectPoints(p, np.zeros(3), np.zeros(3), np.asarray(K), coefficients)
    xy_distorted, _ = cv2.projectPoints(p, np.zeros(3), np.zeros(3), np.eye(3), coefficients)
    colmap = np.asarray([fx, fy]) * xy_distorted.reshape(2) + [cx, cy]
    assert_close(pixel.reshape(2), colmap - 0.5, atol=1e-12)
    K_back, d_back, _ = cv.from_colmap_camera(cv.to_colmap_camera(K, 640, 480, distortion=d))
    assert_close(K_back, K, atol=1e-12)
    if d is not None:
        assert_close(d_back[: len(d)], d, atol=0)


def test_colmap_camera_errors():
    from jaxframes.io import ColmapCamera

    camera = ColmapCamera(7, "EQUIRECTANGULAR", 640, 480, np.array([640.0, 480.0]))
    with pytest.raises(ValueError, match=r"camera 7: COLMAP model EQUIRECTANGULAR is not"):
        cv.from_colmap_camera(camera)
    short = ColmapCamera(8, "OPENCV", 640, 480, np.ones(7))
    with pytest.raises(ValueError, match=r"OPENCV has parameters fx, fy, cx, cy, k1, k2, p1, p2"):
        cv.from_colmap_camera(short)
    with pytest.raises(ValueError, match=r"no skew, K\[0, 1\] = 0.5"):
        cv.to_colmap_camera([[500, 0.5, 320], [0, 500, 240], [0, 0, 1]], 640, 480)
    with pytest.raises(ValueError, match=r"distortion of the 'opencv' model must have shape"):
        cv.to_colmap_camera(np.eye(3), 640, 480, distortion=np.zeros(3))
    with pytest.raises(ValueError, match=r"'fisheye' model must have shape \(\.\.\., 4\)"):
        cv.to_colmap_camera(np.eye(3), 640, 480, distortion=np.zeros(5), distortion_model="fisheye")


@pytest.mark.float64(IN_FLOAT64)
def test_nerf_transform_matrix(frames):
    T_world_cam = frames
    M = np.asarray(cv.to_nerf_transform_matrix(T_world_cam))
    # The documented relation: OpenGL camera axes = OpenCV axes with y and z negated.
    assert_close(M, T_world_cam @ np.diag([1.0, -1.0, -1.0, 1.0]), atol=0)
    assert_close(np.asarray(cv.from_nerf_transform_matrix(M)), T_world_cam, atol=0)
    # A NeRF camera looks down its -z axis: a point 1 m ahead of it is at -z in GL coordinates.
    ahead = T_world_cam[5, :3, :3] @ np.array([0.0, 0.0, 1.0]) + T_world_cam[5, :3, 3]
    p_gl = np.linalg.inv(M[5]) @ np.append(ahead, 1)
    assert_close(p_gl[:3], [0.0, 0.0, -1.0], atol=1e-12)


@pytest.mark.float64(IN_FLOAT64)
def test_pytorch3d_R_T(frames):
    R, T = (np.asarray(a) for a in cv.to_pytorch3d_R_T(frames))
    rng = np.random.default_rng(1)
    X = rng.normal(size=(200, 7, 3))
    # PyTorch3D: X_cam = X_world @ R + T in its camera (+X left, +Y up, +Z forward).
    X_p3d = np.einsum("bni,bij->bnj", X, R) + T[:, None, :]
    X_cv = np.einsum("bij,bnj->bni", frames[:, :3, :3], X) + frames[:, None, :3, 3]
    assert_close(X_p3d, X_cv * np.array([-1.0, -1.0, 1.0]), atol=1e-12)
    assert_close(np.asarray(cv.from_pytorch3d_R_T(R, T)), frames, atol=1e-12)


@pytest.mark.float64(IN_FLOAT64)
def test_jaxlie_wxyz_xyz(frames):
    params = np.asarray(cv.to_jaxlie_wxyz_xyz(frames))
    for T, p in zip(frames, params, strict=True):
        assert_close(np.asarray(jaxlie.SE3(wxyz_xyz=p).as_matrix()), T, atol=1e-12)
    theirs = jaxlie.SE3.from_matrix(frames)
    assert_close(np.asarray(cv.from_jaxlie_wxyz_xyz(theirs)), frames, atol=1e-12)
    assert_close(np.asarray(cv.from_jaxlie_wxyz_xyz(params)), frames, atol=1e-12)


def test_scipy_rotation(frames):
    R = frames[:, :3, :3]
    rotation = cv.to_scipy_rotation(R)
    assert len(rotation) == 200
    assert_close(rotation.as_matrix(), R, atol=1e-15)
    # Host conversions: float64 NumPy whatever jax_enable_x64 says, SciPy's bits kept.
    matrices = cv.from_scipy_rotation(Rotation.from_matrix(R))
    assert isinstance(matrices, np.ndarray) and matrices.dtype == np.float64
    assert matrices.tobytes() == Rotation.from_matrix(R).as_matrix().tobytes()
    single = cv.from_scipy_rotation(Rotation.from_rotvec([0.1, 0.2, 0.3]))
    assert single.shape == (3, 3) and single.dtype == np.float64
    assert cv.from_scipy_rotation(rotation, dtype=np.float32).dtype == np.float32
    # A float32 (or JAX) input goes to SciPy widened to float64.
    R32 = jnp.asarray(R, dtype=jnp.float32)
    expected = Rotation.from_matrix(np.asarray(R32, dtype=np.float64)).as_matrix()
    assert cv.to_scipy_rotation(R32).as_matrix().tobytes() == expected.tobytes()
    with pytest.raises(TypeError, match="Rotation"):
        cv.from_scipy_rotation(R)
    with pytest.raises(TypeError, match="R must have a real floating or integer dtype"):
        cv.to_scipy_rotation(np.eye(3, dtype=bool))
    with pytest.raises(ValueError, match=r"R must have shape \(\.\.\., 3, 3\), got \(3, 4\)"):
        cv.to_scipy_rotation(np.zeros((3, 4)))


@pytest.mark.skipif(
    np.lib.NumpyVersion(scipy.__version__) < "1.14.0", reason="N-d Rotation needs SciPy >= 1.14"
)
def test_scipy_rotation_keeps_batch_axes(frames):
    R = frames[:24, :3, :3].reshape(2, 3, 4, 3, 3)
    rotation = cv.to_scipy_rotation(R)
    assert rotation.shape == (2, 3, 4)
    assert rotation.as_matrix().tobytes() == Rotation.from_matrix(R).as_matrix().tobytes()
    back = cv.from_scipy_rotation(rotation)
    assert back.shape == (2, 3, 4, 3, 3) and back.dtype == np.float64
    assert_close(back, R, atol=1e-15)
    # Single rotations stay single.
    assert cv.to_scipy_rotation(R[0, 0, 0]).single


@pytest.mark.parametrize(
    ("dtype", "atol"),
    [pytest.param(np.float64, 1e-12, marks=pytest.mark.float64(IN_FLOAT64)), (np.float32, 2e-6)],
)
def test_round_trips_float64_and_float32(frames, dtype, atol):
    T = frames.astype(dtype)
    pairs = [
        (cv.from_opencv_rvec_tvec, cv.to_opencv_rvec_tvec),
        (cv.from_colmap_qvec_tvec, cv.to_colmap_qvec_tvec),
        (cv.from_pytorch3d_R_T, cv.to_pytorch3d_R_T),
    ]
    for forward, backward in pairs:
        out = jax.jit(lambda T, f=forward, b=backward: f(*b(T)))(T)
        assert out.dtype == dtype
        assert_close(np.asarray(out), T, atol=atol * 10, err_msg=forward.__name__)
    assert_close(np.asarray(cv.from_jaxlie_wxyz_xyz(cv.to_jaxlie_wxyz_xyz(T))), T, atol * 10)
    M = cv.from_nerf_transform_matrix(cv.to_nerf_transform_matrix(T))
    assert_close(np.asarray(M), T, atol=0)


def test_gradients_are_finite(frames):
    def f(T):
        r, t = cv.to_opencv_rvec_tvec(T)
        q, _ = cv.to_colmap_qvec_tvec(T)
        return (r**2).sum() + t.sum() + q.sum()

    g = jax.grad(f)(frames[:4])
    assert np.all(np.isfinite(np.asarray(g)))


def test_bad_input_names_the_argument():
    with pytest.raises(ValueError, match=r"rvec.*\(2,\)"):
        cv.from_opencv_rvec_tvec(np.zeros(2), np.zeros(3))
    with pytest.raises(ValueError, match=r"qvec.*\(3,\)"):
        cv.from_colmap_qvec_tvec(np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match="wxyz_xyz"):
        cv.from_jaxlie_wxyz_xyz(np.zeros(6))
    with pytest.raises(ValueError, match="transform_matrix"):
        cv.from_nerf_transform_matrix(np.eye(3))
    with pytest.raises(TypeError, match="T_cam_world"):
        cv.to_pytorch3d_R_T(np.eye(4, dtype=bool))
