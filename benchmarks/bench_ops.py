"""Throughput of the core operations against the memory floor, naive jnp, NumPy and jaxlie.

Every number is measured in this one process, so ratios are meaningful on a noisy machine:

* floor: a jitted copy that moves the operation's input + output bytes (`x + 1` over a buffer of
  half that size: it reads and writes it once). No implementation of an operation that must
  read its inputs and write its outputs can beat it.
* jaxframes: the library function under `jax.jit`.
* naive: the jnp code a user would write (`@`, `einsum`, `jnp.linalg.inv`, homogeneous copies).
* numpy / scipy: the NumPy (or SciPy Rotation) equivalent.
* jaxlie: its Lie-group classes, where it has the operation, on its own objects (`SO3`, `SE3`,
  `SE2`) built before timing; for `log`, also from the matrix ("jaxlie (matrix input)":
  `SE3.from_matrix(T).log()`).
* gtsam: GTSAM's Python objects in a Python loop, the way its users call one operation on many
  elements (`Pose2.Expmap` per tangent, `Pose2.Logmap` per `Pose2`, `Similarity3.Expmap` /
  `Logmap`, whose chart differs from Sim(3)'s here: the same kind of operation, not the same
  numbers); objects built before timing, and only at N <= 1e4 (a loop is linear in N).

Timings are medians of repeated runs after a warm-up, with `block_until_ready`; compile time
is measured separately (lower + compile). Results go to `benchmarks/results/ops.json` and a
markdown table on stdout (also `benchmarks/results/ops.md`).

    python benchmarks/bench_ops.py --quick        # < 1 minute: N = 1e4, 1e5, 1e6
    python benchmarks/bench_ops.py                # N = 1e4 ... 1e7, float32 (+ float64 subset)
    python benchmarks/bench_ops.py --accuracy     # se3.exp accuracy, jaxframes vs jaxlie
    python benchmarks/bench_ops.py --direct       # direct calls on one element vs jaxlie
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import os
import platform
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from _timing import median_seconds

import jaxframes as jf

try:
    import jaxlie
except ImportError:  # jaxlie is in the `bench` extra
    jaxlie = None

try:
    import gtsam
except ImportError:  # gtsam is in the `bench` extra
    gtsam = None

try:
    from scipy.spatial.transform import Rotation
except ImportError:
    Rotation = None


@dataclass(frozen=True)
class Case:
    """One operation: how to make its inputs, and each implementation."""

    name: str
    make_inputs: Callable[[np.random.Generator, int, np.dtype], tuple]
    implementations: dict[str, Callable]
    # Which implementations take jax arrays (jitted) and which NumPy arrays (called directly).
    numpy_impls: tuple[str, ...] = ("numpy", "gtsam")
    # Inputs converted to jaxlie objects before timing, keyed by implementation.
    jaxlie_inputs: Callable | None = None
    # Inputs converted to GTSAM's objects (a list per argument) before timing.
    gtsam_inputs: Callable | None = None


def _rotvecs(rng, n, dtype):
    return (rng.normal(size=(n, 3)) * 0.7).astype(dtype)


def _rigid(rng, n, dtype):
    xi = np.concatenate([rng.normal(size=(n, 3)), 0.7 * rng.normal(size=(n, 3))], axis=-1)
    return np.asarray(jax.jit(jf.se3.exp)(jnp.asarray(xi, dtype=dtype)))


def _planar(rng, n, dtype):
    """n SE(2) frames from tangents with angles in (-pi, pi)."""
    xi = rng.normal(size=(n, 3)) * np.array([1.0, 1.0, 0.0]) + np.array([0, 0, 1.0]) * (
        rng.uniform(-np.pi, np.pi, size=(n, 1))
    )
    return np.asarray(jax.jit(jf.se2.exp)(xi.astype(dtype)))


def _sim3_tangents(rng, n, dtype):
    return np.column_stack([rng.normal(size=(n, 6)), rng.uniform(-1, 1, (n, 1))]).astype(dtype)


def _planar_xy_theta(T):
    T = np.asarray(T, np.float64)
    return T[0, 2], T[1, 2], np.arctan2(T[1, 0], T[0, 0])


def _to_gtsam_sim3(S):
    """GTSAM's `[[R, t / s], [0, 1 / s]]` of `[[s R, t], [0, 1]]` (CONVENTIONS.md, Sim(3))."""
    S = np.asarray(S, np.float64)
    return S / np.cbrt(np.linalg.det(S[:3, :3]))


def _gtsam_loop(fn):
    """Applies `fn` to each prepared GTSAM object (or tangent) in a Python loop."""
    return lambda items: [fn(x) for x in items]


def _general(rng, n, dtype):
    T = np.array(_rigid(rng, n, dtype))
    T[:, :3, :3] += (0.3 * rng.normal(size=(n, 3, 3))).astype(dtype)
    return T


def _hat(w):
    zero = jnp.zeros_like(w[..., 0])
    x, y, z = w[..., 0], w[..., 1], w[..., 2]
    return jnp.stack(
        [
            jnp.stack([zero, -z, y], -1),
            jnp.stack([z, zero, -x], -1),
            jnp.stack([-y, x, zero], -1),
        ],
        -2,
    )


def _naive_so3_exp(w):
    theta = jnp.linalg.norm(w, axis=-1)[..., None, None]
    K = _hat(w / theta[..., 0])
    return jnp.eye(3) + jnp.sin(theta) * K + (1 - jnp.cos(theta)) * (K @ K)


def _naive_so3_log(R):
    cos = (jnp.trace(R, axis1=-2, axis2=-1) - 1) / 2
    theta = jnp.arccos(jnp.clip(cos, -1, 1))
    skew = (R - jnp.swapaxes(R, -1, -2)) / 2
    v = jnp.stack([skew[..., 2, 1], skew[..., 0, 2], skew[..., 1, 0]], -1)
    return v * (theta / jnp.sin(theta))[..., None]


def _jaxlie_parameters(group, matrices):
    """jaxlie's own parameters (wxyz, or wxyz_xyz) of matrices, computed before timing."""
    return jax.jit(lambda m: group.from_matrix(m).parameters())(matrices)


def _cases(include_jaxlie: bool) -> list[Case]:
    L = jaxlie if include_jaxlie else None
    G = gtsam
    cases = [
        Case(
            "apply (1 frame, N points)",
            lambda rng, n, dt: (_rigid(rng, 1, dt)[0], rng.normal(size=(n, 3)).astype(dt)),
            {
                "jaxframes": jf.apply,
                "naive": lambda T, p: p @ T[:3, :3].T + T[:3, 3],
                "naive homogeneous": lambda T, p: (
                    jnp.concatenate([p, jnp.ones_like(p[:, :1])], 1) @ T.T
                )[:, :3],
                "numpy": lambda T, p: p @ T[:3, :3].T + T[:3, 3],
                "jaxlie": (lambda T, p: T @ p) if L else None,
            },
            jaxlie_inputs=(lambda T, p: (L.SE3.from_matrix(T), p)) if L else None,
        ),
        Case(
            "apply (N frames, N points)",
            lambda rng, n, dt: (_rigid(rng, n, dt), rng.normal(size=(n, 3)).astype(dt)),
            {
                "jaxframes": jf.apply,
                "naive": lambda T, p: jnp.einsum("nij,nj->ni", T[:, :3, :3], p) + T[:, :3, 3],
                "numpy": lambda T, p: np.einsum("nij,nj->ni", T[:, :3, :3], p) + T[:, :3, 3],
                "jaxlie": (lambda T, p: T @ p) if L else None,
            },
            jaxlie_inputs=(lambda T, p: (L.SE3.from_matrix(T), p)) if L else None,
        ),
        Case(
            "compose",
            lambda rng, n, dt: (_rigid(rng, n, dt), _rigid(rng, n, dt)),
            {
                "jaxframes": jf.compose,
                "naive": lambda a, b: a @ b,
                "numpy": lambda a, b: a @ b,
                "jaxlie": (lambda a, b: (a @ b).wxyz_xyz) if L else None,
            },
            jaxlie_inputs=(lambda a, b: (L.SE3.from_matrix(a), L.SE3.from_matrix(b)))
            if L
            else None,
        ),
        Case(
            "invert (rigid)",
            lambda rng, n, dt: (_rigid(rng, n, dt),),
            {
                "jaxframes": jf.invert_rigid,
                "naive": jnp.linalg.inv,
                "numpy": np.linalg.inv,
                "jaxlie": (lambda T: T.inverse().wxyz_xyz) if L else None,
            },
            jaxlie_inputs=(lambda T: (L.SE3.from_matrix(T),)) if L else None,
        ),
        Case(
            "invert (general)",
            lambda rng, n, dt: (_general(rng, n, dt),),
            {"jaxframes": jf.invert, "naive": jnp.linalg.inv, "numpy": np.linalg.inv},
        ),
        Case(
            "so3.exp",
            lambda rng, n, dt: (_rotvecs(rng, n, dt),),
            {
                "jaxframes": jf.so3.exp,
                "naive": _naive_so3_exp,
                "numpy": (lambda w: Rotation.from_rotvec(w).as_matrix()) if Rotation else None,
                "jaxlie": (lambda w: L.SO3.exp(w).as_matrix()) if L else None,
            },
        ),
        Case(
            "so3.log",
            lambda rng, n, dt: (np.asarray(jax.jit(jf.so3.exp)(_rotvecs(rng, n, dt))),),
            {
                "jaxframes": jf.so3.log,
                "naive": _naive_so3_log,
                "numpy": (lambda R: Rotation.from_matrix(R).as_rotvec()) if Rotation else None,
                "jaxlie": (lambda R: R.log()) if L else None,
                "jaxlie (matrix input)": (lambda R: L.SO3.from_matrix(R).log()) if L else None,
            },
            jaxlie_inputs=(lambda R: (L.SO3(_jaxlie_parameters(L.SO3, R)),)) if L else None,
        ),
        Case(
            "se3.exp",
            lambda rng, n, dt: (rng.normal(size=(n, 6)).astype(dt),),
            {
                "jaxframes": jf.se3.exp,
                "jaxlie": (lambda xi: L.SE3.exp(xi).as_matrix()) if L else None,
            },
        ),
        Case(
            "se3.log",
            lambda rng, n, dt: (_rigid(rng, n, dt),),
            {
                "jaxframes": jf.se3.log,
                "jaxlie": (lambda T: T.log()) if L else None,
                "jaxlie (matrix input)": (lambda T: L.SE3.from_matrix(T).log()) if L else None,
            },
            jaxlie_inputs=(lambda T: (L.SE3(_jaxlie_parameters(L.SE3, T)),)) if L else None,
        ),
        Case(
            "se2.exp",
            lambda rng, n, dt: (np.asarray(jax.jit(jf.se2.log)(_planar(rng, n, dt))),),
            {
                "jaxframes": jf.se2.exp,
                "jaxlie": (lambda xi: L.SE2.exp(xi).as_matrix()) if L else None,
                "gtsam": _gtsam_loop(lambda x: G.Pose2.Expmap(x).matrix()) if G else None,
            },
            gtsam_inputs=(lambda xi: ([np.asarray(x, np.float64) for x in xi],)),
        ),
        Case(
            "se2.log",
            lambda rng, n, dt: (_planar(rng, n, dt),),
            {
                "jaxframes": jf.se2.log,
                "jaxlie": (lambda T: T.log()) if L else None,
                "jaxlie (matrix input)": (lambda T: L.SE2.from_matrix(T).log()) if L else None,
                "gtsam": _gtsam_loop(G.Pose2.Logmap) if G else None,
            },
            jaxlie_inputs=(lambda T: (L.SE2.from_matrix(T),)) if L else None,
            gtsam_inputs=(lambda T: ([G.Pose2(*_planar_xy_theta(x)) for x in T],)) if G else None,
        ),
        Case(
            "sim3.exp",
            lambda rng, n, dt: (_sim3_tangents(rng, n, dt),),
            {
                "jaxframes": jf.sim3.exp,
                "gtsam": _gtsam_loop(lambda x: G.Similarity3.Expmap(x).matrix()) if G else None,
            },
            gtsam_inputs=(lambda xi: ([np.asarray(x, np.float64) for x in xi],)),
        ),
        Case(
            "se3.right_jacobian_inverse",
            lambda rng, n, dt: (rng.normal(size=(n, 6)).astype(dt),),
            {
                "jaxframes": jf.se3.right_jacobian_inverse,
                "naive": lambda xi: jnp.linalg.inv(jf.se3.right_jacobian(xi)),
            },
        ),
        Case(
            "sim3.log",
            lambda rng, n, dt: (np.asarray(jax.jit(jf.sim3.exp)(_sim3_tangents(rng, n, dt))),),
            {
                "jaxframes": jf.sim3.log,
                "gtsam": _gtsam_loop(G.Similarity3.Logmap) if G else None,
            },
            gtsam_inputs=(lambda S: ([G.Similarity3(_to_gtsam_sim3(x)) for x in S],))
            if G
            else None,
        ),
        Case(
            "quaternion -> matrix",
            lambda rng, n, dt: (
                np.asarray(jf.quaternion.normalize(rng.normal(size=(n, 4)).astype(dt))),
            ),
            {
                "jaxframes": jf.so3.from_quaternion,
                "numpy": (lambda q: Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix())
                if Rotation
                else None,
                "jaxlie": (lambda q: L.SO3(q).as_matrix()) if L else None,
            },
        ),
        Case(
            "matrix -> quaternion",
            lambda rng, n, dt: (np.asarray(jax.jit(jf.so3.exp)(_rotvecs(rng, n, dt))),),
            {
                "jaxframes": jf.so3.to_quaternion,
                "numpy": (lambda R: Rotation.from_matrix(R).as_quat()) if Rotation else None,
                "jaxlie": (lambda R: L.SO3.from_matrix(R).wxyz) if L else None,
            },
        ),
    ]
    return cases


def _nbytes(tree) -> int:
    return sum(np.asarray(x).nbytes for x in jax.tree_util.tree_leaves(tree))


def _copy_floor(total_bytes: int, dtype, repeats: int) -> float:
    n = max(total_bytes // (2 * np.dtype(dtype).itemsize), 1)
    buffer = jnp.ones((n,), dtype=dtype)
    return median_seconds(jax.jit(lambda x: x + 1), (buffer,), repeats)


def run(sizes, dtypes, repeats, include_jaxlie=True, only=None):
    rng = np.random.default_rng(0)
    rows = []
    for dtype in dtypes:
        for case in _cases(include_jaxlie and jaxlie is not None):
            if only and not any(o in case.name for o in only):
                continue
            for n in sizes:
                inputs = case.make_inputs(rng, n, np.dtype(dtype))
                jax_inputs = tuple(jnp.asarray(x) for x in inputs)
                out_bytes = sum(
                    np.dtype(s.dtype).itemsize * int(np.prod(s.shape))
                    for s in jax.tree_util.tree_leaves(
                        jax.eval_shape(case.implementations["jaxframes"], *jax_inputs)
                    )
                )
                row = {"op": case.name, "n": n, "dtype": np.dtype(dtype).name}
                for impl, fn in case.implementations.items():
                    if fn is None:
                        continue
                    if impl in case.numpy_impls:
                        # NumPy on 1e7 4x4 inverses takes minutes; skip where it would dominate.
                        if n > 10**6 and case.name.startswith("invert"):
                            continue
                        host_inputs = inputs
                        if impl == "gtsam":
                            if n > 10**4:
                                continue
                            host_inputs = (
                                case.gtsam_inputs(*inputs) if case.gtsam_inputs else inputs
                            )
                        row[impl + "_s"] = median_seconds(fn, host_inputs, max(1, repeats // 2))
                        continue
                    args = jax_inputs
                    if impl == "jaxlie":
                        args = case.jaxlie_inputs(*jax_inputs) if case.jaxlie_inputs else args
                    jax.clear_caches()  # so that the compile time is a cold compile
                    jitted = jax.jit(fn)
                    start = time.perf_counter()
                    compiled = jitted.lower(*args).compile()
                    row[impl + "_compile_s"] = time.perf_counter() - start
                    row[impl + "_s"] = median_seconds(compiled, args, repeats)
                row["floor_s"] = _copy_floor(_nbytes(inputs) + out_bytes, dtype, repeats)
                rows.append(row)
                print(_format_row(row), flush=True)
    return rows


def _format_row(row) -> str:
    per = lambda key: f"{row[key] / row['n'] * 1e9:8.2f}" if key in row else "       -"  # noqa: E731
    ratio = lambda key: (  # noqa: E731
        f"{row[key] / row['jaxframes_s']:7.1f}x" if key in row else "       -"
    )
    return (
        f"| {row['op']:<27} | {row['dtype']:<7} | {row['n']:>8.0e} | {per('floor_s')} | "
        f"{per('jaxframes_s')} | {row['jaxframes_s'] / row['floor_s']:6.2f} | "
        f"{ratio('naive_s')} | {ratio('numpy_s')} | {ratio('jaxlie_s')} | "
        f"{ratio('jaxlie (matrix input)_s')} | {ratio('gtsam_s')} | "
        f"{row.get('jaxframes_compile_s', float('nan')):6.3f} |"
    )


TABLE_HEADER = (
    "| operation                   | dtype   |        N | floor ns | jf ns/el | jf/floor |"
    "   naive |   numpy |  jaxlie | jaxlie (matrix input) | gtsam loop | compile s |\n"
    "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"
)


def peak_memory_apply(n: int = 10**8) -> dict:
    """XLA's own memory accounting for `apply` on n float32 points (nothing is allocated)."""
    T = jax.ShapeDtypeStruct((4, 4), jnp.float32)
    p = jax.ShapeDtypeStruct((n, 3), jnp.float32)
    result = {}
    for name, fn in {
        "jaxframes": jf.apply,
        "naive homogeneous": lambda T, p: (jnp.concatenate([p, jnp.ones_like(p[:, :1])], 1) @ T.T)[
            :, :3
        ],
    }.items():
        stats = jax.jit(fn).lower(T, p).compile().memory_analysis()
        result[name] = {
            "argument_bytes": stats.argument_size_in_bytes,
            "output_bytes": stats.output_size_in_bytes,
            "temp_bytes": stats.temp_size_in_bytes,
        }
    return result


def direct_calls(repeats: int = 200, rounds: int = 5) -> list[dict]:
    """Latency of a direct (unjitted) call on one element, jaxframes against jaxlie's direct
    call of the same operation on its objects built beforehand, and the first call of a new
    shape (trace, compile and run) of each jaxframes function."""
    rng = np.random.default_rng(0)
    xi = jnp.asarray(rng.normal(size=6), jnp.float32)
    phi = jnp.asarray(0.7 * rng.normal(size=3), jnp.float32)
    T, T2 = (jnp.asarray(_rigid(rng, 1, np.float32)[0]) for _ in range(2))
    R, p = T[:3, :3], jnp.asarray(rng.normal(size=3), jnp.float32)
    ops = {
        "se3.exp": (jf.se3.exp, (xi,), "SE3.exp", lambda L: (lambda x: L.SE3.exp(x), (xi,))),
        "se3.log": (
            jf.se3.log,
            (T,),
            "SE3.log",
            lambda L: (lambda S: S.log(), (L.SE3.from_matrix(T),)),
        ),
        "so3.exp": (jf.so3.exp, (phi,), "SO3.exp", lambda L: (lambda w: L.SO3.exp(w), (phi,))),
        "so3.log": (
            jf.so3.log,
            (R,),
            "SO3.log",
            lambda L: (lambda S: S.log(), (L.SO3.from_matrix(R),)),
        ),
        "compose": (
            jf.compose,
            (T, T2),
            "SE3 @ SE3",
            lambda L: (lambda a, b: a @ b, (L.SE3.from_matrix(T), L.SE3.from_matrix(T2))),
        ),
        "apply": (
            jf.apply,
            (T, p),
            "SE3 @ point",
            lambda L: (lambda a, x: a @ x, (L.SE3.from_matrix(T), p)),
        ),
        "invert_rigid": (
            jf.invert_rigid,
            (T,),
            "SE3.inverse",
            lambda L: (lambda a: a.inverse(), (L.SE3.from_matrix(T),)),
        ),
    }
    rows = []
    for name, (fn, args, theirs, make_jaxlie) in ops.items():
        row = {"op": name}
        calls = {"jaxframes": (fn, args)}
        if jaxlie is not None:
            row["jaxlie_op"] = theirs
            calls["jaxlie"] = make_jaxlie(jaxlie)
        # Alternating rounds, the best median of each: both see the same load.
        for _ in range(rounds):
            for impl, (call, call_args) in calls.items():
                t = median_seconds(call, call_args, repeats)
                row[impl + "_s"] = min(row.get(impl + "_s", t), t)
        # A batch shape not seen before: the first call traces and compiles.
        new = tuple(jnp.broadcast_to(a, (3, 5) + a.shape) for a in args)
        start = time.perf_counter()
        jax.block_until_ready(fn(*new))
        row["first_call_s"] = time.perf_counter() - start
        rows.append(row)
        theirs_s = row.get("jaxlie_s", float("nan"))
        print(
            f"| {name:<13} | {row['jaxframes_s'] * 1e6:8.1f} | {theirs_s * 1e6:9.1f} "
            f"| {theirs_s / row['jaxframes_s']:8.2f}x | {row['first_call_s']:6.3f} |",
            flush=True,
        )
    return rows


DIRECT_HEADER = (
    "| direct call   |    jf us | jaxlie us | jaxlie/jf | first call of a new shape, s |\n"
    "| --- | ---: | ---: | ---: | ---: |"
)


def accuracy_se3_exp() -> list[dict]:
    """Relative translation error of se3.exp at small angles, against scipy.linalg.expm."""
    import scipy.linalg

    jax.config.update("jax_enable_x64", True)
    rows = []
    for theta in (1e-2, 1e-3, 1e-4, 1e-6):
        omega = theta * np.array([0.0, 0.0, 1.0])
        v = np.array([1e6, 0.0, 0.0])
        X = np.zeros((4, 4))
        X[:3, :3] = [[0, -omega[2], omega[1]], [omega[2], 0, -omega[0]], [-omega[1], omega[0], 0]]
        X[:3, 3] = v
        reference = scipy.linalg.expm(X)[:3, 3]
        for dtype in (np.float32, np.float64):
            xi = np.concatenate([v, omega]).astype(dtype)
            row = {"theta": theta, "dtype": np.dtype(dtype).name}
            ours = np.asarray(jf.se3.exp(xi), dtype=np.float64)[:3, 3]
            row["jaxframes"] = float(np.linalg.norm(ours - reference) / np.linalg.norm(reference))
            if jaxlie is not None:
                theirs = np.asarray(jaxlie.SE3.exp(jnp.asarray(xi)).translation(), np.float64)
                row["jaxlie"] = float(
                    np.linalg.norm(theirs - reference) / np.linalg.norm(reference)
                )
            rows.append(row)
            print(row)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="N up to 1e6, 5 repeats (<1 min)")
    parser.add_argument("--float64", action="store_true", help="also time float64")
    parser.add_argument("--only", nargs="*", help="substrings of operation names to run")
    parser.add_argument("--accuracy", action="store_true", help="se3.exp accuracy vs jaxlie")
    parser.add_argument(
        "--direct", action="store_true", help="direct-call latency on one element vs jaxlie"
    )
    parser.add_argument(
        "--sizes", nargs="*", type=float, help="N values to run (default 1e4 ... 1e7, or 1e6)"
    )
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results")
    args = parser.parse_args()

    args.out.mkdir(parents=True, exist_ok=True)
    if args.accuracy:
        rows = accuracy_se3_exp()
        (args.out / "accuracy.json").write_text(json.dumps(rows, indent=1))
        return

    if args.direct:
        print(DIRECT_HEADER)
        rows = direct_calls()
        (args.out / "direct.json").write_text(json.dumps(rows, indent=1))
        return

    sizes = [10**4, 10**5, 10**6] if args.quick else [10**4, 10**5, 10**6, 10**7]
    if args.sizes:
        sizes = [int(n) for n in args.sizes]
    repeats = 5 if args.quick else 11
    dtypes = [np.float32]
    if args.float64:
        jax.config.update("jax_enable_x64", True)
        dtypes.append(np.float64)
    machine = {
        "platform": platform.platform(),
        "processor": platform.processor(),
        "cpus": os.cpu_count(),
        "jax": jax.__version__,
        "jaxlie": importlib.metadata.version("jaxlie") if jaxlie else None,
        "device": str(jax.devices()[0].device_kind),
    }
    print(machine)
    print(TABLE_HEADER)
    rows = run(sizes, dtypes, repeats, only=args.only)
    memory = peak_memory_apply() if not args.only else None
    if memory:
        print("\napply on 1e8 float32 points, XLA memory analysis (bytes):")
        for name, stats in memory.items():
            print(f"  {name:<18} {stats}")
    result = {"machine": machine, "rows": rows, "apply_1e8_memory": memory}
    (args.out / "ops.json").write_text(json.dumps(result, indent=1))
    table = "\n".join([TABLE_HEADER] + [_format_row(r) for r in rows])
    (args.out / "ops.md").write_text(table + "\n")


if __name__ == "__main__":
    main()
