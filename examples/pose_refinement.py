"""Camera pose from correspondences with outliers: ransac -> robust Levenberg-Marquardt.

With no arguments it builds a deterministic synthetic scene (a 640x480 camera, 100 points 4-8 m
in front of it, 1 px pixel noise, 50% outliers uniform over the image), then

  1. `jf.pose.ransac` finds a pose and its inliers (LO-RANSAC over P3P samples),
  2. `jf.pose.refine` refines that pose on all points with a robust (Cauchy) loss,
  3. an optax Adam optimiser refines the same start on SE(3) through `jf.optim`,
  4. for comparison, the closed-form `jf.pose.pnp` on all points and its plain L2
     refinement (the outliers pull both away),

prints a table (iterations, RMS reprojection error over the inliers, rotation and translation
error against the ground truth), the inlier precision and recall of ransac, and writes a
convergence plot. `--outliers` sets the ratio; `--batch N` solves N problems in one call and
reports problems per second. Everything runs on the CPU in well under a minute.

    python examples/pose_refinement.py
    python examples/pose_refinement.py --outliers 0.8
    python examples/pose_refinement.py --batch 2000 --plot convergence.png
"""

from __future__ import annotations

import argparse
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

import jaxframes as jf

WIDTH, HEIGHT = 640, 480


def make_scene(rng: np.random.Generator, n_points: int, noise_px: float, outliers: float):
    """A random camera pose and world points that project into the image, with noise."""
    K = np.array([[520.0, 0.0, 319.5], [0.0, 520.0, 239.5], [0.0, 0.0, 1.0]])
    # Points in the camera frame, inside the field of view, 4-8 m deep.
    depth = rng.uniform(4.0, 8.0, n_points)
    pixels_true = rng.uniform([20, 20], [WIDTH - 20, HEIGHT - 20], (n_points, 2))
    xy = (pixels_true - K[:2, 2]) / np.diag(K)[:2]
    points_cam = np.column_stack([xy * depth[:, None], depth])
    T_cam_world = np.asarray(
        jf.se3.exp(np.concatenate([rng.normal(0, 1.0, 3), rng.normal(0, 0.5, 3)]))
    )
    points_world = np.asarray(jf.apply(jf.invert_rigid(T_cam_world), points_cam))
    pixels = pixels_true + rng.normal(0, noise_px, pixels_true.shape)
    n_outliers = int(round(outliers * n_points))
    inlier = np.ones(n_points, dtype=bool)
    inlier[rng.choice(n_points, n_outliers, replace=False)] = False
    pixels[~inlier] = rng.uniform([0, 0], [WIDTH, HEIGHT], (n_outliers, 2))  # wrong matches
    return K, T_cam_world, points_world, pixels, inlier


def pose_errors(T_est, T_true):
    """Rotation error in degrees and translation error in metres."""
    angle = jf.so3.angle_between(jf.rotation(T_est), jf.rotation(T_true))
    translation = jnp.linalg.norm(jf.translation(T_est) - jf.translation(T_true), axis=-1)
    return np.degrees(np.asarray(angle)), np.asarray(translation)


def inlier_rms(K, T, points_world, pixels, inlier):
    residuals, _ = jf.camera.reprojection_residuals(K, T, points_world, pixels)
    squared = np.sum(np.asarray(residuals) ** 2, axis=-1)
    return float(np.sqrt(np.mean(squared[inlier])))


def adam_refinement(K, T_start, points_world, pixels, steps: int, learning_rate: float):
    """Robust reprojection loss minimised by optax Adam on SE(3); returns pose and history."""

    def loss(T):
        residuals, _ = jf.camera.reprojection_residuals(K, T, points_world, pixels)
        squared = jnp.sum(residuals**2, axis=-1)
        return jnp.mean(4.0 * jnp.log1p(squared / 4.0))  # Cauchy, scale 2 px

    # Tangent steps mix metres and radians; a decaying step size settles the oscillation.
    schedule = optax.exponential_decay(learning_rate, steps, decay_rate=0.01)
    optimizer = jf.optim.se3_optimizer(optax.adam(schedule))

    @jax.jit
    def step(T, state):
        value, grad = jax.value_and_grad(loss)(T)
        T, state = optimizer.update(grad, state, T)
        return T, state, value

    T, state = T_start, optimizer.init(T_start)
    history = []
    for _ in range(steps):
        T, state, value = step(T, state)
        history.append(float(value))
    return T, np.asarray(history)


def run_single(args) -> bool:
    rng = np.random.default_rng(args.seed)
    K, T_true, points_world, pixels, inlier = make_scene(
        rng, args.points, args.noise, args.outliers
    )
    K, points_world, pixels = (jnp.asarray(a) for a in (K, points_world, pixels))

    start = time.perf_counter()
    found = jf.pose.ransac(K, points_world, pixels, key=jax.random.key(args.seed))
    robust = jf.pose.refine(
        K, found.T_cam_world, points_world, pixels, loss="cauchy", loss_scale=2.0
    )
    jax.block_until_ready(robust)
    solve_seconds = time.perf_counter() - start
    initial = jf.pose.pnp(K, points_world, pixels)
    l2 = jf.pose.refine(K, initial.T_cam_world, points_world, pixels)
    T_adam, adam_history = adam_refinement(
        K, found.T_cam_world, points_world, pixels, args.adam_steps, args.learning_rate
    )

    found_inliers = np.asarray(found.inliers)
    hits = int(np.sum(found_inliers & inlier))
    print(
        f"scene: {args.points} points, {args.noise} px noise, "
        f"{100 * (1 - inlier.mean()):.0f}% outliers; ransac status "
        f"{jf.pose.Status(int(found.status)).name} after {int(found.rounds)} samples: "
        f"{int(found.num_inliers)} inliers, precision {hits / max(found_inliers.sum(), 1):.3f}, "
        f"recall {hits / inlier.sum():.3f}"
    )
    rows = [
        ("ransac (LO, inliers)", found.T_cam_world, int(found.rounds), found.status),
        ("refine, cauchy", robust.T_cam_world, int(robust.iterations), robust.status),
        ("optax adam, cauchy", T_adam, args.adam_steps, None),
        ("pnp, all points", initial.T_cam_world, "-", initial.status),
        ("refine pnp, l2", l2.T_cam_world, int(l2.iterations), l2.status),
    ]
    print(
        f"{'method':<20} {'iters':>6} {'RMS px':>9} {'rot err deg':>12} {'trans err m':>12}  status"
        "  (ransac's iterations: samples)"
    )
    for name, T, iterations, status in rows:
        rot, trans = pose_errors(T, T_true)
        rms = inlier_rms(K, T, points_world, pixels, inlier)
        status_name = (
            "-" if status is None or isinstance(status, str) else jf.pose.Status(int(status)).name
        )
        errors = f"{rms:9.4f} {float(rot):12.5f} {float(trans):12.5f}"
        print(f"{name:<20} {iterations!s:>6} {errors}  {status_name}")
    print(f"(inlier RMS; ransac + refine took {solve_seconds:.2f} s including compilation)")

    if args.plot:
        write_plot(args.plot, robust.cost_history, adam_history, len(points_world))

    rot_robust, trans_robust = pose_errors(robust.T_cam_world, T_true)
    ok = bool(found.ok) and bool(robust.ok)
    ok = ok and float(rot_robust) < 0.2 and float(trans_robust) < 0.05
    if not ok:
        print("FAILED: the robust refinement did not reach the ground truth", file=sys.stderr)
    return ok


def write_plot(path, lm_history, adam_history, n_points):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lm = np.asarray(lm_history)
    lm = lm[np.isfinite(lm)] / n_points  # total cost -> mean robust cost per point
    adam = np.asarray(adam_history) / 2  # mean of rho -> mean of rho / 2, as refine's cost
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    ax.semilogy(np.arange(1, len(lm) + 1), lm, "o-", label="refine (Levenberg-Marquardt)")
    ax.semilogy(np.arange(1, len(adam) + 1), adam, "-", label="optax adam on SE(3)")
    ax.set_xscale("log")
    ax.set_xlabel("iteration")
    ax.set_ylabel("mean robust cost per point (px^2)")
    ax.set_title("Pose refinement, Cauchy loss (scale 2 px)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    print(f"convergence plot written to {path}")


def run_batch(args) -> bool:
    rng = np.random.default_rng(args.seed)
    scenes = [make_scene(rng, args.points, args.noise, args.outliers) for _ in range(args.batch)]
    K = jnp.asarray(scenes[0][0])
    T_true = np.stack([s[1] for s in scenes])
    points_world = jnp.asarray(np.stack([s[2] for s in scenes]))
    pixels = jnp.asarray(np.stack([s[3] for s in scenes]))

    def solve(points_world, pixels):
        found = jf.pose.ransac(K, points_world, pixels, key=jax.random.key(args.seed))
        refined = jf.pose.refine(
            K, found.T_cam_world, points_world, pixels, loss="cauchy", loss_scale=2.0
        )
        return found, refined

    # One jit around ransac and refine. On CPU it compiles with the options that `refine` called
    # on its own uses: XLA may then vectorise the sums over the points (benchmarks/NOTES.md,
    # "refine").
    cpu = jax.default_backend() == "cpu"
    solve = jax.jit(solve, compiler_options=jf.pose.CPU_COMPILER_OPTIONS if cpu else None)

    start = time.perf_counter()
    jax.block_until_ready(solve(points_world, pixels))
    compile_seconds = time.perf_counter() - start
    start = time.perf_counter()
    found, result = jax.block_until_ready(solve(points_world, pixels))
    seconds = time.perf_counter() - start
    rot, trans = pose_errors(result.T_cam_world, T_true)
    usable = np.asarray(result.ok) & np.asarray(found.ok)
    truth = np.stack([s[4] for s in scenes])
    found_inliers = np.asarray(found.inliers)
    hits = np.sum(found_inliers & truth)
    print(
        f"{args.batch} problems x {args.points} points: ransac + robust refine in {seconds:.3f} s "
        f"({args.batch / seconds:,.0f} problems/s, first call with compilation "
        f"{compile_seconds:.1f} s)"
    )
    print(
        f"usable (ok) {usable.mean():.1%}; rotation error median {np.median(rot):.4f} deg, "
        f"max {rot.max():.4f}; translation error median {np.median(trans):.4f} m; ransac "
        f"inlier precision {hits / max(found_inliers.sum(), 1):.3f}, recall "
        f"{hits / truth.sum():.3f}"
    )
    return bool(usable.all())


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("--points", type=int, default=100, help="points per problem")
    parser.add_argument("--noise", type=float, default=1.0, help="pixel noise (std, px)")
    parser.add_argument("--outliers", type=float, default=0.5, help="fraction of outliers")
    parser.add_argument("--seed", type=int, default=0, help="random seed of the scene")
    parser.add_argument("--batch", type=int, default=0, help="solve N problems at once")
    parser.add_argument("--adam-steps", type=int, default=300, help="Adam iterations")
    parser.add_argument("--learning-rate", type=float, default=0.01, help="Adam step size")
    parser.add_argument(
        "--plot", default="pose_refinement.png", help="convergence plot path ('' to skip)"
    )
    parser.add_argument("--float64", action="store_true", help="run in float64")
    args = parser.parse_args()
    if args.float64:
        jax.config.update("jax_enable_x64", True)
    ok = run_batch(args) if args.batch else run_single(args)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
