"""First-order optimisers on SE(3): any optax optimiser, through tangent-space gradients.

A pose is updated by `T <- retract(T, u) = T @ exp(u)`, where `u` is the optax update of the
right-trivialised gradient `g_i = d/d delta_i loss(T @ exp(delta))` at `delta = 0`. The
optimiser's state (momenta, second moments) lives in the tangent space at the current pose and
is carried along without transport, as in PyPose's and Theseus's manifold optimisers; the pose
stays exactly on SE(3) (no re-orthonormalisation).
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
from ._se3 import retract
from ._validation import as_float_arrays, check_trailing_shape

__all__ = ["tangent_gradient", "SE3Optimizer", "se3_optimizer"]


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

    def init(T):
        T = _frame_arg(T)
        return optimizer.init(jnp.zeros(T.shape[:-2] + (6,), dtype=T.dtype))

    def update(euclidean_gradient, state, T):
        T = _frame_arg(T)
        g = tangent_gradient(T, euclidean_gradient)
        updates, state = optimizer.update(g, state, jnp.zeros_like(g))
        # optax types updates as any pytree; for the (..., 6) array given it returns one.
        return retract(T, jnp.asarray(updates)), state

    return SE3Optimizer(init, update)
