"""Bundle adjustment of a COLMAP text model (`io.read_colmap_*`): its images, points and cameras
as `lsq` variables, its observations as reprojection factors."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

import jax
import jax.numpy as jnp
import numpy as np

from . import _host
from ._convert import _COLMAP_DISTORTION_MODELS, _colmap_intrinsics
from ._lsq import Factor, _reprojection_linearise, _reprojection_residual, factor, reprojection
from .io import _COLMAP_MODEL_PARAMS, ColmapCamera, ColmapImage, ColmapPoint3D

__all__ = ["ColmapProblem", "colmap_problem"]


def _fixed_intrinsics_factor(cameras, model, rows, loss, loss_scale) -> Factor:
    """The reprojection factor of the observations `rows = (pose_rows, point_rows, uv,
    camera_rows)` whose camera (`cameras[camera_rows]`) has the lens model `model`, the
    intrinsics held fixed."""
    pose_rows, point_rows, uv, camera_rows = rows
    ours = [_COLMAP_DISTORTION_MODELS[c.model] == model for c in cameras]
    intrinsics = [_colmap_intrinsics(c.model, np.asarray(c.params)) for c in cameras]
    mine = np.array(ours)[camera_rows]
    observing = camera_rows[mine]
    K = np.stack([k for k, _ in intrinsics])[observing]
    # Pinhole cameras share the "opencv" factor with zero coefficients; the other models'
    # cameras all have their model's number of coefficients.
    lengths = [len(d) for o, (_, d) in zip(ours, intrinsics, strict=True) if o and d is not None]
    size = max(lengths, default=0)
    distortion = None
    if size:
        padded = [
            np.pad(d, (0, size - len(d))) if o and d is not None else np.zeros(size)
            for o, (_, d) in zip(ours, intrinsics, strict=True)
        ]
        distortion = np.stack(padded)[observing]
    return reprojection(
        "poses",
        "points",
        pose_rows[mine],
        point_rows[mine],
        uv[mine],
        K,
        distortion,
        loss=loss,
        loss_scale=loss_scale,
        distortion_model=model,
    )


@dataclasses.dataclass(frozen=True)
class _IntrinsicsResidual:
    """Reprojection residual of a COLMAP camera whose parameters `refined` (positions in
    COLMAP's order) are the variable `theta`, the others held in the data."""

    model: str
    refined: tuple[int, ...]

    def intrinsics(self, theta: jax.Array, params: jax.Array):
        return _colmap_intrinsics(self.model, params.at[np.array(self.refined)].set(theta), jnp)

    def __call__(self, T: jax.Array, X: jax.Array, theta: jax.Array, data) -> jax.Array:
        uv, params = data
        camera = (uv, *self.intrinsics(theta, params))
        return _reprojection_residual(T, X, camera, _COLMAP_DISTORTION_MODELS[self.model])


@dataclasses.dataclass(frozen=True)
class _IntrinsicsLinearise:
    """`(r, [J_T, J_X, J_theta])` of an `_IntrinsicsResidual`: the pose's and the point's
    Jacobians analytic (as in `lsq.reprojection`), the few parameters' by forward-mode
    autodiff. A value (not a bound method), so that equal problems share one compiled solve."""

    residual: _IntrinsicsResidual

    def __call__(self, T: jax.Array, X: jax.Array, theta: jax.Array, data):
        uv, params = data
        camera = (uv, *self.residual.intrinsics(theta, params))
        model = _COLMAP_DISTORTION_MODELS[self.residual.model]
        r, J = _reprojection_linearise(T, X, camera, model)
        J_theta = jax.jacfwd(lambda th: self.residual(T, X, th, data))(theta)
        return r, jnp.concatenate([J, J_theta], axis=-1)


@dataclasses.dataclass(frozen=True, eq=False)
class ColmapProblem:
    """A COLMAP model as a least-squares problem for `lsq.solve` (see `colmap_problem`).

    Attributes:
      values: `{"poses": (n, 4, 4) T_cam_world of the images, "points": (p, 3) world points}`
        and, when intrinsics are refined, `"intrinsics": (c, q)` the refined parameters of
        each camera; float64 NumPy.
      factors: the reprojection factors: one group per lens model of the observing cameras
        (pinhole cameras count as "opencv"), or one group when intrinsics are refined.
      image_ids, point3D_ids, camera_ids: the COLMAP ids of the rows of the variables (the
        points that some keypoint observes).
      refined: the names of the refined camera parameters (COLMAP's order), () for none.
      cameras, images, points3D: the model it was built from.
    """

    values: dict[str, np.ndarray]
    factors: tuple[Factor, ...]
    image_ids: np.ndarray
    point3D_ids: np.ndarray
    camera_ids: np.ndarray
    refined: tuple[str, ...]
    cameras: dict[int, ColmapCamera]
    images: dict[int, ColmapImage]
    points3D: dict[int, ColmapPoint3D]

    def to_colmap(
        self, values: Mapping[str, jax.Array | np.ndarray]
    ) -> tuple[dict[int, ColmapCamera], dict[int, ColmapImage], dict[int, ColmapPoint3D]]:
        """The model with `values` (e.g. `lsq.solve(...).values`) in place of its poses,
        points and refined parameters, ready for `io.write_colmap_*` (float64 NumPy)."""
        T = np.asarray(values["poses"], np.float64)
        q = _host.matrix_to_quaternion(T[:, :3, :3])
        images = {
            i: dataclasses.replace(self.images[i], qvec=q[k], tvec=T[k, :3, 3].copy())
            for k, i in enumerate(self.image_ids.tolist())
        }
        X = np.asarray(values["points"], np.float64)
        points3D = dict(self.points3D)
        for k, i in enumerate(self.point3D_ids.tolist()):
            points3D[i] = dataclasses.replace(points3D[i], xyz=X[k].copy())
        cameras = dict(self.cameras)
        if self.refined:
            theta = np.asarray(values["intrinsics"], np.float64)
            for k, i in enumerate(self.camera_ids.tolist()):
                names = _COLMAP_MODEL_PARAMS[cameras[i].model]
                params = np.array(cameras[i].params, np.float64)
                params[[names.index(n) for n in self.refined]] = theta[k]
                cameras[i] = dataclasses.replace(cameras[i], params=params)
        return cameras, images, points3D


def colmap_problem(
    cameras: Mapping[int, ColmapCamera],
    images: Mapping[int, ColmapImage],
    points3D: Mapping[int, ColmapPoint3D],
    *,
    refine_intrinsics: bool = False,
    loss: str = "l2",
    loss_scale: float = 1.0,
) -> ColmapProblem:
    """Bundle adjustment of a COLMAP model as `lsq` variables and factors.

    Every keypoint of an image that names a 3D point of `points3D` is one observation; its
    residual is the camera's projection of the point minus the keypoint, in pixels (OpenCV's
    pixel convention: COLMAP's keypoints and principal points move by -0.5), with the camera's
    lens model (`convert.from_colmap_camera`: every COLMAP model but EQUIRECTANGULAR; one
    factor group per lens model among the cameras). Solve it with the points eliminated,
    holding some poses fixed for the gauge (seven degrees of freedom: a similarity of the whole
    scene), e.g. the first two images as COLMAP does:

        problem = lsq.colmap_problem(*model)
        fixed = {"poses": np.arange(len(problem.image_ids)) < 2}
        result = lsq.solve(problem.values, problem.factors, fixed=fixed, eliminate="points")
        cameras, images, points3D = problem.to_colmap(result.values)

    Args:
      cameras, images, points3D: the model, from `io.read_colmap_cameras`,
        `io.read_colmap_images` and `io.read_colmap_points3D`.
      refine_intrinsics: also refine each camera's parameters except its principal point (as
        COLMAP's bundle adjuster does by default: focal lengths and distortion); the cameras
        must then share one model.
      loss, loss_scale: the robust loss of the factors (see `lsq.factor`), in pixels.

    Returns:
      The `ColmapProblem`.

    Raises:
      ValueError: for an EQUIRECTANGULAR camera (not a pinhole), an image whose camera is
        missing, a keypoint index outside its image, a point whose track does not match the
        images' keypoints, or mixed models with `refine_intrinsics`.
    """
    for camera in cameras.values():
        if camera.model not in _COLMAP_DISTORTION_MODELS:
            raise ValueError(
                f"camera {camera.camera_id}: COLMAP model {camera.model} is not supported; "
                f"supported: {', '.join(_COLMAP_DISTORTION_MODELS)}"
            )
    image_ids = np.array(list(images), np.int64)
    # Points no keypoint observes have no optimum: they stay out (and as they are in
    # `to_colmap`).
    observed = {i for image in images.values() for i in image.point3D_ids.tolist()}
    point3D_ids = np.array([i for i in points3D if i in observed], np.int64)
    camera_ids = np.array(list(cameras), np.int64)
    point_row = {i: k for k, i in enumerate(point3D_ids.tolist())}
    camera_row = {i: k for k, i in enumerate(camera_ids.tolist())}
    pose_rows, point_rows, uv, camera_rows = [], [], [], []
    for k, image in enumerate(images.values()):
        if image.camera_id not in camera_row:
            raise ValueError(f"image {image.image_id}: camera {image.camera_id} is not in cameras")
        seen = np.array([i in point_row for i in image.point3D_ids.tolist()], bool)
        seen = seen.reshape(image.point3D_ids.shape)
        pose_rows.append(np.full(seen.sum(), k))
        point_rows.append([point_row[i] for i in image.point3D_ids[seen].tolist()])
        uv.append(image.xys[seen] - 0.5)
        camera_rows.append(np.full(seen.sum(), camera_row[image.camera_id]))
    for point in points3D.values():
        for i, j in zip(point.image_ids.tolist(), point.point2D_idxs.tolist(), strict=True):
            image = images.get(i)
            if image is None or not 0 <= j < len(image.point3D_ids):
                raise ValueError(
                    f"point {point.point3D_id}: its track names keypoint {j} of image {i}, "
                    "which the images do not have"
                )
            if image.point3D_ids[j] != point.point3D_id:
                raise ValueError(
                    f"point {point.point3D_id}: keypoint {j} of image {i} observes point "
                    f"{image.point3D_ids[j]}, not this one"
                )
    pose_rows, camera_rows = np.concatenate(pose_rows), np.concatenate(camera_rows)
    point_rows = np.concatenate([np.asarray(r, np.int64) for r in point_rows])
    uv = np.concatenate(uv).reshape(-1, 2)
    q = np.array([image.qvec for image in images.values()], np.float64).reshape(-1, 4)
    t = np.array([image.tvec for image in images.values()], np.float64).reshape(-1, 3)
    T = _host.assemble(_host.quaternion_to_matrix(q), t)
    X = np.array([points3D[i].xyz for i in point3D_ids.tolist()], np.float64).reshape(-1, 3)
    values = {"poses": T, "points": X}
    refined: tuple[int, ...] = ()
    if not refine_intrinsics:
        ordered = [cameras[i] for i in camera_ids.tolist()]
        rows = (pose_rows, point_rows, uv, camera_rows)
        observed = np.unique(camera_rows).tolist()
        models = dict.fromkeys(_COLMAP_DISTORTION_MODELS[ordered[k].model] for k in observed)
        factors = tuple(
            _fixed_intrinsics_factor(ordered, model, rows, loss, loss_scale) for model in models
        )
        names: tuple[str, ...] = ()
    else:
        models = {c.model for c in cameras.values()}
        if len(models) != 1:
            raise ValueError(
                f"refine_intrinsics needs the cameras to share one model, got {sorted(models)}"
            )
        (model,) = models
        names = _COLMAP_MODEL_PARAMS[model]
        refined = tuple(k for k, n in enumerate(names) if n not in ("cx", "cy"))
        params = np.stack([np.asarray(c.params, np.float64) for c in cameras.values()])
        values["intrinsics"] = params[:, refined]
        residual = _IntrinsicsResidual(model, refined)
        factors = (
            factor(
                residual,
                ("poses", "points", "intrinsics"),
                (pose_rows, point_rows, camera_rows),
                (uv, params[camera_rows]),
                loss=loss,
                loss_scale=loss_scale,
                linearise=_IntrinsicsLinearise(residual),
            ),
        )
    return ColmapProblem(
        values=values,
        factors=factors,
        image_ids=image_ids,
        point3D_ids=point3D_ids,
        camera_ids=camera_ids,
        refined=tuple(names[k] for k in refined),
        cameras=dict(cameras),
        images=dict(images),
        points3D=dict(points3D),
    )
