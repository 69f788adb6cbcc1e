"""Timing shared by the benchmarks: warm-up, then the median of repeated runs."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable

import jax


def median_seconds(fn: Callable, args: tuple, repeats: int) -> float:
    """Median wall time of `fn(*args)` over `repeats` runs, after one warm-up call; every run
    waits for its result (`jax.block_until_ready`)."""
    jax.block_until_ready(fn(*args))
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - start)
    return statistics.median(times)
