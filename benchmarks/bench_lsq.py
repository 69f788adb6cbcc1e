"""Pose-graph optimisation: jaxframes' `lsq.solve` against GTSAM's optimisers on GTSAM's own data.

Usage:
    python benchmarks/bench_lsq.py                      # sphere2500 (2500 poses, 4949 edges)
    python benchmarks/bench_lsq.py --files pose3example-grid.txt sphere2500.txt
    python benchmarks/bench_lsq.py --batch 256 --poses 100   # many small graphs in one call
    python benchmarks/bench_lsq.py --parts              # the sparse Cholesky's parts
    python benchmarks/bench_lsq.py --memory             # XLA's memory against the Jacobian's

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
import itertools
import json
import os
import platform
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

import gtsam  # noqa: E402
from _memory import solve_memory  # noqa: E402
from _timing import median_seconds  # noqa: E402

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


def _batch_problems(count: int, poses: int, seed: int = 0):
    """`count` graphs of one structure: random walks of `poses` frames, odometry k -> k + 1 and
    loop closures k -> k - 10 at every fifth k, measured with noise of 0.02 (translation) and
    0.01 rad (rotation); initial poses from the chained odometry."""
    rng = np.random.default_rng(seed)
    edges = [(k, k + 1) for k in range(poses - 1)] + [(k - 10, k) for k in range(10, poses, 5)]
    edges = np.array(edges)
    steps = np.concatenate(
        [
            rng.normal(size=(count, poses, 3)) * 0.3 + [1.0, 0, 0],
            rng.normal(size=(count, poses, 3)) * 0.1,
        ],
        axis=-1,
    )
    T = np.array(jf.se3.exp(steps))
    T[:, 0] = np.eye(4)
    for k in range(1, poses):
        T[:, k] = T[:, k - 1] @ T[:, k]
    noise = rng.normal(size=(count, len(edges), 6)) * np.array([0.02] * 3 + [0.01] * 3)
    Z = np.linalg.inv(T[:, edges[:, 0]]) @ T[:, edges[:, 1]] @ np.asarray(jf.se3.exp(noise))
    information = np.diag([2500.0] * 3 + [1e4] * 3)
    T0 = np.stack([lsq.chain_odometry(edges, Z[b], poses) for b in range(count)])
    return edges, Z, information, T0


def bench_batch(count: int, poses: int, repeats: int, tolerance: float) -> list[dict]:
    """jaxframes' dogleg on all graphs in one jitted call, vmapped and mapped by `lax.map`
    (one problem after another inside the program), against GTSAM's optimisers in a loop
    (their `optimize()` calls timed; building the graphs is not)."""
    edges, Z, information, T0 = _batch_problems(count, poses)
    info = np.broadcast_to(information, (len(edges), 6, 6))
    prior = _PRIOR[None]

    def one(T0_, Z_):
        factors = [
            lsq.between("poses", edges[:, 0], edges[:, 1], Z_, info),
            lsq.prior("poses", np.array([0]), T0_[:1], prior),
        ]
        return lsq.solve(
            {"poses": T0_},
            factors,
            method="dogleg",
            linear_solver="cholesky",
            cost_tolerance=tolerance,
        )

    batched = {
        "vmap": jax.jit(jax.vmap(one)),
        "lax.map": jax.jit(lambda T, Z: jax.lax.map(lambda args: one(*args), (T, Z))),
    }
    runs = {}
    for how, solve_all in batched.items():
        start = time.perf_counter()
        result = jax.block_until_ready(solve_all(T0, Z))
        first = time.perf_counter() - start
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            result = jax.block_until_ready(solve_all(T0, Z))
            times.append(time.perf_counter() - start)
        runs[how] = result, min(times), first
    # GTSAM's tangent order is (omega, v): the same information with its blocks swapped.
    swap = np.roll(np.eye(6), 3, axis=0)
    noise = gtsam.noiseModel.Gaussian.Information(swap @ information @ swap.T)
    graphs, initials = [], []
    for b in range(count):
        graph, initial = gtsam.NonlinearFactorGraph(), gtsam.Values()
        for (i, j), Z_ij in zip(edges, Z[b], strict=True):
            graph.add(gtsam.BetweenFactorPose3(int(i), int(j), gtsam.Pose3(Z_ij), noise))
        graph.add(
            gtsam.PriorFactorPose3(
                0, gtsam.Pose3(T0[b, 0]), gtsam.noiseModel.Gaussian.Information(_PRIOR)
            )
        )
        for k in range(poses):
            initial.insert(k, gtsam.Pose3(T0[b, k]))
        graphs.append(graph)
        initials.append(initial)
    label = f"{count} graphs of {poses} poses"
    rows = []
    for how, (result, best, first) in runs.items():
        poses_of = result.values["poses"]
        ours = [_gtsam_error(graphs[b], range(poses), poses_of[b]) for b in range(count)]
        rows.append(
            {
                "file": label,
                "who": f"jaxframes lsq dogleg (cholesky), {how}",
                "s": best,
                "first_call_s": first,
                "error": float(np.sum(ours)),
                "iterations": int(np.max(result.iterations)),
            }
        )
        print(rows[-1], flush=True)
    for kind in ("LM", "Dogleg"):
        best, errors, iterations = None, [], []
        for _ in range(repeats):
            total, errors, iterations = 0.0, [], []
            for graph, initial in zip(graphs, initials, strict=True):
                t, error, its = _run_gtsam(kind, graph, initial, tolerance)
                total += t
                errors.append(error)
                iterations.append(its)
            best = total if best is None else min(best, total)
        rows.append(
            {
                "file": label,
                "who": f"GTSAM {kind}, a loop",
                "s": best,
                "error": float(np.sum(errors)),
                "iterations": int(np.max(iterations)),
            }
        )
        print(rows[-1], flush=True)
    return rows


def bench_parts(name: str, repeats: int) -> None:
    """The sparse Cholesky's parts on one file's pattern (the Jacobians random, as the time
    depends on the pattern only): compile, assembly, assembly + factorisation, all three."""
    from jaxframes import _lsq, _sparse

    graph, initial, keys, T0, factors = _problem(name)
    edges = np.stack(factors[0].indices, axis=1)
    n = len(keys)
    start = time.perf_counter()
    pattern = _sparse.analyse(np.full(n, 6), [edges, np.array([[0]])], [(6, 6), (6,)])
    analysed = time.perf_counter() - start
    shape, index = pattern.shape, pattern.index
    rng = np.random.default_rng(0)
    J = rng.normal(size=(len(edges), 6, 12))
    blocks = [np.einsum("mrd,mre->mde", J, J), 1e4 * np.eye(6)[None]]
    rhs = rng.normal(size=6 * n)

    def assembled(blocks, index):
        buffer = _sparse.assemble(shape, index, blocks)
        return buffer.at[index["diagonal"]].add(1e-3, mode="promise_in_bounds")

    def parts(upto):
        def run(blocks, rhs, index):
            buffer = assembled(blocks, index)
            if upto == "assemble":
                return buffer[:1]
            factor = _sparse.factorise(shape, index, buffer)
            if upto == "factorise":
                return sum(jnp.sum(L11[:, 0, 0]) + jnp.sum(L21[:, :1]) for L11, L21 in factor)
            return _sparse.solve(shape, index, factor, rhs)

        return jax.jit(run)

    print(
        f"{name}: analysed in {analysed:.2f} s, {len(shape.levels)} front batches, factor "
        f"{pattern.factor_entries:.3g} entries, buffer {shape.buffer:.3g}"
    )
    # The between factors' residuals and Jacobians at the start, as one iteration computes them.
    linearise = jax.jit(jax.vmap(_lsq._between_linearise))
    args = (T0[edges[:, 0]], T0[edges[:, 1]], factors[0].data)
    seconds = median_seconds(linearise, args, max(repeats, 5))
    print(f"  between linearisation ({len(edges)} factors): median {1e3 * seconds:.1f} ms")
    for upto in ("assemble", "factorise", "solve"):
        run = parts(upto)
        start = time.perf_counter()
        compiled = run.lower(blocks, rhs, index).compile()
        compile_s = time.perf_counter() - start
        jax.block_until_ready(compiled(blocks, rhs, index))
        times = []
        for _ in range(max(repeats, 5)):
            start = time.perf_counter()
            jax.block_until_ready(compiled(blocks, rhs, index))
            times.append(time.perf_counter() - start)
        print(
            f"  up to {upto}: median {1e3 * np.median(times):.1f} ms, best "
            f"{1e3 * min(times):.1f} ms, compile {compile_s:.1f} s",
            flush=True,
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--files", nargs="*", default=["sphere2500.txt"])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--methods", nargs="*", default=["lm", "dogleg"])
    parser.add_argument("--solvers", nargs="*", default=["cholesky"])
    parser.add_argument("--tolerance", type=float, default=1e-10)
    parser.add_argument("--batch", type=int, default=0, help="graphs in one call (0: files)")
    parser.add_argument("--poses", type=int, default=100, help="poses per batched graph")
    parser.add_argument(
        "--parts", action="store_true", help="time the sparse Cholesky's parts on --files"
    )
    parser.add_argument(
        "--memory", action="store_true", help="XLA's memory of the solve on --files"
    )
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    args = parser.parse_args()
    print(
        {
            "platform": platform.platform(),
            "devices": len(jax.devices()),
            "cores": os.cpu_count(),
            "jax": jax.__version__,
            "device": jax.devices()[0].platform,
        }
    )
    if args.parts:
        for name in args.files:
            bench_parts(name, args.repeats)
        return
    if args.memory:
        for name in args.files:
            _, _, _, T0, factors = _problem(name)
            for method, solver in itertools.product(args.methods, args.solvers):
                memory = solve_memory({"poses": T0}, factors, method=method, linear_solver=solver)
                total = sum(v for k, v in memory.items() if k != "jacobian_bytes")
                print(
                    f"{name} {method} {solver}: Jacobian {memory['jacobian_bytes'] / 1e6:.1f} MB, "
                    f"XLA arguments + outputs + temporaries {total / 1e6:.1f} MB ({memory})"
                )
        return
    rows = []
    if args.batch:
        rows += bench_batch(args.batch, args.poses, args.repeats, args.tolerance)
    else:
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
