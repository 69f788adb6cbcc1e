"""Compile time of every public function and of its reverse-mode gradient, float64, each
function in a fresh process (no JAX cache shared between them).

    python benchmarks/bench_grad_compile.py                          # every public function
    python benchmarks/bench_grad_compile.py --only sim3.left_jacobian se3.log

The arguments are those of `tests/test_public_jit.py` (`ARGS`); the loss is the sum of
squares of the function's floating-point outputs, differentiated with respect to its first
array argument. Each program is timed as `jax.jit(f).lower(x)` (tracing and lowering) and
`.compile()` (XLA). The table is sorted by the gradient's XLA compile time; a function whose
child process runs past `--timeout` is reported as such.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

TESTS = Path(__file__).resolve().parents[1] / "tests"


def _child(name: str) -> None:
    """Times `name`'s programs in this process; one JSON line per finished stage."""
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np

    sys.path.insert(0, str(TESTS))
    import test_public_jit as table

    fn, (args, kwargs) = table.WRAPPED[name], table.ARGS[name]
    i = table._first_array(name)
    if i is None or not np.issubdtype(args[i].dtype, np.floating):
        print(json.dumps({"stage": "skip", "why": "no floating array argument"}), flush=True)
        return

    def loss(x):
        values = list(args)
        values[i] = x
        leaves = jax.tree_util.tree_leaves(fn(*values, **kwargs))
        floats = [leaf for leaf in leaves if jnp.issubdtype(leaf.dtype, jnp.floating)]
        if not floats:
            raise TypeError("no floating-point output")
        return sum(jnp.sum(leaf * leaf) for leaf in floats)

    x = jnp.asarray(args[i])
    for kind, f in (("grad", jax.grad(loss)), ("forward", loss)):
        try:
            start = time.perf_counter()
            lowered = jax.jit(f).lower(x)
            middle = time.perf_counter()
            lowered.compile()
            end = time.perf_counter()
            record = {"stage": kind, "lower": middle - start, "xla": end - middle}
        except Exception as error:  # reported in the table, the other programs still timed
            record = {"stage": kind, "error": f"{type(error).__name__}: {error}"[:120]}
        print(json.dumps(record), flush=True)


def _measure(name: str, timeout: float) -> dict:
    command = [sys.executable, __file__, "--child", name]
    try:
        run = subprocess.run(command, capture_output=True, text=True, timeout=timeout)
        output, note = run.stdout, "" if run.returncode == 0 else run.stderr.strip()[-120:]
    except subprocess.TimeoutExpired as expired:
        output = expired.stdout.decode() if isinstance(expired.stdout, bytes) else ""
        note = f"over {timeout:.0f} s"
    row = {"name": name, "note": note}
    for line in output.splitlines():
        record = json.loads(line)
        row[record.pop("stage")] = record
    return row


def _cell(row: dict, kind: str, part: str) -> str:
    record = row.get(kind, {})
    return f"{record[part]:.2f}" if part in record else "-"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="*", help="public names, e.g. sim3.left_jacobian")
    parser.add_argument("--timeout", type=float, default=300.0, help="seconds per function")
    parser.add_argument("--child", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        _child(args.child)
        return
    sys.path.insert(0, str(TESTS))
    import jax
    import test_public_jit as table

    names = args.only or list(table.ARGS)
    rows = [_measure(name, args.timeout) for name in names]
    rows.sort(key=lambda r: -r.get("grad", {}).get("xla", float("inf") if r["note"] else 0))
    print(f"jax {jax.__version__}, {jax.devices()[0].platform}, float64")
    print("| function | lowering s | XLA s | gradient lowering s | gradient XLA s | note |")
    print("| --- | ---: | ---: | ---: | ---: | --- |")
    for row in rows:
        notes = [row["note"]] + [
            row[k]["error"] for k in ("grad", "forward") if "error" in row.get(k, {})
        ]
        if "skip" in row:
            notes.append(row["skip"]["why"])
        print(
            f"| {row['name']} | {_cell(row, 'forward', 'lower')} | {_cell(row, 'forward', 'xla')} "
            f"| {_cell(row, 'grad', 'lower')} | {_cell(row, 'grad', 'xla')} "
            f"| {'; '.join(n for n in notes if n)} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
