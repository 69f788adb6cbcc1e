"""COLMAP's own synthetic reconstructions and Ceres bundle adjustment (pycolmap), the reference
for `lsq.colmap_problem`; shared by the tests and `benchmarks/bench_ba.py`."""

from __future__ import annotations

import time
from pathlib import Path

# Lens coefficients (COLMAP's order) of every model but the pinholes, for `synthetic_model`.
LENSES = {
    "SIMPLE_RADIAL": [0.05],
    "FULL_OPENCV": [-0.08, 0.01, 1e-3, -2e-3, 1e-3, 0.01, 2e-3, 1e-4],
    "OPENCV_FISHEYE": [0.05, -0.01, 2e-3, -1e-4],
    "SIMPLE_RADIAL_FISHEYE": [0.04],
    "FOV": [0.9],
    "DIVISION": [-0.15],
    "EUCM": [0.6, 1.1],
    "THIN_PRISM_FISHEYE": [0.05, -0.01, 1e-3, -2e-3, 2e-3, -1e-4, 1e-3, -5e-4],
    "RAD_TAN_THIN_PRISM_FISHEYE": [0.05, -0.01, 2e-3, -1e-4, 1e-5, -1e-6]
    + [1e-3, -2e-3, 3e-3, -1e-3, 2e-3, 5e-4],
}


def synthetic_model(
    pycolmap, directory: Path, images: int, points: int, seed: int = 0, models=(), focal=1280.0
):
    """A noised pycolmap reconstruction (one camera per image: SIMPLE_RADIAL, or the COLMAP
    models `models` in turn with focal length `focal` and the coefficients of `LENSES`; noise
    1 px, 0.05 on the points, 0.5 deg and 0.05 on the poses) written as a text model to
    `directory`; returns the reconstruction."""
    pycolmap.set_random_seed(seed)
    options = pycolmap.SyntheticDatasetOptions()
    options.num_rigs, options.num_cameras_per_rig, options.num_frames_per_rig = images, 1, 1
    options.num_points3D = points
    if models:
        options.camera_model_id = models[0]
        size = options.camera_width, options.camera_height
        options.camera_params = _params(models[0], focal, *size)
    reconstruction = pycolmap.synthesize_dataset(options)
    if len(models) > 1:
        _replace_cameras(pycolmap, reconstruction, models, focal)
    noise = pycolmap.SyntheticNoiseOptions()
    noise.point2D_stddev, noise.point3D_stddev = 1.0, 0.05
    noise.rig_from_world_rotation_stddev, noise.rig_from_world_translation_stddev = 0.5, 0.05
    pycolmap.synthesize_noise(noise, reconstruction)
    directory.mkdir(parents=True, exist_ok=True)
    reconstruction.write_text(str(directory))
    return reconstruction


def _params(model: str, focal: float, width: int, height: int) -> list[float]:
    """COLMAP's parameters of `model`: focal length `focal`, the principal point at the centre
    of a `width` x `height` image, the coefficients of `LENSES`."""
    cx, cy = width / 2, height / 2
    pinhole = [focal, cx, cy] if model.startswith("SIMPLE") else [focal, focal, cx, cy]
    return pinhole + LENSES.get(model, [])


def _replace_cameras(pycolmap, reconstruction, models, focal) -> None:
    """Gives the cameras (in id order) the `models` in turn and moves every keypoint of a 3D
    point to its projection by the new camera."""
    for k, camera_id in enumerate(sorted(reconstruction.cameras)):
        old = reconstruction.cameras[camera_id]
        model = models[k % len(models)]
        reconstruction.cameras[camera_id] = pycolmap.Camera(
            model=model,
            width=old.width,
            height=old.height,
            params=_params(model, focal, old.width, old.height),
            camera_id=camera_id,
        )
    for image in reconstruction.images.values():
        camera = reconstruction.camera(image.camera_id)
        for point in image.points2D:
            if point.has_point3D():
                X = reconstruction.points3D[point.point3D_id].xyz
                point.xy = camera.img_from_cam(image.cam_from_world() * X)


def ceres_adjust(pycolmap, reconstruction, refine_intrinsics: bool, threads: int = 1, timings=None):
    """COLMAP's bundle adjustment (Ceres) of `reconstruction` in place, the poses of the two
    lowest image ids held, the intrinsics (focal length and distortion) refined or not,
    tolerances tightened so that it stops at the optimum, on `threads` threads (-1: all);
    returns COLMAP's summary. `timings`, a dict, receives the seconds of building the
    adjuster ("setup") and of its solve ("solve")."""
    options = pycolmap.BundleAdjustmentOptions()
    options.refine_focal_length = options.refine_extra_params = refine_intrinsics
    options.refine_principal_point = False
    options.print_summary = False
    solver = options.ceres.solver_options
    solver.function_tolerance = solver.gradient_tolerance = solver.parameter_tolerance = 1e-14
    solver.max_num_iterations = 200
    solver.num_threads = threads
    config = pycolmap.BundleAdjustmentConfig()
    ids = sorted(reconstruction.images)
    for i in ids:
        config.add_image(i)
    for i in ids[:2]:
        config.set_constant_rig_from_world_pose(reconstruction.image(i).frame_id)
    start = time.perf_counter()
    adjuster = pycolmap.create_default_bundle_adjuster(options, config, reconstruction)
    middle = time.perf_counter()
    summary = adjuster.solve()
    if timings is not None:
        timings.update(setup=middle - start, solve=time.perf_counter() - middle)
    return summary
