"""Pose-graph optimisation: read a graph, chain its odometry, optimise, plot before and after.

With GTSAM installed (`pip install gtsam`) it reads one of the graphs GTSAM ships
(`--file`, default `pose3example-grid.txt`; `sphere2500.txt` takes minutes here; the planar
`w100.graph`, `w10000.graph` and `pose2example.txt` are SE(2) graphs); otherwise, or with
`--generate`, it builds a noisy graph on a helix: odometry between consecutive poses and loop
closures between poses one turn apart. Then it

  1. reads the file with `jf.io.read_g2o` / `jf.io.read_toro3d` / `jf.io.read_toro2d` (or
     builds the graph),
  2. starts from the file's vertices, or from the chained odometry when there are none
     (`jf.lsq.chain_odometry`), holding the first pose fixed; a planar graph's poses are
     SE(2) variables (`kinds={"poses": "se2"}`),
  3. optimises with `jf.lsq.solve` (Powell's dogleg, `--method lm` for Levenberg-Marquardt;
     between factors `log(Z^-1 T_i^-1 T_j)` weighted by the information matrices),
  4. prints the cost before and after, the iterations and the status, and checks that the
     optimum is a stationary point (its largest gradient entry below 1e-6 (1 + cost)),
  5. with `--gtsam`, optimises the same graph with GTSAM's Levenberg-Marquardt (the first pose
     held by `NonlinearEqualityPose2` / `Pose3`) and prints both optima's costs, as GTSAM's
     `graph.error` evaluates them, and their relative difference (the exit status is 1 above
     1e-6),
  6. writes a plot of the positions before and after (`--plot`, needs matplotlib).

    python examples/pose_graph.py
    python examples/pose_graph.py --file sphere2500.txt --plot sphere.png
    python examples/pose_graph.py --file w10000.graph --method lm --initial-damping 1e-9 --gtsam
    python examples/pose_graph.py --generate --poses 400
"""

from __future__ import annotations

import argparse
import sys

import jax
import numpy as np

# Pose graphs are solved in float64, as GTSAM and Ceres solve them.
jax.config.update("jax_enable_x64", True)

import jaxframes as jf  # noqa: E402


def generated(poses: int, seed: int = 0) -> jf.io.PoseGraph:
    """A helix of `poses` frames, 40 per turn; odometry edges k -> k + 1 and loop closures
    k -> k + 40, measured with noise of 0.01 (translation) and 0.005 rad (rotation)."""
    rng = np.random.default_rng(seed)
    turn = 40
    angle = 2 * np.pi * np.arange(poses) / turn
    T = np.tile(np.eye(4), (poses, 1, 1))
    T[:, 0, 3], T[:, 1, 3], T[:, 2, 3] = (
        5 * np.cos(angle),
        5 * np.sin(angle),
        0.05 * np.arange(poses),
    )
    T[:, :3, :3] = np.asarray(jf.so3.exp(np.stack([0 * angle, 0 * angle, angle], axis=-1)))
    edges = [(k, k + 1) for k in range(poses - 1)] + [(k, k + turn) for k in range(poses - turn)]
    edges = np.array(edges)
    noise = rng.normal(size=(len(edges), 6)) * np.array([0.01] * 3 + [0.005] * 3)
    Z = np.linalg.inv(T[edges[:, 0]]) @ T[edges[:, 1]] @ np.asarray(jf.se3.exp(noise))
    information = np.tile(np.diag([1e4] * 3 + [4e4] * 3), (len(edges), 1, 1))
    return jf.io.PoseGraph(
        ids=np.arange(poses), poses=None, edges=edges, measurements=Z, information=information
    )


def read(name: str) -> jf.io.PoseGraph:
    import gtsam

    path = gtsam.findExampleDataFile(name)
    with open(path) as f:
        tag = f.readline().split()[0]
    if tag.startswith(("VERTEX_SE", "EDGE_SE")):
        return jf.io.read_g2o(path)
    return jf.io.read_toro2d(path) if tag in ("VERTEX2", "EDGE2") else jf.io.read_toro3d(path)


def gtsam_costs(graph: jf.io.PoseGraph, start, optimum) -> tuple[float, float]:
    """GTSAM's `graph.error` of its own Levenberg-Marquardt optimum and of `optimum`, on the
    same graph: between factors with the same information, the first pose held fixed."""
    import gtsam

    planar = graph.planar
    Pose = gtsam.Pose2 if planar else gtsam.Pose3
    Between = gtsam.BetweenFactorPose2 if planar else gtsam.BetweenFactorPose3

    def pose(T):
        T = np.asarray(T, np.float64)
        return Pose(T[0, 2], T[1, 2], np.arctan2(T[1, 0], T[0, 0])) if planar else Pose(T)

    factors = gtsam.NonlinearFactorGraph()
    # GTSAM orders Pose3 tangents (omega, v): the information swaps its halves.
    order = np.arange(3) if planar else np.array([3, 4, 5, 0, 1, 2])
    for (i, j), Z, W in zip(graph.edges, graph.measurements, graph.information, strict=True):
        noise = gtsam.noiseModel.Gaussian.Information(W[order][:, order])
        factors.add(Between(int(i), int(j), pose(Z), noise))
    Equality = gtsam.NonlinearEqualityPose2 if planar else gtsam.NonlinearEqualityPose3
    factors.add(Equality(0, pose(start[0])))
    initial, ours = gtsam.Values(), gtsam.Values()
    for k in range(len(start)):
        initial.insert(k, pose(start[k]))
        ours.insert(k, pose(optimum[k]))
    params = gtsam.LevenbergMarquardtParams()
    params.setRelativeErrorTol(1e-12)
    params.setAbsoluteErrorTol(1e-12)
    params.setMaxIterations(200)
    theirs = gtsam.LevenbergMarquardtOptimizer(factors, initial, params).optimize()
    return factors.error(theirs), factors.error(ours)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--file", default="pose3example-grid.txt", help="a GTSAM data file")
    parser.add_argument("--generate", action="store_true", help="a generated helix graph")
    parser.add_argument("--poses", type=int, default=200, help="poses of the generated graph")
    parser.add_argument("--max-iterations", type=int, default=200)
    parser.add_argument("--method", choices=jf.lsq.METHODS, default="dogleg")
    parser.add_argument(
        "--initial-damping", type=float, default=1e-4, help="the first Marquardt damping (lm)"
    )
    parser.add_argument("--gtsam", action="store_true", help="compare with GTSAM's optimum")
    parser.add_argument("--plot", help="write a plot of the positions to this file")
    args = parser.parse_args(argv)

    try:
        import gtsam  # noqa: F401

        have_data = not args.generate
    except ImportError:
        have_data = False
    graph = read(args.file) if have_data else generated(args.poses)
    name = args.file if have_data else f"generated helix ({args.poses} poses)"
    n, m = len(graph.ids), len(graph.edges)
    start = graph.poses
    if start is None:
        start = jf.lsq.chain_odometry(graph.edges, graph.measurements, n)
    fixed = graph.fixed.copy()
    fixed[0] = True
    factors = [
        jf.lsq.between(
            "poses", graph.edges[:, 0], graph.edges[:, 1], graph.measurements, graph.information
        )
    ]
    print(f"{name}: {n} poses, {m} edges")
    result = jf.lsq.solve(
        {"poses": start},
        factors,
        fixed={"poses": fixed},
        kinds={"poses": "se2"} if graph.planar else None,
        method=args.method,
        max_iterations=args.max_iterations,
        initial_damping=args.initial_damping,
    )
    status = jf.pose.Status(int(result.status)).name
    initial = float(result.cost_history[0])  # the first iteration evaluates the start
    print(f"cost before {initial:.6g}, after {float(result.cost):.10g}")
    print(f"{int(result.iterations)} iterations, status {status}")
    # At the optimum the gradient vanishes, relative to the cost's own scale.
    stationary = float(result.gradient_norm) <= 1e-6 * (1 + float(result.cost))
    print(f"largest gradient entry {float(result.gradient_norm):.3g}: stationary {stationary}")
    equal = True
    if args.gtsam and have_data:
        theirs, ours = gtsam_costs(graph, np.asarray(start), np.asarray(result.values["poses"]))
        equal = abs(ours - theirs) <= 1e-6 * theirs
        print(
            f"GTSAM's graph.error: its optimum {theirs:.10g}, ours {ours:.10g} "
            f"(relative difference {(ours - theirs) / theirs:.2g}; within 1e-6: {equal})"
        )
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        figure = plt.figure(figsize=(10, 5))
        for k, (title, T) in enumerate((("start", start), ("optimised", result.values["poses"]))):
            T = np.asarray(T)
            if graph.planar:
                axes = figure.add_subplot(1, 2, k + 1)
                axes.plot(T[:, 0, 2], T[:, 1, 2], lw=0.6)
                axes.set_aspect("equal")
            else:
                axes = figure.add_subplot(1, 2, k + 1, projection="3d")
                axes.plot(T[:, 0, 3], T[:, 1, 3], T[:, 2, 3], lw=0.6)
            cost = initial if k == 0 else float(result.cost)
            axes.set_title(f"{title}: cost {cost:.4g}")
        figure.tight_layout()
        figure.savefig(args.plot, dpi=120)
        print(f"plot: {args.plot}")
    return 0 if bool(result.ok) and stationary and equal else 1


if __name__ == "__main__":
    sys.exit(main())
