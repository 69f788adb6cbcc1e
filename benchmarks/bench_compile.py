"""Compile time of jaxframes' largest programs under XLA's default options and under the
options each compiles with (`pose.FAST_COMPILE_OPTIONS`: XLA CPU's loop emitters;
`lsq.FAST_COMPILE_OPTIONS`: those and LLVM's -O2), with the warm run time of each, one process.

    python benchmarks/bench_compile.py                 # ransac and sphere2500
    python benchmarks/bench_compile.py --only ransac

Programs: `pose.ransac` of 100 problems x 200 points at 50 % outliers (float32, the problems
of `bench_ransac.py`) and `lsq.solve(method="dogleg")` on GTSAM's sphere2500 from the chained
odometry (float64, the problem of `bench_lsq.py`). Each is the inner jitted program with the
arguments the public call hands it; JAX's caches are cleared before each compile, and the
warm time is the median of repeated runs after it.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import bench_lsq
import bench_ransac
import jax
import numpy as np

from jaxframes import _lsq, _ransac, lsq, pose

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from _compiled import captured  # noqa: E402
from _timing import median_seconds  # noqa: E402

jax.config.update("jax_enable_x64", True)


def _captured(module, name: str, call):
    """The `FastCompileJit` `module.name` and the arguments that `call()` hands it."""
    return captured(module, name, lambda: jax.block_until_ready(call()))


def _ransac_program():
    _, X, uv, _ = bench_ransac.problems(100, 0.5)
    K, X, uv = (a.astype(np.float32) for a in (bench_ransac.K, X, uv))
    key = jax.random.key(0)
    return _captured(_ransac, "_ransac", lambda: pose.ransac(K, X, uv, key=key))


def _lsq_program():
    _, _, _, T0, factors = bench_lsq._problem("sphere2500.txt")
    return _captured(
        _lsq, "_solve", lambda: lsq.solve({"poses": T0}, factors, method="dogleg").values
    )


PROGRAMS = {"ransac": _ransac_program, "sphere2500": _lsq_program}


def bench(name: str, repeats: int, reverse: bool = False) -> list[dict]:
    program, args = PROGRAMS[name]()
    configs = [("default", None), ("FAST_COMPILE_OPTIONS", program.options)]
    rows = []
    for config, options in configs[::-1] if reverse else configs:
        jax.clear_caches()  # (also drops the previous configuration's program)
        f = jax.jit(program.fn, compiler_options=options, **program.jit_options)
        start = time.perf_counter()
        lowered = f.lower(*args)
        middle = time.perf_counter()
        lowered.compile()
        end = time.perf_counter()
        warm = median_seconds(f, args, repeats)
        rows.append(
            {
                "program": name,
                "config": config,
                "lower": middle - start,
                "xla": end - middle,
                "warm": warm,
            }
        )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="*", default=list(PROGRAMS), choices=list(PROGRAMS))
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument(
        "--reverse", action="store_true", help="compile under the programs' options first"
    )
    args = parser.parse_args()
    print(f"jax {jax.__version__}, {jax.devices()[0].platform}")
    print("| program | options | lowering s | XLA compile s | warm run s |")
    print("| --- | --- | ---: | ---: | ---: |")
    for name in args.only:
        for r in bench(name, args.repeats, args.reverse):
            print(
                f"| {r['program']} | {r['config']} | {r['lower']:.1f} | {r['xla']:.1f} | "
                f"{r['warm']:.3f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
