"""COLMAP's own synthetic reconstructions and Ceres bundle adjustment (pycolmap), the reference
for `lsq.colmap_problem`; shared by the tests and `benchmarks/bench_ba.py`."""

from __future__ import annotations

import time
from pathlib import Path


def synthetic_model(pycolmap, directory: Path, images: int, points: int, seed: int = 0):
    """A noised pycolmap reconstruction (one SIMPLE_RADIAL camera per image; noise 1 px,
    0.05 on the points, 0.5 deg and 0.05 on the poses) written as a text model to
    `directory`; returns the reconstruction."""
    pycolmap.set_random_seed(seed)
    options = pycolmap.SyntheticDatasetOptions()
    options.num_rigs, options.num_cameras_per_rig, options.num_frames_per_rig = images, 1, 1
    options.num_points3D = points
    reconstruction = pycolmap.synthesize_dataset(options)
    noise = pycolmap.SyntheticNoiseOptions()
    noise.point2D_stddev, noise.point3D_stddev = 1.0, 0.05
    noise.rig_from_world_rotation_stddev, noise.rig_from_world_translation_stddev = 0.5, 0.05
    pycolmap.synthesize_noise(noise, reconstruction)
    directory.mkdir(parents=True, exist_ok=True)
    reconstruction.write_text(str(directory))
    return reconstruction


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
