"""Gradients of `lsq.solve`'s optimum (implicit differentiation) against central differences
of re-solved problems."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_lsq import _graph

import jaxframes as jf
from jaxframes import lsq


@pytest.mark.float64("central differences of re-solved problems need float64 optima")
def test_gradients_of_the_optimum_equal_central_differences():
    """`jax.grad` of a loss of the optimised poses with respect to the measurements and the
    information matrices (implicit differentiation at the optimum, pose 0 fixed) equals
    central differences of re-solved problems along random directions (measurements moved on
    SE(3), information by a symmetric matrix), relative to |gradient| |direction|.

    One compiled solve serves both cases: a Huber loss whose scale no residual reaches (least
    squares), within 1e-5, and one active on a third of the factors, within 1e-3: there the
    re-solved optima converge only linearly (the Gauss-Newton model lacks the loss's
    curvature), and their precision, not the gradient, limits the comparison."""
    rng = np.random.default_rng(4)
    T, edges, Z, info = _graph(rng, n=6, extra=4, noise=0.1)
    fixed = {"poses": np.arange(len(T)) == 0}
    W = rng.normal(size=T.shape)
    xi = rng.normal(size=(len(edges), 6))
    S = rng.normal(size=info.shape)
    S = S + np.swapaxes(S, 1, 2)
    h = 1e-4

    def objective(Z_, info_, scale):
        f = lsq.between("poses", edges[:, 0], edges[:, 1], Z_, info_, loss="huber")
        f = dataclasses.replace(f, loss_scale=scale)
        tight = dict(cost_tolerance=1e-15, step_tolerance=1e-14, gradient_tolerance=1e-14)
        result = lsq.solve({"poses": T}, [f], fixed=fixed, **tight)
        return jnp.sum(W * result.values["poses"])

    gradient = jax.jit(jax.grad(objective, argnums=(0, 1)))
    value = jax.jit(objective)
    for scale, rtol in ((1e3, 1e-5), (0.5, 1e-3)):
        grad_Z, grad_info = gradient(Z, info, scale)
        assert np.all(np.isfinite(grad_Z)) and np.all(np.isfinite(grad_info))
        moved = [Z @ np.asarray(jf.se3.exp(jnp.asarray(e * xi))) for e in (h, -h)]
        by_differences = (value(moved[0], info, scale) - value(moved[1], info, scale)) / (2 * h)
        dZ = Z @ np.asarray(jf.se3.hat(jnp.asarray(xi)))
        # Relative to |gradient| |direction|, the scale of a directional derivative.
        error = abs(np.sum(grad_Z * dZ) - by_differences)
        assert error <= rtol * np.linalg.norm(grad_Z) * np.linalg.norm(dZ), (scale, error)
        by_differences = (value(Z, info + h * S, scale) - value(Z, info - h * S, scale)) / (2 * h)
        error = abs(np.sum(grad_info * S) - by_differences)
        assert error <= rtol * np.linalg.norm(grad_info) * np.linalg.norm(S), (scale, error)
