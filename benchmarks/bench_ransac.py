"""Absolute pose with outliers: jaxframes' `pose.ransac` against OpenCV's `solvePnPRansac`
(AP3P) and COLMAP's LO-RANSAC (`pycolmap.estimate_and_refine_absolute_pose`), one process.

    python benchmarks/bench_ransac.py                      # 100 problems per outlier ratio
    python benchmarks/bench_ransac.py --problems 1000 --ratios 0.5 0.9
    python benchmarks/bench_ransac.py --ratios --mixed   # one batch of mixed ratios
    python benchmarks/bench_ransac.py --ratios --uniform # no inliers at all: poses reported
    python benchmarks/bench_ransac.py --problems 1000 --ratios 0.9 --seed 1 --key 101 \
        --solvers jaxframes colmap

Problems: 200 points at depths 4-8 over a 640x480 image (f = 600 px), 1 px noise, the outliers
uniform over the image; the inlier threshold 4 px for all three; success = rotation error
below 1 degree. jaxframes solves all problems of a ratio in one batched call (float32, JAX's
default, and float64), warm (compile timed apart), and one problem per call (float32, the
median over 20 calls); OpenCV and COLMAP loop over them (their median call is the
single-problem time).
"""

from __future__ import annotations

import argparse
import time

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pycolmap

import jaxframes as jf

jax.config.update("jax_enable_x64", True)
K = np.array([[600.0, 0.0, 320.0], [0.0, 600.0, 240.0], [0.0, 0.0, 1.0]])
N = 200
THRESHOLD = 4.0


def problems(count: int, outliers: float, seed: int = 0):
    """(T, X, uv, inlier) for `count` problems; the first `outliers * N` pixels are outliers."""
    rng = np.random.default_rng(seed)
    R = np.asarray(jf.so3.exp(jnp.asarray(0.3 * rng.normal(size=(count, 3)))))
    t = 0.5 * rng.normal(size=(count, 3))
    uv = rng.uniform([0, 0], [640, 480], size=(count, N, 2))
    depth = rng.uniform(4, 8, size=(count, N))
    X_cam = np.concatenate([(uv - K[:2, 2]) / 600 * depth[..., None], depth[..., None]], -1)
    X = np.einsum("bji,bnj->bni", R, X_cam - t[:, None])
    pixels = uv + rng.normal(size=uv.shape)
    bad = int(outliers * N)
    pixels[:, :bad] = rng.uniform([0, 0], [640, 480], size=(count, bad, 2))
    T = np.zeros((count, 4, 4))
    T[:, :3, :3], T[:, :3, 3], T[:, 3, 3] = R, t, 1.0
    return T, X, pixels, np.arange(N) >= bad


def mixed_problems(count: int):
    """`problems` of two kinds in one batch: nine in ten at 30 % outliers, the rest at 90 %
    (the hard ones last)."""
    hard = count // 10
    parts = [problems(count - hard, 0.3, seed=1), problems(hard, 0.9, seed=2)]
    T, X, uv, _ = (np.concatenate(a) for a in zip(*parts, strict=True))
    truth = np.concatenate([np.broadcast_to(p[3], p[2].shape[:2]) for p in parts])
    return T, X, uv, truth


def _errors(T_est, T):
    R = T_est[..., :3, :3] @ np.swapaxes(T[..., :3, :3], -1, -2)
    angle = np.degrees(np.arccos(np.clip((np.trace(R, axis1=-2, axis2=-1) - 1) / 2, -1, 1)))
    return angle, np.linalg.norm(T_est[..., :3, 3] - T[..., :3, 3], axis=-1)


def _row(who, T_est, found, inliers, truth, T, seconds, compile_s=None):
    angle, translation = _errors(T_est, T)
    success = found & (angle < 1.0)
    true = np.broadcast_to(truth, inliers.shape)
    hits = (inliers & true).sum()
    return {
        "who": who,
        "success": success.mean(),
        "rot_deg": np.median(np.where(found, angle, np.inf)),
        "trans": np.median(np.where(found, translation, np.inf)),
        "recall": hits / max(true.sum(), 1),
        "precision": hits / max(inliers.sum(), 1),
        "ms": 1e3 * seconds / len(T),
        "latency_ms": None,
        "compile_s": compile_s,
    }


def uniform_problems(count: int, n: int, seed: int = 9):
    """(X, uv) for `count` problems of `n` world points (`N(0, 1)` about depth 6) and pixels
    uniform over the image, unrelated to them: every point an outlier."""
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(count, n, 3)) + np.array([0.0, 0.0, 6.0])
    return X, rng.uniform([0, 0], [640, 480], size=(count, n, 2))


def run_jaxframes(dtype, T, X, uv, truth, repeats, key=0):
    args = (K.astype(dtype), X.astype(dtype), uv.astype(dtype))
    key = jax.random.key(key)
    start = time.perf_counter()
    jax.block_until_ready(jf.pose.ransac(*args, key=key, threshold=THRESHOLD))
    first = time.perf_counter() - start
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        result = jax.block_until_ready(jf.pose.ransac(*args, key=key, threshold=THRESHOLD))
        best = min(best, time.perf_counter() - start)
    T_est = np.asarray(result.T_cam_world, np.float64)
    name = f"jaxframes ransac {np.dtype(dtype).name}, batched"
    return _row(
        name, T_est, np.asarray(result.ok), np.asarray(result.inliers), truth, T, best, first - best
    )


def run_jaxframes_single(dtype, T, X, uv, truth, count=20):
    """One problem per call, as a user solving frames one at a time: the median over `count`
    problems (each call warm: the program is compiled once for the shape)."""
    key = jax.random.key(0)
    args = (K.astype(dtype), X.astype(dtype), uv.astype(dtype))
    jax.block_until_ready(jf.pose.ransac(args[0], args[1][0], args[2][0], key=key))
    times, poses, found, inliers = [], [], [], []
    count = min(count, len(T))
    for k in range(count):
        start = time.perf_counter()
        result = jf.pose.ransac(args[0], args[1][k], args[2][k], key=key, threshold=THRESHOLD)
        result = jax.block_until_ready(result)
        times.append(time.perf_counter() - start)
        poses.append(np.asarray(result.T_cam_world, np.float64))
        found.append(bool(result.ok))
        inliers.append(np.asarray(result.inliers))
    name = f"jaxframes ransac {np.dtype(dtype).name}, one problem per call"
    row = _row(name, np.stack(poses), np.array(found), np.stack(inliers), truth, T[:count], 0.0)
    row["ms"], row["latency_ms"] = None, 1e3 * float(np.median(times))
    return row


def _loop(name, solve, T, X, uv, truth):
    """A peer's loop over the problems: `solve(X_k, uv_k)` gives `(T_cam_world (3, 4), inlier
    mask)` or None; each call timed (the total and the median call)."""
    T_est, found, inliers = (
        np.tile(np.eye(4), (len(T), 1, 1)),
        np.zeros(len(T), bool),
        np.zeros(uv.shape[:2], bool),
    )
    times = []
    for k in range(len(T)):
        start = time.perf_counter()
        result = solve(X[k], uv[k])
        times.append(time.perf_counter() - start)
        if result is not None:
            T_est[k, :3], inliers[k] = result
            found[k] = True
    row = _row(name, T_est, found, inliers, truth, T, sum(times))
    row["latency_ms"] = 1e3 * float(np.median(times))
    return row


def run_opencv(T, X, uv, truth):
    def solve(X_k, uv_k):
        ok, r, t, idx = cv2.solvePnPRansac(
            X_k,
            uv_k,
            K,
            None,
            iterationsCount=10000,
            reprojectionError=THRESHOLD,
            confidence=0.9999,
            flags=cv2.SOLVEPNP_AP3P,
        )
        if not ok:
            return None
        mask = np.zeros(len(X_k), bool)
        mask[idx.ravel()] = True
        return np.column_stack([cv2.Rodrigues(r)[0], t.ravel()]), mask

    return _loop("OpenCV solvePnPRansac AP3P, a loop", solve, T, X, uv, truth)


def _colmap_solver(threshold: float = THRESHOLD):
    """`solve(X_k, uv_k)` for `_loop` by COLMAP's LO-RANSAC and refinement."""
    # COLMAP puts the centre of the top-left pixel at (0.5, 0.5).
    camera = pycolmap.Camera(
        model="PINHOLE", width=640, height=480, params=[600, 600, 320.5, 240.5]
    )
    options = pycolmap.AbsolutePoseEstimationOptions()
    options.ransac.max_error = threshold

    def solve(X_k, uv_k):
        result = pycolmap.estimate_and_refine_absolute_pose(uv_k + 0.5, X_k, camera, options)
        if result is None:
            return None
        return result["cam_from_world"].matrix(), np.asarray(result["inlier_mask"])

    return solve


def run_colmap(T, X, uv, truth):
    solve = _colmap_solver()
    return _loop("COLMAP estimate_and_refine_absolute_pose, a loop", solve, T, X, uv, truth)


def run_uniform() -> None:
    """Problems without a single inlier (`uniform_problems`): how many each solver reports a
    pose for (jaxframes float32 batched, with its default `min_inliers` and with 6)."""
    print("| points | threshold px | problems | solver | poses reported |")
    print("| ---: | ---: | ---: | --- | ---: |")
    for n, threshold, count in (
        (200, 4.0, 1000),
        (1000, 4.0, 200),
        (200, 12.0, 300),
        (50, 4.0, 300),
    ):
        X, uv = uniform_problems(count, n)
        args = (K.astype(np.float32), X.astype(np.float32), uv.astype(np.float32))
        counts = {}
        for label, fewest in (("default", None), ("6", 6)):
            result = jf.pose.ransac(
                *args, key=jax.random.key(1), threshold=threshold, min_inliers=fewest
            )
            counts[f"jaxframes ransac float32, min_inliers {label}"] = int(np.sum(result.ok))
        solve = _colmap_solver(threshold)
        counts["COLMAP estimate_and_refine_absolute_pose"] = sum(
            solve(X[k], uv[k]) is not None for k in range(count)
        )
        for who, poses in counts.items():
            print(f"| {n} | {threshold:g} | {count} | {who} | {poses} |", flush=True)


def _ms(value) -> str:
    return "-" if value is None else f"{value:.2f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--problems", type=int, default=100)
    parser.add_argument("--ratios", type=float, nargs="*", default=[0.0, 0.5, 0.8, 0.9])
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument(
        "--mixed", action="store_true", help="also one batch of 30 %% and 90 %% outlier problems"
    )
    parser.add_argument("--uniform", action="store_true", help="also problems without inliers")
    parser.add_argument("--seed", type=int, default=0, help="the problems' random seed")
    parser.add_argument("--key", type=int, default=0, help="jaxframes' batched ransac key")
    solvers = ["jaxframes", "jaxframes64", "single", "opencv", "colmap"]
    parser.add_argument("--solvers", nargs="*", choices=solvers, default=solvers)
    args = parser.parse_args()
    print(f"{args.problems} problems per ratio, {jax.devices()[0].device_kind}")
    columns = "outliers | solver | success | rot err deg (median) | trans err (median) | recall"
    print(f"| {columns} | precision | ms/problem | ms one problem (median) | compile s |")
    print("| ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    sets = [(f"{r:.0%}", lambda r=r: problems(args.problems, r, args.seed)) for r in args.ratios]
    if args.mixed:
        sets.append(("90 % at 30 %, 10 % at 90 %", lambda: mixed_problems(args.problems)))
    for label, make in sets:
        T, X, uv, truth = make()
        runs = {
            "jaxframes": lambda: run_jaxframes(np.float32, T, X, uv, truth, args.repeats, args.key),
            "jaxframes64": lambda: run_jaxframes(
                np.float64, T, X, uv, truth, args.repeats, args.key
            ),
            "single": lambda: run_jaxframes_single(np.float32, T, X, uv, truth),
            "opencv": lambda: run_opencv(T, X, uv, truth),
            "colmap": lambda: run_colmap(T, X, uv, truth),
        }
        # One problem per call only for one ratio (the mixed batch is about batches).
        rows = [
            runs[name]()
            for name in solvers
            if name in args.solvers and (name != "single" or truth.ndim == 1)
        ]
        for r in rows:
            # Later ratios reuse the first one's compiled program.
            cached = r["compile_s"] is None or r["compile_s"] < 2.0
            compile_s = "-" if cached else f"{r['compile_s']:.1f}"
            print(
                f"| {label} | {r['who']} | {r['success']:.1%} | {r['rot_deg']:.4f} | "
                f"{r['trans']:.5f} | {r['recall']:.3f} | {r['precision']:.3f} | "
                f"{_ms(r['ms'])} | {_ms(r['latency_ms'])} | {compile_s} |",
                flush=True,
            )
    if args.uniform:
        run_uniform()


if __name__ == "__main__":
    main()
