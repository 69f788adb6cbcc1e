"""First-order optimisers on the groups: any optax optimiser, through tangent-space gradients.

Parameters are pytrees whose leaves are group elements or plain arrays, each leaf's group named
by a `kinds` pytree (a prefix of the parameters' structure, or one kind for all): "se3",
"so3", "sim3", "se2", "so2" or "euclidean". An element is updated by `x <- retract(x, u) = x @
exp(u)`, where `u` is the optax update of the right-trivialised gradient `g_i = d/d delta_i
loss(x @ exp(delta))` at `delta = 0`. The optimiser's state (momenta, second moments) lives in
the tangent space at the current element and is carried along without transport, as in
PyPose's and Theseus's manifold optimisers; the element stays exactly on its group (no
re-orthonormalisation).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import optax
from jax.typing import ArrayLike

from ._frames import _frame_arg
from ._groups import GROUPS, KINDS
from ._validation import as_float_arrays, check_trailing_shape

__all__ = [
    "tangent_gradient",
    "retract",
    "zero_tangents",
    "tangent_grad",
    "value_and_tangent_grad",
    "ManifoldOptimizer",
    "manifold_optimizer",
    "SE3Optimizer",
    "se3_optimizer",
]


def _leaf_map(fn: Callable, kinds: Any, *trees: Any) -> Any:
    """Applies `fn(kind, path, *leaves)` to every leaf of `trees`, `kinds` being a prefix of
    their structure (a string is a leaf of it, so one string names every leaf's kind)."""

    def per_kind(prefix, kind, *subtrees):
        if kind not in KINDS:
            raise ValueError(f"kinds: unknown kind {kind!r}; expected one of {tuple(KINDS)}")
        return jax.tree_util.tree_map_with_path(
            lambda path, *leaves: fn(kind, prefix + path, *leaves), *subtrees
        )

    return jax.tree_util.tree_map_with_path(per_kind, kinds, *trees)


def _element(kind: str, path, x: Any) -> jax.Array:
    """A leaf checked against its kind's trailing shape; the error names its path."""
    (x,) = as_float_arrays(params=x)
    if kind != "euclidean":
        shape = GROUPS[kind].shape
        if x.shape[-2:] != shape:
            raise ValueError(
                f"params{jax.tree_util.keystr(path)} is of kind {kind!r} and must have shape "
                f"(..., {shape[0]}, {shape[1]}), got {x.shape}"
            )
    return x


def zero_tangents(params: Any, kinds: Any) -> Any:
    """Zero tangent vectors for each leaf: (..., dof) for a group element, the leaf's shape for
    "euclidean".

    Args:
      params: a pytree of group elements and arrays.
      kinds: the kind of each leaf (a prefix pytree of `params`, or one string).

    Returns:
      A pytree of `params`' structure.
    """

    def zero(kind, path, x):
        x = _element(kind, path, x)
        if kind == "euclidean":
            return jnp.zeros_like(x)
        return jnp.zeros(x.shape[:-2] + (GROUPS[kind].dim,), dtype=x.dtype)

    return _leaf_map(zero, kinds, params)


def retract(params: Any, deltas: Any, kinds: Any) -> Any:
    """Right perturbation of every leaf: `x @ exp(delta)` for a group element (the group's
    `retract`), `x + delta` for "euclidean".

    Args:
      params: a pytree of group elements and arrays.
      deltas: tangent vectors, a pytree of `params`' structure (as `zero_tangents` makes).
      kinds: the kind of each leaf (a prefix pytree of `params`, or one string).

    Returns:
      A pytree of `params`' structure.
    """

    def move(kind, path, x, delta):
        x = _element(kind, path, x)
        return x + delta if kind == "euclidean" else GROUPS[kind].retract(x, delta)

    return _leaf_map(move, kinds, params, deltas)


def value_and_tangent_grad(
    fun: Callable, kinds: Any, argnums: int = 0, has_aux: bool = False
) -> Callable:
    """`jax.value_and_grad` in the tangent spaces: the gradient of `fun` with respect to the
    right perturbations `delta` of argument `argnums`, `d/d delta fun(retract(params, delta))`
    at `delta = 0` (the role of `jaxlie.manifold.value_and_grad`).

    Example:
      >>> import jax.numpy as jnp, jaxframes as jf
      >>> params = {"T": jf.identity(), "x": jnp.zeros(2)}
      >>> loss = lambda p: jnp.sum(jf.translation(p["T"])) + jnp.sum(p["x"] ** 2)
      >>> kinds = {"T": "se3", "x": "euclidean"}
      >>> value, g = jf.optim.value_and_tangent_grad(loss, kinds)(params)
      >>> g["T"].tolist(), g["x"].tolist()
      ([1.0, 1.0, 1.0, 0.0, 0.0, 0.0], [0.0, 0.0])

    Args:
      fun: a function with a scalar output (and an auxiliary output with `has_aux`).
      kinds: the kind of each leaf of argument `argnums` (a prefix pytree, or one string).
      argnums: which positional argument is differentiated.
      has_aux: as for `jax.value_and_grad`.

    Returns:
      A function of `fun`'s arguments returning `(value, tangent_gradients)` (or
      `((value, aux), tangent_gradients)`), the gradients a pytree of `zero_tangents`' shapes.
    """

    def wrapped(*args, **kwargs):
        params = args[argnums]

        def at(deltas):
            moved = retract(params, deltas, kinds)
            return fun(*args[:argnums], moved, *args[argnums + 1 :], **kwargs)

        return jax.value_and_grad(at, has_aux=has_aux)(zero_tangents(params, kinds))

    return wrapped


def tangent_grad(fun: Callable, kinds: Any, argnums: int = 0, has_aux: bool = False) -> Callable:
    """`jax.grad` in the tangent spaces; see `value_and_tangent_grad`.

    Returns:
      A function of `fun`'s arguments returning the tangent gradients (and the auxiliary
      output with `has_aux`).
    """
    value_and_grad = value_and_tangent_grad(fun, kinds, argnums, has_aux)

    def wrapped(*args, **kwargs):
        value, gradients = value_and_grad(*args, **kwargs)
        return (gradients, value[1]) if has_aux else gradients

    return wrapped


def tangent_gradient(T: ArrayLike, euclidean_gradient: ArrayLike) -> jax.Array:
    """Converts `d loss / d T` (a 4x4 array) to the tangent gradient at `T`.

    With right perturbations `T @ exp(delta)`, `d loss / d delta_i = <G, T hat(e_i)>`, i.e. the
    entries of `M = T^T G`: `(M[:3, 3], M[2, 1] - M[1, 2], M[0, 2] - M[2, 0], M[1, 0] - M[0, 1])`.

    Args:
      T: (..., 4, 4) rigid frames.
      euclidean_gradient: (..., 4, 4) gradient of a scalar loss with respect to the entries of
        `T` (as `jax.grad` returns it).

    Returns:
      (..., 6) tangent gradients, `(v, omega)` order.
    """
    T, G = as_float_arrays(T=T, euclidean_gradient=euclidean_gradient)
    check_trailing_shape(T, "T", (4, 4))
    check_trailing_shape(G, "euclidean_gradient", (4, 4))
    M = jnp.einsum("...ki,...kj->...ij", T, G)
    return jnp.stack(
        [
            M[..., 0, 3],
            M[..., 1, 3],
            M[..., 2, 3],
            M[..., 2, 1] - M[..., 1, 2],
            M[..., 0, 2] - M[..., 2, 0],
            M[..., 1, 0] - M[..., 0, 1],
        ],
        axis=-1,
    )


@dataclasses.dataclass(frozen=True)
class ManifoldOptimizer:
    """An optax optimiser acting on a pytree of group elements. Build it with
    `manifold_optimizer`.

    Attributes:
      init: `init(params) -> state`.
      update: `update(tangent_gradients, state, params) -> (params_new, state)`, where
        `tangent_gradients` is `tangent_grad(loss, kinds)(params)`.
    """

    init: Callable[[Any], Any]
    update: Callable[[Any, Any, Any], tuple[Any, Any]]


def manifold_optimizer(optimizer: optax.GradientTransformation, kinds: Any) -> ManifoldOptimizer:
    """Wraps an optax optimiser so that it updates a pytree of group elements on their groups.

    Each leaf moves by `retract(x, u)` with `u` the optax update of its tangent gradient; the
    optimiser's state lives in the tangent spaces.

    Example:
      >>> import jax, jax.numpy as jnp, optax, jaxframes as jf
      >>> target = {"R": jf.so3.exp(jnp.array([0.3, 0.0, 0.0])), "s": jnp.array(2.0)}
      >>> kinds = {"R": "so3", "s": "euclidean"}
      >>> def loss(p):
      ...     return jnp.sum(jf.so3.local(target["R"], p["R"]) ** 2) + (p["s"] - target["s"]) ** 2
      >>> opt = jf.optim.manifold_optimizer(optax.adam(0.05), kinds)
      >>> params = {"R": jnp.eye(3), "s": jnp.array(0.0)}
      >>> state = opt.init(params)
      >>> grad = jf.optim.tangent_grad(loss, kinds)
      >>> step = jax.jit(lambda p, state: opt.update(grad(p), state, p))
      >>> for _ in range(300):
      ...     params, state = step(params, state)
      >>> bool(loss(params) < 1e-4)
      True

    Args:
      optimizer: any `optax.GradientTransformation`.
      kinds: the kind of each leaf of the parameters (a prefix pytree, or one string).

    Returns:
      A `ManifoldOptimizer` whose state is the optax state over the tangent vectors.
    """

    def init(params):
        return optimizer.init(zero_tangents(params, kinds))

    def update(tangent_gradients, state, params):
        zeros = zero_tangents(params, kinds)
        updates, state = optimizer.update(tangent_gradients, state, zeros)
        return retract(params, updates, kinds), state

    return ManifoldOptimizer(init, update)


@dataclasses.dataclass(frozen=True)
class SE3Optimizer:
    """An optax optimiser acting on (..., 4, 4) poses. Build it with `se3_optimizer`.

    Attributes:
      init: `init(T) -> state`.
      update: `update(euclidean_gradient, state, T) -> (T_new, state)`, where
        `euclidean_gradient` is `jax.grad(loss)(T)`.
    """

    init: Callable[[jax.Array], Any]
    update: Callable[[jax.Array, Any, jax.Array], tuple[jax.Array, Any]]


def se3_optimizer(optimizer: optax.GradientTransformation) -> SE3Optimizer:
    """Wraps an optax optimiser so that it updates SE(3) poses on the manifold.

    Example:
      >>> import jax, jax.numpy as jnp, optax, jaxframes as jf
      >>> target = jf.se3.exp(jnp.array([0.1, 0.2, 0.3, 0.0, 0.1, 0.0]))
      >>> loss = lambda T: jnp.sum(jf.se3.local(target, T) ** 2)
      >>> opt = jf.optim.se3_optimizer(optax.adam(0.05))
      >>> T = jf.identity()
      >>> state = opt.init(T)
      >>> step = jax.jit(lambda T, state: opt.update(jax.grad(loss)(T), state, T))
      >>> for _ in range(200):
      ...     T, state = step(T, state)
      >>> bool(loss(T) < 1e-4)
      True

    Args:
      optimizer: any `optax.GradientTransformation` (sgd, adam, chains with clipping or
        schedules, ...).

    Returns:
      An `SE3Optimizer` whose state is the optax state over (..., 6) tangent vectors.
    """

    manifold = manifold_optimizer(optimizer, "se3")

    def init(T):
        return manifold.init(_frame_arg(T))

    def update(euclidean_gradient, state, T):
        T = _frame_arg(T)
        return manifold.update(tangent_gradient(T, euclidean_gradient), state, T)

    return SE3Optimizer(init, update)
