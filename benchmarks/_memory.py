"""Memory of `lsq.solve`'s compiled program, against the size of the problem's Jacobian."""

from __future__ import annotations

import sys
from pathlib import Path

import jax

from jaxframes import _lsq

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from _compiled import compiled_solve  # noqa: E402


def solve_memory(values, factors, **options) -> dict:
    """XLA's memory analysis of the program `lsq.solve(values, factors, **options)` runs
    (arguments, outputs and temporaries, bytes) and the bytes of the problem's Jacobian
    (residual rows x the tangent columns each factor reads, in the values' dtype). The program
    is compiled for one iteration: the iteration limit sizes only the cost history."""
    analysis = compiled_solve(values, factors, max_iterations=1, **options).memory_analysis()
    layout = _lsq._layout({name: jax.numpy.asarray(v) for name, v in values.items()})
    dims = dict(zip(layout.names, layout.dims, strict=True))
    itemsize = jax.numpy.asarray(next(iter(values.values()))).dtype.itemsize
    jacobian = 0
    for f in factors:
        m = len(f.indices[0])
        rows = _residual_size(f, values)
        jacobian += m * rows * sum(dims[name] for name in f.variables) * itemsize
    return {
        "argument_bytes": analysis.argument_size_in_bytes,
        "output_bytes": analysis.output_size_in_bytes,
        "temp_bytes": analysis.temp_size_in_bytes,
        "jacobian_bytes": jacobian,
    }


def _residual_size(f, values) -> int:
    args = [jax.numpy.asarray(values[name])[0] for name in f.variables]
    data = jax.tree_util.tree_map(lambda x: x[0], f.data)
    return int(jax.eval_shape(f.residual, *args, data).shape[0])
