"""Pose-graph optimisation: jaxframes' `lsq.solve` against GTSAM's optimisers on GTSAM's own data.

Usage:
    python benchmarks/bench_lsq.py                      # sphere2500 (2500 poses, 4949 edges)
    python benchmarks/bench_lsq.py --files pose3example-grid.txt sphere2500.txt

GTSAM reads the file with its own loader (`gtsam.readG2o(path, is3D=True)`), jaxframes with
`io.read_g2o` / `io.read_toro3d`; the initial poses chain the odometry edges i -> i + 1 when the
file has no vertices, and a prior holds the first pose (information 1e4 I). GTSAM runs its
Levenberg-Marquardt, Dogleg and Gauss-Newton optimisers the way its users do
(`Optimizer(graph, initial, params).optimize()`); jaxframes runs `lsq.solve` with each
`--methods` (its own jit), float64, timed warm after a first call (compile reported
separately). Both stop when a step decreases the cost by at most `--tolerance` relative
(GTSAM's `relativeErrorTol`, our `cost_tolerance`). Both final costs are GTSAM's `graph.error`
of the returned poses; "gap" is the relative excess over the lowest of them. One process, best
of `--repeats`.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

import gtsam  # noqa: E402

import jaxframes as jf  # noqa: E402
from jaxframes import lsq  # noqa: E402

_PRIOR = 1e4 * np.eye(6)


def _problem(name: str):
    """GTSAM's graph and initial values from its loader, and the same problem for jaxframes
    from `jaxframes.io`'s readers (g2o or TORO's EDGE3 text)."""
    path = gtsam.findExampleDataFile(name)
    graph, initial = gtsam.readG2o(path, True)
    with open(path) as f:
        tag = f.readline().split()[0]
    pg = (
        jf.io.read_g2o(path)
        if tag.startswith(("VERTEX_SE3", "EDGE_SE3"))
        else (jf.io.read_toro3d(path))
    )
    keys = [int(k) for k in pg.ids]
    T0 = (
        pg.poses
        if pg.poses is not None
        else lsq.chain_odometry(pg.edges, pg.measurements, len(keys))
    )
    if not initial.size():
        for k, T in zip(keys, T0, strict=True):
            initial.insert(k, gtsam.Pose3(T))
    graph.add(
        gtsam.PriorFactorPose3(
            keys[0], gtsam.Pose3(T0[0]), gtsam.noiseModel.Gaussian.Information(_PRIOR)
        )
    )
    factors = [
        lsq.between("poses", pg.edges[:, 0], pg.edges[:, 1], pg.measurements, pg.information),
        lsq.prior("poses", np.array([0]), T0[:1], _PRIOR[None]),
    ]
    return graph, initial, keys, T0, factors


def _gtsam_error(graph, keys, T) -> float:
    values = gtsam.Values()
    for k, pose in zip(keys, np.asarray(T), strict=True):
        values.insert(k, gtsam.Pose3(pose))
    return graph.error(values)


def _run_gtsam(kind: str, graph, initial, tolerance: float):
    if kind == "LM":
        params = gtsam.LevenbergMarquardtParams()
        make = gtsam.LevenbergMarquardtOptimizer
    elif kind == "Dogleg":
        params = gtsam.DoglegParams()
        make = gtsam.DoglegOptimizer
    else:
        params = gtsam.GaussNewtonParams()
        make = gtsam.GaussNewtonOptimizer
    params.setRelativeErrorTol(tolerance)
    params.setAbsoluteErrorTol(0.0)
    params.setMaxIterations(200)
    start = time.perf_counter()
    optimizer = make(graph, initial, params)
    result = optimizer.optimize()
    return time.perf_counter() - start, graph.error(result), optimizer.iterations()


def bench(
    name: str, repeats: int, methods: list[str], solvers: list[str], tolerance: float
) -> list[dict]:
    graph, initial, keys, T0, factors = _problem(name)
    rows = []
    print(
        f"{name}: {len(keys)} poses, {graph.size() - 1} edges, initial error "
        f"{graph.error(initial):.6g}",
        flush=True,
    )
    for method, solver in [(m, s) for m in methods for s in solvers]:

        def run():
            return jax.block_until_ready(
                lsq.solve(
                    {"poses": T0},
                    factors,
                    method=method,
                    linear_solver=solver,
                    max_iterations=200,
                    cost_tolerance=tolerance,
                )
            )

        start = time.perf_counter()
        result = run()
        first = time.perf_counter() - start
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            result = run()
            times.append(time.perf_counter() - start)
        rows.append(
            {
                "file": name,
                "who": f"jaxframes lsq {method} ({solver})",
                "s": min(times),
                "first_call_s": first,
                "error": _gtsam_error(graph, keys, result.values["poses"]),
                "iterations": int(result.iterations),
                "cg": int(result.linear_iterations),
                "status": jf.pose.Status(int(result.status)).name,
            }
        )
        print(rows[-1], flush=True)
    for kind in ("LM", "Dogleg", "GN"):
        best = None
        for _ in range(repeats):
            t, error, iterations = _run_gtsam(kind, graph, initial, tolerance)
            best = t if best is None else min(best, t)
        rows.append(
            {
                "file": name,
                "who": f"GTSAM {kind}",
                "s": best,
                "error": error,
                "iterations": iterations,
            }
        )
        print(rows[-1], flush=True)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--files", nargs="*", default=["sphere2500.txt"])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--methods", nargs="*", default=["lm", "dogleg"])
    parser.add_argument("--solvers", nargs="*", default=["cholesky"])
    parser.add_argument("--tolerance", type=float, default=1e-10)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    args = parser.parse_args()
    print(
        {
            "platform": platform.platform(),
            "cpus": len(jax.devices()),
            "jax": jax.__version__,
            "device": jax.devices()[0].platform,
        }
    )
    rows = []
    for name in args.files:
        rows += bench(name, args.repeats, args.methods, args.solvers, args.tolerance)
    print(
        f"\ntolerance {args.tolerance:g}\n| file | optimiser | s (warm) | first call s | "
        "GTSAM error of the result | gap | iterations |\n| --- | --- | ---: | ---: | ---: | ---: "
        "| ---: |"
    )
    for r in rows:
        first = f"{r['first_call_s']:.2f}" if "first_call_s" in r else "-"
        best = min(x["error"] for x in rows if x["file"] == r["file"])
        print(
            f"| {r['file']} | {r['who']} | {r['s']:.3f} | {first} | {r['error']:.10g} | "
            f"{r['error'] / best - 1:.1e} | {r['iterations']} |"
        )
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "lsq.json").write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
