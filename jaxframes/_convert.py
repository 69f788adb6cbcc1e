"""Explicit conversions to and from the pose conventions of other libraries and formats.

Each name says the direction and the convention. jaxframes' own convention: `T_a_b` maps
column vectors in frame `b` to frame `a`; cameras are OpenCV cameras (x right, y down, z
forward); quaternions are wxyz. Optional peers (SciPy, jaxlie) are imported only by the
functions that build or read their objects; none is a runtime dependency.

Conversions between arrays are JAX functions (the output dtype is the input dtype). The
conversions from and to host objects (SciPy's `Rotation`, `io.ColmapCamera`) compute in
float64 NumPy and return NumPy, whatever `jax_enable_x64` says, so no digit of a file or of
SciPy's float64 is lost.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from . import _host, _quaternion, _so3
from ._camera import _distortion_arg, opencv_to_opengl, opengl_to_opencv
from ._frames import _assemble, _broadcast_matrix_vector, _frame_arg
from ._uncertain import _checked, _from_left, _to_left
from ._validation import align_batch, as_float_arrays, check_trailing_shape, common_float_dtype
from .io import _COLMAP_MODEL_PARAMS, ColmapCamera

__all__ = [
    "from_opencv_rvec_tvec",
    "to_opencv_rvec_tvec",
    "from_colmap_qvec_tvec",
    "to_colmap_qvec_tvec",
    "from_colmap_camera",
    "to_colmap_camera",
    "from_nerf_transform_matrix",
    "to_nerf_transform_matrix",
    "from_pytorch3d_R_T",
    "to_pytorch3d_R_T",
    "from_jaxlie_wxyz_xyz",
    "to_jaxlie_wxyz_xyz",
    "from_scipy_rotation",
    "to_scipy_rotation",
    "to_gtsam_pose3_covariance",
    "from_gtsam_pose3_covariance",
    "to_colmap_rigid3d_covariance",
    "from_colmap_rigid3d_covariance",
]


def _vector_arg(x: ArrayLike, name: str) -> jax.Array:
    """A (..., 3) vector, also accepted as OpenCV's (..., 3, 1) column."""
    (x,) = as_float_arrays(**{name: x})
    if x.ndim >= 2 and x.shape[-2:] == (3, 1):
        x = x[..., 0]
    check_trailing_shape(x, name, (3,))
    return x


def from_opencv_rvec_tvec(rvec: ArrayLike, tvec: ArrayLike) -> jax.Array:
    """`T_cam_world` from OpenCV's `rvec, tvec` (`solvePnP`, `projectPoints`, `Rodrigues`).

    OpenCV's pose maps world points into the camera: `p_cam = Rodrigues(rvec) p_world + tvec`.

    Args:
      rvec: (..., 3) or (..., 3, 1) rotation vectors (axis times angle, radians).
      tvec: (..., 3) or (..., 3, 1) translations.

    Returns:
      (..., 4, 4) world-to-camera frames.
    """
    rvec, tvec = _vector_arg(rvec, "rvec"), _vector_arg(tvec, "tvec")
    rvec, tvec = align_batch((rvec, 1, "rvec"), (tvec, 1, "tvec"))
    return _assemble(*_broadcast_matrix_vector(_so3.exp(rvec), "rvec", tvec, "tvec"))


def to_opencv_rvec_tvec(T_cam_world: ArrayLike) -> tuple[jax.Array, jax.Array]:
    """OpenCV's `(rvec, tvec)`, each (..., 3), of world-to-camera frames (inverse of
    `from_opencv_rvec_tvec`; angles in `[0, pi]`). Use `rvec[..., None]` for OpenCV's (3, 1)."""
    T = _frame_arg(T_cam_world, "T_cam_world")
    return _so3.log(T[..., :3, :3]), T[..., :3, 3]


def from_colmap_qvec_tvec(qvec: ArrayLike, tvec: ArrayLike) -> jax.Array:
    """`T_cam_world` from a COLMAP image pose (`images.txt`: `QW QX QY QZ TX TY TZ`).

    COLMAP stores the world-to-camera rotation as a wxyz quaternion and `tvec` so that
    `p_cam = R(qvec) p_world + tvec`; its cameras are OpenCV cameras. The quaternion is
    normalised (COLMAP writes 17 significant digits, so it is unit to about 1e-16).

    Args:
      qvec: (..., 4) quaternions, wxyz.
      tvec: (..., 3) translations.

    Returns:
      (..., 4, 4) world-to-camera frames.
    """
    qvec, tvec = as_float_arrays(qvec=qvec, tvec=tvec)
    check_trailing_shape(qvec, "qvec", (4,))
    check_trailing_shape(tvec, "tvec", (3,))
    qvec, tvec = align_batch((qvec, 1, "qvec"), (tvec, 1, "tvec"))
    R = _quaternion.to_matrix(_quaternion.normalize(qvec))
    return _assemble(*_broadcast_matrix_vector(R, "qvec", tvec, "tvec"))


def to_colmap_qvec_tvec(T_cam_world: ArrayLike) -> tuple[jax.Array, jax.Array]:
    """COLMAP's `(qvec, tvec)` (wxyz with `w >= 0`, and (..., 3)) of world-to-camera frames."""
    T = _frame_arg(T_cam_world, "T_cam_world")
    return _quaternion.from_matrix(T[..., :3, :3]), T[..., :3, 3]


# COLMAP's models that are OpenCV's pinhole model with OpenCV's distortion (their parameters
# are in `io._COLMAP_MODEL_PARAMS`), and OpenCV's order of the coefficients; SIMPLE_RADIAL's
# `k` is `k1`. The fisheye models and FOV map to the other distortion models of
# `camera.DISTORTION_MODELS` (SIMPLE_RADIAL_FISHEYE's `k` is `k1`, absent ones are zero).
_COLMAP_OPENCV_MODELS = (
    "SIMPLE_PINHOLE",
    "PINHOLE",
    "SIMPLE_RADIAL",
    "RADIAL",
    "OPENCV",
    "FULL_OPENCV",
)
_OPENCV_COEFFICIENTS = ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")
_COLMAP_DISTORTION_MODELS = {
    **{model: "opencv" for model in _COLMAP_OPENCV_MODELS},
    "OPENCV_FISHEYE": "fisheye",
    "SIMPLE_RADIAL_FISHEYE": "fisheye",
    "RADIAL_FISHEYE": "fisheye",
    "SIMPLE_FISHEYE": "fisheye",
    "FISHEYE": "fisheye",
    "FOV": "fov",
    "SIMPLE_DIVISION": "division",
    "DIVISION": "division",
    "EUCM": "eucm",
    "THIN_PRISM_FISHEYE": "thin_prism_fisheye",
    "RAD_TAN_THIN_PRISM_FISHEYE": "rad_tan_thin_prism_fisheye",
}
_COEFFICIENT_NAMES = {
    "opencv": _OPENCV_COEFFICIENTS,
    "fisheye": ("k1", "k2", "k3", "k4"),
    "fov": ("omega",),
    "division": ("k1",),
    "eucm": ("alpha", "beta"),
    "thin_prism_fisheye": ("k1", "k2", "p1", "p2", "k3", "k4", "sx1", "sy1"),
    "rad_tan_thin_prism_fisheye": tuple(
        f"{name}{i}" for name, count in (("k", 6), ("p", 2), ("s", 4)) for i in range(count)
    ),
}


def from_colmap_camera(
    camera: ColmapCamera, dtype: Any = np.float64
) -> tuple[np.ndarray, np.ndarray | None, str]:
    """`K`, the distortion coefficients and the distortion model of a COLMAP camera
    (`io.read_colmap_cameras`), for `camera.project(..., distortion=, distortion_model=)`.

    COLMAP puts the centre of the top-left pixel at (0.5, 0.5), OpenCV (and jaxframes) at
    (0, 0), so the principal point moves by half a pixel: `cx = cx_colmap - 0.5`. Supported
    are the models with OpenCV's distortion ("opencv"): SIMPLE_PINHOLE, PINHOLE,
    SIMPLE_RADIAL, RADIAL (`k1[, k2]`), OPENCV (`k1, k2, p1, p2`) and FULL_OPENCV (`k1, k2, p1,
    p2, k3, k4, k5, k6`); the Kannala-Brandt fisheye ("fisheye", `k1, k2, k3, k4`):
    OPENCV_FISHEYE, SIMPLE_RADIAL_FISHEYE, RADIAL_FISHEYE, SIMPLE_FISHEYE and FISHEYE (the
    absent coefficients zero); FOV ("fov", `omega`); SIMPLE_DIVISION and DIVISION
    ("division", `k`); EUCM ("eucm", `alpha, beta`); THIN_PRISM_FISHEYE ("thin_prism_fisheye",
    `k1, k2, p1, p2, k3, k4, sx1, sy1`) and RAD_TAN_THIN_PRISM_FISHEYE
    ("rad_tan_thin_prism_fisheye", `k0..k5, p0, p1, s0..s3`). Computed on the host in float64 (exact
    for principal points in [1, 2**51) pixels, so `to_colmap_camera` gives the parameters back
    bit for bit).

    Args:
      camera: a `jaxframes.io.ColmapCamera`.
      dtype: the NumPy dtype of the result (float64 by default, whatever `jax_enable_x64`
        says); pass the arrays to jaxframes' camera functions as they are.

    Returns:
      `(K, distortion, distortion_model)`: (3, 3) intrinsics, the coefficients in the order
      above or None for the pinhole models, as NumPy arrays, and the
      `camera.DISTORTION_MODELS` name.

    Raises:
      ValueError: for EQUIRECTANGULAR (not a lens on a pinhole: see
        `camera.equirectangular_project`), or parameters that do not match the model.
    """
    if camera.model not in _COLMAP_DISTORTION_MODELS:
        hint = (
            " (an EQUIRECTANGULAR camera is not a pinhole: camera.equirectangular_project with "
            "its params (w, h))"
            if camera.model == "EQUIRECTANGULAR"
            else ""
        )
        raise ValueError(
            f"camera {camera.camera_id}: COLMAP model {camera.model} is not supported; "
            f"supported: {', '.join(_COLMAP_DISTORTION_MODELS)}{hint}"
        )
    names = _COLMAP_MODEL_PARAMS[camera.model]
    params = np.asarray(camera.params, dtype=np.float64)
    if params.shape != (len(names),):
        raise ValueError(
            f"camera {camera.camera_id}: COLMAP model {camera.model} has parameters "
            f"{', '.join(names)}, got shape {params.shape}"
        )
    K, distortion = _colmap_intrinsics(camera.model, params)
    model = _COLMAP_DISTORTION_MODELS[camera.model]
    return K.astype(dtype), None if distortion is None else distortion.astype(dtype), model


def _colmap_intrinsics(model: str, params, xp: Any = np):
    """`(K, distortion or None)` of (..., P) parameters of an OpenCV-like COLMAP `model` (a
    checked one), by the same arithmetic in NumPy or, with `xp=jnp`, traceable JAX."""
    value = {name: params[..., k] for k, name in enumerate(_COLMAP_MODEL_PARAMS[model])}
    fx, fy = (value["f"], value["f"]) if "f" in value else (value["fx"], value["fy"])
    zero, one = xp.zeros_like(fx), xp.ones_like(fx)
    rows = [fx, zero, value["cx"] - 0.5, zero, fy, value["cy"] - 0.5, zero, zero, one]
    K = xp.stack(rows, axis=-1).reshape(fx.shape + (3, 3))
    given = {("k1" if name == "k" else name): v for name, v in value.items() if name[0] in "kpoabs"}
    distortion_model = _COLMAP_DISTORTION_MODELS[model]
    if not given and distortion_model == "opencv":
        return K, None
    names = _COEFFICIENT_NAMES[distortion_model]
    if names is _OPENCV_COEFFICIENTS:
        names = names[: 4 if len(given) <= 4 else 8]
    distortion = xp.stack([given.get(name, zero) for name in names], -1)
    return K, distortion


def to_colmap_camera(
    K: ArrayLike,
    width: int,
    height: int,
    *,
    distortion: ArrayLike | None = None,
    distortion_model: str = "opencv",
    camera_id=1,
) -> ColmapCamera:
    """A COLMAP camera of intrinsics and distortion (inverse of `from_colmap_camera`).

    The model is PINHOLE without distortion; for "opencv" OPENCV for 4 coefficients and
    FULL_OPENCV for 5 or 8 (k4 = k5 = k6 = 0 for 5); OPENCV_FISHEYE for "fisheye", FOV for
    "fov", DIVISION for "division" and EUCM for "eucm". The principal point moves by +0.5
    pixel (see `from_colmap_camera`). Needs concrete (not traced) input.

    Raises:
      ValueError: for a non-zero skew (COLMAP's models have none) or a bad shape.
    """
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"K must have shape (3, 3), got {K.shape}")
    if K[0, 1] != 0:
        raise ValueError(f"COLMAP cameras have no skew, K[0, 1] = {K[0, 1]}")
    pinhole = [K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5]
    if distortion is None:
        return ColmapCamera(camera_id, "PINHOLE", width, height, np.asarray(pinhole))
    d = np.asarray(distortion, dtype=np.float64)
    _distortion_arg(d, distortion_model)
    if distortion_model != "opencv":
        model = {
            "fisheye": "OPENCV_FISHEYE",
            "fov": "FOV",
            "division": "DIVISION",
            "eucm": "EUCM",
            "thin_prism_fisheye": "THIN_PRISM_FISHEYE",
            "rad_tan_thin_prism_fisheye": "RAD_TAN_THIN_PRISM_FISHEYE",
        }[distortion_model]
        return ColmapCamera(camera_id, model, width, height, np.concatenate([pinhole, d]))
    model = "OPENCV" if len(d) == 4 else "FULL_OPENCV"
    params = np.concatenate([pinhole, d, np.zeros(8 - len(d) if len(d) > 4 else 0)])
    return ColmapCamera(camera_id, model, width, height, params)


def from_nerf_transform_matrix(transform_matrix: ArrayLike) -> jax.Array:
    """`T_world_cam` (OpenCV camera) from a NeRF / Blender `transform_matrix`.

    `transforms.json` stores camera-to-world matrices of OpenGL cameras (x right, y up, looking
    down -z); this flips the camera's y and z axes (`opengl_to_opencv`).

    Args:
      transform_matrix: (..., 4, 4) camera-to-world matrices, OpenGL camera axes.

    Returns:
      (..., 4, 4) camera-to-world frames of OpenCV cameras.
    """
    return opengl_to_opencv(_frame_arg(transform_matrix, "transform_matrix"))


def to_nerf_transform_matrix(T_world_cam: ArrayLike) -> jax.Array:
    """NeRF / Blender `transform_matrix` (camera-to-world, OpenGL camera) of OpenCV cameras."""
    return opencv_to_opengl(_frame_arg(T_world_cam, "T_world_cam"))


# PyTorch3D's camera: +X left, +Y up, +Z forward; OpenCV's: x right, y down, z forward.
_FLIP_XY = (-1.0, -1.0, 1.0)


def from_pytorch3d_R_T(R: ArrayLike, T: ArrayLike) -> jax.Array:
    """`T_cam_world` (OpenCV camera) from PyTorch3D's camera `R, T`.

    PyTorch3D uses row vectors, `X_cam = X_world @ R + T`, and a camera with +X left and +Y up
    (PyTorch3D's "cameras" documentation). In column vectors that is `R^T p + T` in the
    PyTorch3D camera; flipping x and y gives the OpenCV camera:
    `T_cam_world = diag(-1, -1, 1, 1) [[R^T, T], [0, 1]]`.

    Args:
      R: (..., 3, 3) PyTorch3D rotations (row-vector convention).
      T: (..., 3) PyTorch3D translations.

    Returns:
      (..., 4, 4) world-to-camera frames of OpenCV cameras.
    """
    R, T = as_float_arrays(R=R, T=T)
    check_trailing_shape(R, "R", (3, 3))
    check_trailing_shape(T, "T", (3,))
    R, T = align_batch((R, 2, "R"), (T, 1, "T"))
    flip = jnp.asarray(_FLIP_XY, dtype=R.dtype)
    M = jnp.swapaxes(R, -1, -2) * flip[:, None].reshape((1,) * (R.ndim - 2) + (3, 1))
    t = T * flip.reshape((1,) * (T.ndim - 1) + (3,))
    return _assemble(*_broadcast_matrix_vector(M, "R", t, "T"))


def to_pytorch3d_R_T(T_cam_world: ArrayLike) -> tuple[jax.Array, jax.Array]:
    """PyTorch3D's `(R, T)` of world-to-camera frames of OpenCV cameras (inverse of
    `from_pytorch3d_R_T`)."""
    M = _frame_arg(T_cam_world, "T_cam_world")
    flip = jnp.asarray(_FLIP_XY, dtype=M.dtype)
    batch = (1,) * (M.ndim - 2)
    R_cv, t_cv = M[..., :3, :3], M[..., :3, 3]
    R = jnp.swapaxes(R_cv * flip.reshape(batch + (3, 1)), -1, -2)
    return R, t_cv * flip.reshape(batch + (3,))


def from_jaxlie_wxyz_xyz(se3: Any) -> jax.Array:
    """A frame from a `jaxlie.SE3` or its `wxyz_xyz` parameters (quaternion wxyz, then the
    translation), (..., 7). jaxlie is not imported: any object with `wxyz_xyz` works."""
    params = getattr(se3, "wxyz_xyz", se3)
    (params,) = as_float_arrays(wxyz_xyz=params)
    check_trailing_shape(params, "wxyz_xyz", (7,))
    R = _quaternion.to_matrix(_quaternion.normalize(params[..., :4]))
    return _assemble(R, params[..., 4:])


def to_jaxlie_wxyz_xyz(T: ArrayLike) -> jax.Array:
    """`jaxlie.SE3` parameters `wxyz_xyz`, (..., 7), of rigid frames (`w >= 0`): pass them to
    `jaxlie.SE3(wxyz_xyz=...)`."""
    T = _frame_arg(T)
    return jnp.concatenate([_quaternion.from_matrix(T[..., :3, :3]), T[..., :3, 3]], axis=-1)


def from_scipy_rotation(rotation: Any, dtype: Any = np.float64) -> np.ndarray:
    """Rotation matrices of a `scipy.spatial.transform.Rotation`, as NumPy.

    Args:
      rotation: a single, stacked or (SciPy >= 1.14) N-dimensional `Rotation` of shape (...).
      dtype: the NumPy dtype of the result (float64 by default, whatever `jax_enable_x64`
        says: SciPy's matrices are kept bit for bit).

    Returns:
      (..., 3, 3) rotation matrices, the shape of `rotation` followed by (3, 3).
    """
    as_matrix = getattr(rotation, "as_matrix", None)
    if as_matrix is None:
        raise TypeError(
            f"rotation must be a scipy.spatial.transform.Rotation, got {type(rotation).__name__}"
        )
    return np.asarray(as_matrix(), dtype=dtype)


def to_scipy_rotation(R: ArrayLike) -> Any:
    """A `scipy.spatial.transform.Rotation` of (..., 3, 3) rotation matrices.

    Needs SciPy and concrete (not traced) input; the matrices go to SciPy in float64 (a float32
    input is widened, a float64 one is kept whatever `jax_enable_x64` says). SciPy >= 1.14 holds
    N-dimensional rotations, so the result has the batch shape (...) of `R`; older SciPy holds
    one stack only, and there the batch axes are flattened to (prod(...),).
    """
    import scipy
    from scipy.spatial.transform import Rotation  # optional: imported on use

    common_float_dtype(R=R)  # TypeError for boolean, complex or non-numeric input
    matrices = _host.float64_array(R, "R", (3, 3))
    if matrices.ndim > 3 and np.lib.NumpyVersion(scipy.__version__) < "1.14.0":
        matrices = matrices.reshape(-1, 3, 3)
    return Rotation.from_matrix(matrices)


def _swap_halves(Sigma: jax.Array) -> jax.Array:
    """`P Sigma P^T` with `P = [[0, 1], [1, 0]]` (3x3 blocks): `(v, omega)` <-> `(omega, v)`.
    `P` is its own inverse."""
    rows = jnp.concatenate([Sigma[..., 3:, :], Sigma[..., :3, :]], axis=-2)
    return jnp.concatenate([rows[..., 3:], rows[..., :3]], axis=-1)


def to_gtsam_pose3_covariance(Sigma: ArrayLike) -> jax.Array:
    """GTSAM's `Pose3` covariance (a noise model's or `Marginals.marginalCovariance`'s) of
    jaxframes' covariances.

    GTSAM perturbs on the right as jaxframes does (`T.retract(xi) = T * Pose3.Expmap(xi)`) but
    orders its twists `(omega, v)`, rotation first: `Sigma_gtsam = P Sigma P^T`, `P` the swap
    of the two 3x3 halves.

    Args:
      Sigma: (..., 6, 6) covariances of right perturbations, `(v, omega)` order.

    Returns:
      (..., 6, 6) covariances in GTSAM's `(omega, v)` order.
    """
    (Sigma,) = _checked(Sigma=(Sigma, (6, 6)))
    return _swap_halves(Sigma)


def from_gtsam_pose3_covariance(Sigma_gtsam: ArrayLike) -> jax.Array:
    """jaxframes' covariances (right perturbation, `(v, omega)` order) of GTSAM `Pose3`
    covariances (right perturbation, `(omega, v)` order): `P Sigma_gtsam P^T` (inverse of
    `to_gtsam_pose3_covariance`).

    Args:
      Sigma_gtsam: (..., 6, 6) covariances in GTSAM's `(omega, v)` order.

    Returns:
      (..., 6, 6) covariances in the `(v, omega)` order.
    """
    (Sigma_gtsam,) = _checked(Sigma_gtsam=(Sigma_gtsam, (6, 6)))
    return _swap_halves(Sigma_gtsam)


def to_colmap_rigid3d_covariance(T: ArrayLike, Sigma: ArrayLike) -> jax.Array:
    """The covariance COLMAP's `Rigid3d` helpers take (`GetCovarianceForRigid3dInverse`,
    `GetCovarianceForComposedRigid3d`, `GetCovarianceForRelativeRigid3d`; pycolmap's
    `get_covariance_for_inverse`, `..._composed_rigid3d`, `..._relative_rigid3d`) of a pose
    and jaxframes' covariance.

    COLMAP perturbs these on the LEFT, `T_true = exp(xi) T`, with twists `xi = (omega, v)`,
    rotation first (measured by sampling pycolmap 4.2's helpers, tests/test_uncertain.py;
    COLMAP's `Rigid3d::Adjoint` is `[[R, 0], [hat(t) R, R]]`, Ad in that order). With
    `T exp(eps) = exp(Ad(T) eps) T`: `Sigma_colmap = P Ad(T) Sigma Ad(T)^T P^T`, `P` the swap
    of the two 3x3 halves. (The covariance of `pycolmap.refine_absolute_pose` is of another
    perturbation, see `pose.covariance`.)

    Args:
      T: (..., 4, 4) rigid frames, the matrix of COLMAP's `Rigid3d` (`b_from_a` is `T_b_a`).
      Sigma: (..., 6, 6) covariances of their right perturbations, `(v, omega)` order;
        leading axes broadcast against `T`.

    Returns:
      (..., 6, 6) covariances of COLMAP's left perturbations, `(omega, v)` order.
    """
    T, Sigma = _checked(T=(T, (4, 4)), Sigma=(Sigma, (6, 6)))
    return _swap_halves(_to_left(T, Sigma))


def from_colmap_rigid3d_covariance(T: ArrayLike, Sigma_colmap: ArrayLike) -> jax.Array:
    """jaxframes' covariances of poses and COLMAP `Rigid3d` covariances (left perturbation,
    `(omega, v)` order): `Sigma = Ad(T^-1) P^T Sigma_colmap P Ad(T^-1)^T` (inverse of
    `to_colmap_rigid3d_covariance`, which describes COLMAP's convention).

    Args:
      T: (..., 4, 4) rigid frames, the matrix of COLMAP's `Rigid3d`.
      Sigma_colmap: (..., 6, 6) covariances of COLMAP's left perturbations, `(omega, v)`
        order; leading axes broadcast against `T`.

    Returns:
      (..., 6, 6) covariances of right perturbations, `(v, omega)` order.
    """
    T, Sigma_colmap = _checked(T=(T, (4, 4)), Sigma_colmap=(Sigma_colmap, (6, 6)))
    return _from_left(T, _swap_halves(Sigma_colmap))
