"""One compiled program per plain call of a public function.

Called outside any trace, a jax function runs its operations one by one, each dispatched on its
own; `public(fn)` sends such a call to `jax.jit(fn)` instead, so it costs one dispatch of a
cached program (benchmarks/NOTES.md, "direct calls"). Everything else goes to `fn` itself,
unchanged:

  * a call with a tracer among its arguments (inside a user's `jit`, `vmap`, `grad`, ...):
    the user's trace then records the plain operations, exactly as without the wrapper;
  * a call under `jaxframes.checked`, whose value checks are added at trace time (a cached
    program traced without them would skip them);
  * a call whose arguments `jax.jit` would read differently from `fn`: Python lists, tuples
    and scalars mixed with arrays (they adopt the dtype of the arrays in `fn`, but would be
    arrays of their own under `jit`), and anything that is not a numeric array.

Arguments that are all lists, tuples or Python scalars are converted with `np.asarray` first:
then every argument's dtype comes from JAX's default float in both paths. Shape and dtype
errors are raised while tracing, so a jitted call raises the same exception as `fn`.
"""

from __future__ import annotations

import functools
import inspect
from collections.abc import Callable, Iterable
from typing import Any, TypeVar

import jax
import jax.core
import numpy as np

from . import _checking

__all__ = ["public"]

F = TypeVar("F", bound=Callable[..., Any])

# np.ndarray dtype kinds `jax.jit` takes as they are: bool, integers, floats, complex.
_ARRAY_KINDS = frozenset("biufc")


# The concrete jax array types seen so far, for the fast path of `public`.
_ARRAY_TYPES: set[type] = set()


def _is_tracer(x: Any) -> bool:
    return isinstance(x, jax.core.Tracer)


def _dynamic_kind(x: Any) -> str:
    """'array' (passed to `jit` as it is), 'python' (a list, tuple or scalar), 'tracer' or
    'other'."""
    if isinstance(x, jax.Array):
        return "tracer" if _is_tracer(x) else "array"
    if isinstance(x, np.ndarray):
        return "array" if x.dtype.kind in _ARRAY_KINDS else "other"
    if x is None:
        return "array"
    if isinstance(x, (list, tuple, int, float)):
        return "python"
    return "other"


def _converted(x: Any) -> np.ndarray | None:
    """`np.asarray(x)` for a list, tuple or scalar of numbers, else None (then `fn` runs)."""
    if x is None:
        return None
    try:
        array = np.asarray(x)
    except Exception:  # ragged lists, lists holding tracers, ...: `fn` reports them
        return None
    if array.dtype.kind not in _ARRAY_KINDS:
        return None
    if array.dtype.kind in "iu" and not jax.config.read("jax_enable_x64") and array.size:
        # `jit` would cast int64 to int32; out of that range `fn` decides what happens.
        info = np.iinfo(np.int32)
        if array.min() < info.min or array.max() > info.max:
            return None
    return array


def public(fn: F, static_argnames: Iterable[str] = ()) -> F:
    """`fn` with plain calls dispatched to `jax.jit(fn, static_argnames=...)` (see the module
    docstring); name, docstring and signature are `fn`'s (`functools.wraps`).

    Args:
      fn: a public function of arrays returning arrays.
      static_argnames: its arguments that are options (strings, ints, bools), not arrays.
        They are hashed for the compiled program's cache; an unhashable value sends the call
        to `fn`.

    Returns:
      The wrapped function.
    """
    static = frozenset(static_argnames)
    parameters = list(inspect.signature(fn).parameters)
    missing = static - set(parameters)
    if missing:
        raise ValueError(f"{fn.__name__} has no arguments {sorted(missing)}")
    static_positions = frozenset(i for i, name in enumerate(parameters) if name in static)
    jitted = jax.jit(fn, static_argnames=tuple(static))

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        if _checking._enabled():
            return fn(*args, **kwargs)
        if not kwargs and not static_positions:  # the common call: concrete jax arrays only
            for x in args:
                if type(x) not in _ARRAY_TYPES:
                    break
            else:  # a loop, not all(...): a generator costs a plain call microseconds
                return jitted(*args)
        _ARRAY_TYPES.update(
            type(x) for x in args if _dynamic_kind(x) == "array" and isinstance(x, jax.Array)
        )
        kinds = set()
        for i, x in enumerate(args):
            if i in static_positions:
                kinds.add("static" if _hashable(x) else "other")
            else:
                kinds.add(_dynamic_kind(x))
        for name, x in kwargs.items():
            if name in static:
                kinds.add("static" if _hashable(x) else "other")
            else:
                kinds.add(_dynamic_kind(x))
        if "tracer" in kinds or "other" in kinds:
            return fn(*args, **kwargs)
        if "python" in kinds:
            if "array" in kinds:
                return fn(*args, **kwargs)
            converted = _convert_all(args, kwargs, static_positions, static)
            if converted is None:
                return fn(*args, **kwargs)
            args, kwargs = converted
        return jitted(*args, **kwargs)

    return wrapper  # type: ignore[return-value]


def _hashable(x: Any) -> bool:
    try:
        hash(x)
    except TypeError:
        return False
    return True


def _convert_all(args, kwargs, static_positions, static):
    """The dynamic arguments through `_converted`; None if one cannot be."""
    new_args = []
    for i, x in enumerate(args):
        if i not in static_positions and x is not None:
            x = _converted(x)
            if x is None:
                return None
        new_args.append(x)
    new_kwargs = {}
    for name, x in kwargs.items():
        if name not in static and x is not None:
            x = _converted(x)
            if x is None:
                return None
        new_kwargs[name] = x
    return tuple(new_args), new_kwargs
