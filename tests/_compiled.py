"""The compiled program that `lsq.solve` runs, for its memory analysis and its collectives;
shared by the tests and the benchmarks."""

from __future__ import annotations

from jaxframes import _lsq, lsq


def captured(module, name: str, call):
    """`module.name` (a jitted function) and the arguments that `call()` hands it."""
    original, arguments = getattr(module, name), {}

    def spy(*args):
        arguments["args"] = args
        return original(*args)

    setattr(module, name, spy)
    try:
        call()
    finally:
        setattr(module, name, original)
    return original, arguments["args"]


def compiled_solve(values, factors, **options):
    """The compiled `jax.stages.Compiled` of `lsq.solve(values, factors, **options)`'s inner
    jitted solve, for the arguments that call hands it."""
    solve, args = captured(_lsq, "_solve", lambda: lsq.solve(values, factors, **options))
    return solve.lower(*args).compile()
