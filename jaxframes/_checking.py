"""Opt-in run-time value checks, reported through `jax.experimental.checkify`.

Shapes and dtypes are checked at trace time by every function. Problems that only the values
show (a singular frame, a non-unit quaternion, a matrix that is not a rotation, a non-rigid
frame given to `invert_rigid`) cost a reduction to detect, so they are checked only inside
`checked(fn)`:

    >>> import jax, jax.numpy as jnp, jaxframes as jf
    >>> err, T_cam_world = jax.jit(jf.checked(jf.invert))(jnp.zeros((4, 4)))
    >>> err.get()  # doctest: +ELLIPSIS
    'invert: the 3x3 block of T is singular...'

Outside `checked`, the functions below add nothing to the traced program.
"""

from __future__ import annotations

import contextlib
import functools
import threading
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
from jax.experimental import checkify

from ._matrix import det3, orthonormality_error
from ._numerics import eps

__all__ = ["checked", "unit_quaternion", "rotation_matrix", "invertible", "rigid"]


class _State(threading.local):
    # A class default: a missing thread-local attribute (getattr's fallback) costs a plain
    # public call several microseconds (benchmarks/NOTES.md, "direct calls").
    enabled = False


_state = _State()


def _enabled() -> bool:
    return _state.enabled


@contextlib.contextmanager
def _checks_on():
    previous = _enabled()
    _state.enabled = True
    try:
        yield
    finally:
        _state.enabled = previous


def checked(fn: Callable[..., Any]) -> Callable[..., tuple[checkify.Error, Any]]:
    """Wraps `fn` so that jaxframes' value checks run and are reported.

    The returned function has the signature of `fn` but returns `(error, result)`, exactly as
    `jax.experimental.checkify.checkify(fn)` does: `error.get()` is `None` when every check
    passed, otherwise the first failure's message; `error.throw()` raises it. The wrapper can be
    `jax.jit`-ed and `jax.vmap`-ed. It checks:

      * `invert`, `to_local`, `relative` (its `T_w_a`): the 3x3 block is singular to working
        precision;
      * `invert_rigid`: the frame is not rigid (`is_rigid` is false);
      * rotation consumers (`quaternion.from_matrix`, also named `so3.to_quaternion`,
        `so3.to_quaternion_xyzw`, `so3.log`, also named `so3.to_rotvec`, `so3.to_euler`, and
        `se3.log` for the 3x3 block of its frame): the matrix is not a rotation, `det R <= 0`
        or an entry of `R^T R - I` beyond `sqrt(eps)` in magnitude (the test `is_rigid`
        makes of the 3x3 block), which catches reflections such as `diag(1, 1, -1)` and
        scaled or sheared matrices;
      * quaternion consumers (`quaternion.rotate`, `quaternion.to_matrix`,
        `so3.from_quaternion`, `so3.from_quaternion_xyzw`): the quaternion's norm differs
        from 1 by more than `sqrt(eps)`.

    Trace `fn` inside the wrapper: a function already jitted elsewhere keeps the program it was
    traced with, so wrap the plain function and jit the wrapper.

    Args:
      fn: a function of arrays that calls jaxframes functions.

    Returns:
      A function returning `(checkify.Error, fn's output)`.
    """

    @functools.wraps(fn)
    def with_checks(*args, **kwargs):
        with _checks_on():
            return fn(*args, **kwargs)

    return checkify.checkify(with_checks, errors=checkify.user_checks)


def _check(ok: jax.Array, message: str, **values: jax.Array) -> None:
    checkify.check(jnp.all(ok), message, debug=False, **values)


def unit_quaternion(q: jax.Array, where: str) -> None:
    """Checks `| |q| - 1 | <= sqrt(eps)` for every quaternion in `q`."""
    if not _enabled():
        return
    norm = jnp.sqrt(jnp.sum(q * q, axis=-1))
    bad = jnp.abs(norm - 1) > eps(q.dtype) ** 0.5
    worst = jnp.max(jnp.where(bad, jnp.abs(norm - 1), 0))
    _check(~bad, f"{where}: q is not a unit quaternion (| |q| - 1 | = {{worst}})", worst=worst)


def rotation_matrix(R: jax.Array, where: str) -> None:
    """Checks that every matrix in `R` is a rotation: `det R > 0` and every entry of
    `R^T R - I` at most `sqrt(eps)` in magnitude (the tolerance of `is_rigid`)."""
    if not _enabled():
        return
    error = orthonormality_error(R)
    det = det3(R)
    # Written so that NaN fails: a comparison with NaN is false.
    ok = (error <= eps(R.dtype) ** 0.5) & (det > 0)
    _check(
        ok,
        f"{where}: R is not a rotation matrix (max |R^T R - I| = {{error}}, min det R = {{det}}); "
        "use so3.project for noisy input",
        error=jnp.max(error),
        det=jnp.min(det),
    )


def invertible(singular: jax.Array, det: jax.Array, where: str, name: str = "T") -> None:
    """Checks that no frame's 3x3 block was found singular; `name` is the frame argument."""
    if not _enabled():
        return
    first = jnp.min(jnp.where(singular, jnp.abs(det), jnp.inf))
    _check(
        ~singular,
        f"{where}: the 3x3 block of {name} is singular to working precision (|det| = {{det}})",
        det=first,
    )


def rigid(is_rigid: jax.Array, where: str) -> None:
    """Checks that every frame passed the rigidity test."""
    if not _enabled():
        return
    _check(
        is_rigid,
        f"{where}: T is not a rigid frame (R^T R != I, det R != 1 or last row "
        "!= [0, 0, 0, 1]); use invert for general frames",
    )
