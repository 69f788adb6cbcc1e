"""Bundle adjustment of a COLMAP text model: read it, adjust poses and points, report the
progress, write the adjusted model.

With `--model DIR` it reads COLMAP's `cameras.txt`, `images.txt` and `points3D.txt` from DIR
(a model exported with COLMAP's `model_converter --output_type TXT`, or `Reconstruction.
write_text` in pycolmap); without it, it generates a scene (a ring of cameras around a cloud of
points, one SIMPLE_RADIAL camera, noise of 0.5 px on the keypoints, 0.02 on the points and
0.01 on the poses) and writes it as a text model first. Then it

  1. reads the model with `jf.io.read_colmap_cameras / _images / _points3D`,
  2. turns it into variables and reprojection factors with `jf.lsq.colmap_problem`
     (`--refine-intrinsics`: the focal length and distortion too, as COLMAP does),
  3. adjusts with `jf.lsq.solve(..., eliminate="points")`: Levenberg-Marquardt whose linear
     systems eliminate the points first (the Schur complement), the poses of the first two
     images held fixed (the gauge),
  4. prints the cost and the RMS reprojection error at the start and after each step,
  5. writes the adjusted model (`--out DIR`).

    python examples/bundle_adjustment.py
    python examples/bundle_adjustment.py --model path/to/sparse/0 --refine-intrinsics --out ba
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import jax
import numpy as np

# Bundle adjustment is solved in float64, as Ceres solves it.
jax.config.update("jax_enable_x64", True)

import jaxframes as jf  # noqa: E402


def generate(directory: Path, images: int = 12, points: int = 400, seed: int = 0) -> None:
    """Writes a noisy scene as a COLMAP text model into `directory`."""
    rng = np.random.default_rng(seed)
    width, height = 640, 480
    camera = jf.io.ColmapCamera(1, "SIMPLE_RADIAL", width, height, np.array([600, 320, 240, 0.02]))
    K, distortion, _ = jf.convert.from_colmap_camera(camera)  # OpenCV's model
    angle = 2 * np.pi * np.arange(images) / images
    eye = np.stack([6 * np.cos(angle), 6 * np.sin(angle), 1.5 * np.sin(3 * angle)], -1)
    T_world_cam = np.asarray(jf.camera.look_at(eye, np.zeros(3), np.array([0.0, 0.0, 1.0])))
    T_cam_world = np.linalg.inv(T_world_cam)
    X = rng.uniform(-1.5, 1.5, size=(points, 3))
    uv = np.asarray(
        jf.camera.project(K, jf.apply(T_cam_world[:, None], X[None]), distortion=distortion)
    )
    seen = np.all((uv >= 0) & (uv < [width, height]), axis=-1)
    uv = uv + 0.5 + rng.normal(scale=0.5, size=uv.shape)  # COLMAP's pixel convention
    moved = T_cam_world @ np.asarray(jf.se3.exp(0.01 * rng.normal(size=(images, 6))))
    records, tracks = [], {k: ([], []) for k in range(points)}
    for i in range(images):
        ids = np.flatnonzero(seen[i])
        for j, k in enumerate(ids):
            tracks[k][0].append(i + 1)
            tracks[k][1].append(j)
        qvec, tvec = jf.convert.to_colmap_qvec_tvec(moved[i])
        records.append(
            jf.io.ColmapImage(
                i + 1, np.asarray(qvec), np.asarray(tvec), 1, f"{i:03d}.png", uv[i, ids], ids + 1
            )
        )
    noisy = X + rng.normal(scale=0.02, size=X.shape)
    points3D = [
        jf.io.ColmapPoint3D(k + 1, noisy[k], np.zeros(3, int), 0.0, *map(np.array, tracks[k]))
        for k in range(points)
    ]
    jf.io.write_colmap_cameras(directory / "cameras.txt", [camera])
    jf.io.write_colmap_images(directory / "images.txt", records)
    jf.io.write_colmap_points3D(directory / "points3D.txt", points3D)


def reprojection_errors(problem: jf.lsq.ColmapProblem, values) -> np.ndarray:
    """(m,) pixel distances between the projected points and their keypoints."""
    (f,) = problem.factors
    args = [np.asarray(values[name])[rows] for name, rows in zip(f.variables, f.indices)]
    r = jax.vmap(f.residual)(*args, f.data)
    return np.linalg.norm(np.asarray(r), axis=-1)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, help="a COLMAP text model (default: generated)")
    parser.add_argument("--refine-intrinsics", action="store_true")
    parser.add_argument("--max-iterations", type=int, default=100)
    parser.add_argument("--out", type=Path, help="write the adjusted model to this directory")
    args = parser.parse_args(argv)

    with tempfile.TemporaryDirectory() as tmp:
        directory = args.model
        if directory is None:
            directory = Path(tmp)
            generate(directory)
        model = (
            jf.io.read_colmap_cameras(directory / "cameras.txt"),
            jf.io.read_colmap_images(directory / "images.txt"),
            jf.io.read_colmap_points3D(directory / "points3D.txt"),
        )
    problem = jf.lsq.colmap_problem(*model, refine_intrinsics=args.refine_intrinsics)
    m = len(problem.factors[0].indices[0])
    name = args.model or "generated scene"
    print(
        f"{name}: {len(problem.image_ids)} images, {len(problem.point3D_ids)} points, "
        f"{m} observations; refined: poses, points{', ' if problem.refined else ''}"
        f"{', '.join(problem.refined)}"
    )
    before = reprojection_errors(problem, problem.values)
    print(f"before: cost {0.5 * np.sum(before**2):.6g}, RMS {np.sqrt(np.mean(before**2)):.4f} px")
    result = jf.lsq.solve(
        problem.values,
        problem.factors,
        fixed={"poses": np.arange(len(problem.image_ids)) < 2},
        eliminate="points",
        max_iterations=args.max_iterations,
    )
    # Iteration k evaluates the variables after step k - 1 (the first one, the start) and
    # keeps the best so far: a rejected step repeats the cost before it.
    history = np.asarray(result.cost_history)[: int(result.iterations)]
    for k, cost in enumerate(history):
        label = "start" if k == 0 else f"after step {k}"
        print(f"  {label:>14}: cost {cost:.10g}, RMS {np.sqrt(2 * cost / m):.6f} px")
    after = reprojection_errors(problem, result.values)
    status = jf.pose.Status(int(result.status)).name
    print(
        f"after: cost {float(result.cost):.10g}, RMS {np.sqrt(np.mean(after**2)):.4f} px, "
        f"{int(result.iterations)} iterations, status {status}"
    )
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        cameras, images, points3D = problem.to_colmap(result.values)
        jf.io.write_colmap_cameras(args.out / "cameras.txt", cameras)
        jf.io.write_colmap_images(args.out / "images.txt", images)
        jf.io.write_colmap_points3D(args.out / "points3D.txt", points3D)
        print(f"adjusted model: {args.out}")
    return 0 if bool(result.ok) and np.mean(after**2) < np.mean(before**2) else 1


if __name__ == "__main__":
    sys.exit(main())
