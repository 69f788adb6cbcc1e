"""The compiled program that `lsq.solve` runs, for its memory analysis and its collectives;
shared by the tests and the benchmarks."""

from __future__ import annotations

from jaxframes import _lsq, lsq


def compiled_solve(values, factors, **options):
    """The compiled `jax.stages.Compiled` of `lsq.solve(values, factors, **options)`'s inner
    jitted solve, for the arguments that call hands it."""
    captured = {}
    original = _lsq._solve

    def spy(*args):
        captured["args"] = args
        return original(*args)

    _lsq._solve = spy
    try:
        lsq.solve(values, factors, **options)
    finally:
        _lsq._solve = original
    return original.lower(*captured["args"]).compile()
