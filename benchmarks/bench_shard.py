"""Scaling of jaxframes over host devices: `apply` and `compose` on inputs sharded with
`NamedSharding` over a 1-, 2- and 4-device mesh.

The device count is fixed when JAX starts, so each count runs in a fresh process with
`XLA_FLAGS=--xla_force_host_platform_device_count=D`. On a CPU the "devices" share the machine's
cores, so the speed-up is bounded by the number of cores (2 here); on a multi-GPU host the same
code splits the work over the GPUs. Each run also checks that the sharded result equals the
unsharded one and that the output stays split over all devices.

    python benchmarks/bench_shard.py            # N = 1e7
    python benchmarks/bench_shard.py --n 1000000
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

COUNTS = (1, 2, 4)


def worker(n: int) -> dict:
    import jax
    import jax.numpy as jnp
    import numpy as np
    from _timing import median_seconds
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    import jaxframes as jf

    devices = jax.devices()
    mesh = Mesh(np.array(devices), ("batch",))
    split = NamedSharding(mesh, PartitionSpec("batch"))
    rng = np.random.default_rng(0)
    xi = rng.normal(size=(6,)).astype(np.float32)
    T = jnp.asarray(jf.se3.exp(xi))
    points = rng.normal(size=(n, 3)).astype(np.float32)
    frames = np.asarray(jf.se3.exp(rng.normal(size=(n // 10, 6)).astype(np.float32)))
    row = {"devices": len(devices), "n": n}
    for name, fn, args in (
        ("apply (1 frame, N points)", jf.apply, (T, points)),
        ("compose (N/10 pairs)", jf.compose, (frames, frames[::-1].copy())),
    ):
        placed = [
            a if a.ndim == 2 and a.shape == (4, 4) else jax.device_put(a, split) for a in args
        ]
        compiled = jax.jit(fn)
        out = compiled(*placed)
        reference = np.asarray(jax.jit(fn)(*[jnp.asarray(a) for a in args]))
        spread = len({s.device for s in out.addressable_shards})
        row[name] = {
            "seconds": median_seconds(compiled, tuple(placed), 10),
            "identical": bool(np.array_equal(np.asarray(out), reference)),
            "output_devices": spread,
        }
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--n", type=int, default=10_000_000)
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results")
    args = parser.parse_args()
    if args.worker:
        print(json.dumps(worker(args.n)))
        return
    rows = []
    for count in COUNTS:
        env = dict(os.environ, XLA_FLAGS=f"--xla_force_host_platform_device_count={count}")
        done = subprocess.run(
            [sys.executable, __file__, "--worker", "--n", str(args.n)],
            capture_output=True,
            text=True,
            env=env,
            check=True,
        )
        rows.append(json.loads(done.stdout.splitlines()[-1]))
    names = [k for k in rows[0] if k not in ("devices", "n")]
    print(f"N = {args.n:.0e} float32, {os.cpu_count()} CPU cores")
    print("| operation | devices | ms | speed-up vs 1 device | identical | output on devices |")
    print("| --- | ---: | ---: | ---: | --- | ---: |")
    for name in names:
        base = rows[0][name]["seconds"]
        for row in rows:
            r = row[name]
            print(
                f"| {name} | {row['devices']} | {1e3 * r['seconds']:.2f} | "
                f"{base / r['seconds']:.2f}x | {r['identical']} | {r['output_devices']} |"
            )
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "shard.json").write_text(json.dumps(rows, indent=1))
    bad = [(row["devices"], n) for row in rows for n in names if not row[n]["identical"]]
    if bad:
        sys.exit(f"sharded results differ from unsharded: {bad}")


if __name__ == "__main__":
    main()
