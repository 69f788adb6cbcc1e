"""Run in a fresh process with 4 host devices (see test_sharding.py): every elementwise
function of jaxframes on inputs sharded over a 4-device mesh

* gives, bit for bit, what the unsharded function gives on each shard's rows,
* agrees with the unsharded function on the whole array to a few eps (XLA CPU's vectorised
  sin/cos/atan2 round differently in the last bits for different array sizes, sharded or not:
  the unsharded 1024-row result differs from rows 0-1023 of the unsharded 4096-row one too),
* and keeps its output split over the 4 devices (no gather to one device).

Prints one line per function and exits non-zero if any check fails.
"""

from __future__ import annotations

import os
import sys

os.environ["XLA_FLAGS"] = (
    os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=4"
).strip()

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from jax.sharding import Mesh, NamedSharding, PartitionSpec  # noqa: E402

import jaxframes as jf  # noqa: E402

N = 4096  # divisible by the 4 devices


def inputs(rng, dtype):
    phi = rng.normal(size=(N, 3))
    xi = np.concatenate([rng.normal(size=(N, 3)) * 5, phi], axis=-1)
    T = np.asarray(jf.se3.exp(xi))
    T2 = np.asarray(jf.se3.exp(np.roll(xi, 1, axis=0)))
    skew = T.copy()
    skew[:, :3, :3] += 0.1 * rng.normal(size=(N, 3, 3))
    q = np.asarray(jf.so3.to_quaternion(jf.so3.exp(phi)))
    points = rng.normal(size=(N, 3)) * 10
    points_cam = points + np.array([0.0, 0.0, 40.0])
    K = np.asarray(jf.camera.intrinsics(500.0, 502.0, 320.0, 240.0))
    cast = lambda a: np.asarray(a, dtype)  # noqa: E731
    return dict(
        T=cast(T),
        T2=cast(T2),
        skew=cast(skew),
        q=cast(q),
        phi=cast(phi),
        xi=cast(xi),
        R=cast(T[:, :3, :3]),
        points=cast(points),
        points_cam=cast(points_cam),
        K=cast(K),
    )


CASES = {
    "apply": (jf.apply, ("T", "points")),
    "apply_direction": (jf.apply_direction, ("T", "points")),
    "compose": (jf.compose, ("T", "T2")),
    "invert": (jf.invert, ("skew",)),
    "invert_rigid": (jf.invert_rigid, ("T",)),
    "relative": (jf.relative, ("T", "T2")),
    "to_local": (jf.to_local, ("skew", "points")),
    "is_rigid": (jf.is_rigid, ("T",)),
    "orthonormalize": (jf.orthonormalize, ("skew",)),
    "so3.exp": (jf.so3.exp, ("phi",)),
    "so3.log": (jf.so3.log, ("R",)),
    "so3.to_quaternion": (jf.so3.to_quaternion, ("R",)),
    "so3.from_quaternion": (jf.so3.from_quaternion, ("q",)),
    "quaternion.rotate": (jf.quaternion.rotate, ("q", "points")),
    "se3.exp": (jf.se3.exp, ("xi",)),
    "se3.log": (jf.se3.log, ("T",)),
    "se3.adjoint": (jf.se3.adjoint, ("T",)),
    "camera.project": (lambda K, p: jf.camera.project(K, p), ("K", "points_cam")),
}


def _rows(a: np.ndarray, i: int) -> np.ndarray:
    """Shard `i` of 4 along the batch axis (arrays without it are replicated)."""
    if a.shape[0] != N:
        return a
    n = N // 4
    return a[i * n : (i + 1) * n]


def _eps_units(a: np.ndarray, b: np.ndarray) -> float:
    """Largest difference in units of eps times the largest magnitude of `b` (booleans:
    0 if equal, else inf)."""
    if a.dtype == np.bool_:
        return 0.0 if np.array_equal(a, b) else np.inf
    scale = np.finfo(a.dtype).eps * np.nanmax(np.abs(b))
    return float(np.nanmax(np.abs(a.astype(np.float64) - b)) / scale)


def main() -> int:
    devices = jax.devices()
    if len(devices) != 4:
        print(f"expected 4 host devices, got {len(devices)}")
        return 2
    mesh = Mesh(np.array(devices), ("batch",))
    jax.config.update("jax_enable_x64", True)
    rng = np.random.default_rng(0)
    failures = 0
    for dtype in (np.float32, np.float64):
        data = inputs(rng, dtype)
        for name, (fn, names) in CASES.items():
            args = [data[n] for n in names]
            # The leading (batch) axis is split over the mesh; K (no batch axis) is replicated.
            sharded = [
                jax.device_put(
                    a,
                    NamedSharding(
                        mesh, PartitionSpec("batch") if a.shape[0] == N else PartitionSpec()
                    ),
                )
                for a in args
            ]
            whole = np.asarray(jax.jit(fn)(*[jnp.asarray(a) for a in args]))
            rows = [np.asarray(jax.jit(fn)(*[_rows(a, i) for a in args])) for i in range(4)]
            per_shard = np.concatenate(rows)
            out = jax.jit(fn)(*sharded)
            spec = out.sharding.spec if isinstance(out.sharding, NamedSharding) else None
            shards = {s.device for s in out.addressable_shards}
            split = spec is not None and spec[0] == "batch" and len(shards) == 4
            result = np.asarray(out)
            same = np.array_equal(result, per_shard, equal_nan=True)
            units = _eps_units(result, whole)
            close = units <= 8
            print(
                f"{np.dtype(dtype).name:8s} {name:22s} identical_per_shard={same} "
                f"vs_whole={units:.1f} eps split_over_4={split}"
            )
            failures += (not same) + (not close) + (not split)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
