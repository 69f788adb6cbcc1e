"""Bundle adjustment: jaxframes' `lsq.solve` against COLMAP's Ceres bundle adjuster (pycolmap).

Usage:
    python benchmarks/bench_ba.py                          # 50 images, 2000 points
    python benchmarks/bench_ba.py --images 10 --points 300 --repeats 5

pycolmap synthesises the reconstruction (`synthesize_dataset`: one SIMPLE_RADIAL camera per
image, every point seen by every image) and noises it (`synthesize_noise`: 1 px, 0.05 on the
points, 0.5 deg and 0.05 on the poses); it is written as a COLMAP text model, which jaxframes
reads with `io.read_colmap_*` and turns into a problem with `lsq.colmap_problem`, while Ceres
adjusts pycolmap's own copy. Both hold the poses of the first two images fixed and refine the
other poses and the points, with the cameras' focal length and distortion fixed or refined
(`--intrinsics`); Ceres runs COLMAP's default adjuster (`create_default_bundle_adjuster`, its
automatic choice of linear solver and all threads) with tolerances tightened as in the tests,
jaxframes `lsq.solve(..., eliminate="points")` with each `--solvers` ("schur": the reduced
system dense; "schur_pcg": conjugate gradients on it, implicit) and `--methods` (float64, its
own jit), timed warm after a first
call (compile reported separately). Ceres' time is its `solve()`; building its problem
(`create_default_bundle_adjuster`) is reported apart. Both costs are 1/2 sum |r|^2 in pixels;
"gap" is the relative excess over the lower. One process, best of `--repeats`.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

import pycolmap  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from _colmap import ceres_adjust, synthetic_model  # noqa: E402
from _memory import solve_memory  # noqa: E402

import jaxframes as jf  # noqa: E402
from jaxframes import io, lsq  # noqa: E402


def _ceres(directory: Path, refine: bool, repeats: int) -> dict:
    best = None
    for _ in range(repeats):
        reconstruction = pycolmap.Reconstruction(str(directory))
        timings = {}
        summary = ceres_adjust(pycolmap, reconstruction, refine, threads=-1, timings=timings)
        if best is None or timings["solve"] < best["s"]:
            ceres = summary.ceres_summary
            best = {
                "s": timings["solve"],
                "setup_s": timings["setup"],
                "cost": ceres.final_cost,
                "iterations": ceres.num_successful_steps + ceres.num_unsuccessful_steps,
                "status": ceres.termination_type.name,
                "linear_solver": ceres.linear_solver_type_used.name,
            }
    return {"who": "pycolmap Ceres", **best}


def _jaxframes(directory: Path, refine: bool, method: str, solver: str, repeats: int) -> dict:
    model = (
        io.read_colmap_cameras(directory / "cameras.txt"),
        io.read_colmap_images(directory / "images.txt"),
        io.read_colmap_points3D(directory / "points3D.txt"),
    )
    problem = lsq.colmap_problem(*model, refine_intrinsics=refine)
    fixed = {"poses": np.arange(len(problem.image_ids)) < 2}

    def run():
        return jax.block_until_ready(
            lsq.solve(
                problem.values,
                problem.factors,
                **options,
                method=method,
                max_iterations=200,
                cost_tolerance=1e-14,
                step_tolerance=1e-14,
            )
        )

    options = dict(fixed=fixed, eliminate="points", linear_solver=solver)
    memory = solve_memory(problem.values, problem.factors, **options)
    start = time.perf_counter()
    result = run()
    first = time.perf_counter() - start
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        result = run()
        times.append(time.perf_counter() - start)
    return {
        "who": f"jaxframes lsq {method} ({solver})",
        "s": min(times),
        "first_call_s": first,
        "cost": float(result.cost),
        "iterations": int(result.iterations),
        "cg": int(result.linear_iterations),
        "status": jf.pose.Status(int(result.status)).name,
        **memory,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--images", type=int, default=50)
    parser.add_argument("--points", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--methods", nargs="*", default=["lm", "dogleg"])
    parser.add_argument("--solvers", nargs="*", default=["schur", "schur_pcg"])
    parser.add_argument(
        "--intrinsics", nargs="*", default=["fixed", "refined"], choices=["fixed", "refined"]
    )
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    args = parser.parse_args()
    print(
        {
            "platform": platform.platform(),
            "devices": len(jax.devices()),
            "cores": os.cpu_count(),
            "jax": jax.__version__,
            "pycolmap": pycolmap.__version__,
            "device": jax.devices()[0].platform,
        }
    )
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        directory = Path(tmp)
        reconstruction = synthetic_model(pycolmap, directory, args.images, args.points)
        observations = reconstruction.compute_num_observations()
        print(f"{args.images} images, {args.points} points, {observations} observations")
        for intrinsics in args.intrinsics:
            refine = intrinsics == "refined"
            case = []
            for method, solver in [(m, s) for m in args.methods for s in args.solvers]:
                case.append(_jaxframes(directory, refine, method, solver, args.repeats))
                print(case[-1], flush=True)
            case.append(_ceres(directory, refine, args.repeats))
            print(case[-1], flush=True)
            lowest = min(r["cost"] for r in case)
            for r in case:
                r.update(intrinsics=intrinsics, gap=r["cost"] / lowest - 1)
            rows += case
    print(
        f"\n{args.images} images, {args.points} points, {observations} observations\n"
        "| intrinsics | optimiser | s (warm) | first call s | final cost | gap | iterations | "
        "CG iterations |\n| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |"
    )
    for r in rows:
        first = f"{r['first_call_s']:.2f}" if "first_call_s" in r else "-"
        print(
            f"| {r['intrinsics']} | {r['who']} | {r['s']:.3f} | {first} | {r['cost']:.10g} | "
            f"{r['gap']:.1e} | {r['iterations']} | {r.get('cg', '-')} |"
        )
    print("\n| intrinsics | optimiser | Jacobian MB | XLA arguments + outputs + temporaries MB |")
    print("| --- | --- | ---: | ---: |")
    for r in rows:
        if "temp_bytes" in r:
            total = r["argument_bytes"] + r["output_bytes"] + r["temp_bytes"]
            print(
                f"| {r['intrinsics']} | {r['who']} | {r['jacobian_bytes'] / 1e6:.1f} | "
                f"{total / 1e6:.1f} |"
            )
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "ba.json").write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
