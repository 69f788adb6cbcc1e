"""Tangent-space gradients and optax optimisers over pytrees of group elements
(`optim.tangent_grad`, `value_and_tangent_grad`, `retract`, `zero_tangents`,
`manifold_optimizer`), against jaxlie's `manifold.grad` on its own objects and against finite
differences of the retraction."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

import jaxframes as jf

_KINDS = {
    "poses": "se3",
    "R": "so3",
    "S": "sim3",
    "planar": "se2",
    "heading": "so2",
    "x": "euclidean",
}


def _params(rng):
    return {
        "poses": jf.se3.exp(rng.normal(size=(3, 6))),
        "R": jf.so3.exp(rng.normal(size=3)),
        "S": jf.sim3.exp(rng.normal(size=(2, 7)) * 0.5),
        "planar": jf.se2.exp(rng.normal(size=(4, 3))),
        "heading": jf.so2.exp(rng.normal(size=(1,))),
        "x": jnp.asarray(rng.normal(size=(5,))),
    }


def _loss(p):
    """A smooth scalar of every leaf, with cross terms between leaves."""
    points = jnp.asarray(np.linspace(-1.0, 1.0, 12).reshape(4, 3))
    moved = jf.apply(p["poses"][:, None], points)
    value = jnp.sum(jnp.sin(moved)) + jnp.sum(p["R"] @ moved[0].T) * p["x"][0]
    value += jnp.sum(jf.apply(p["S"][:, None], points) ** 2) * 0.1
    value += jnp.sum(jnp.cos(p["planar"])) + jnp.sum(p["heading"] * p["x"][1])
    return value + jnp.sum(p["x"] ** 3)


def test_tangent_gradients_equal_finite_differences_of_the_retraction():
    rng = np.random.default_rng(0)
    params = _params(rng)
    # Jitted as in an optimiser's step (op by op, the reverse pass alone takes half a minute).
    value, grads = jax.jit(jf.optim.value_and_tangent_grad(_loss, _KINDS))(params)
    np.testing.assert_allclose(float(value), float(_loss(params)), rtol=1e-14)
    zeros = jf.optim.zero_tangents(params, _KINDS)
    assert jax.tree.map(jnp.shape, grads) == jax.tree.map(jnp.shape, zeros)
    assert grads["S"].shape == (2, 7) and grads["heading"].shape == (1,)
    h = 1e-6
    flat, unflatten = jax.flatten_util.ravel_pytree(zeros)
    # Compiled once: the 50 retracted losses then take milliseconds, not op-by-op dispatch.
    moved = jax.jit(lambda d: _loss(jf.optim.retract(params, unflatten(d), _KINDS)))
    for i in rng.choice(flat.size, size=25, replace=False):
        up = moved(jnp.zeros_like(flat).at[i].set(h))
        down = moved(jnp.zeros_like(flat).at[i].set(-h))
        numeric = float(up - down) / (2 * h)
        analytic = float(jax.flatten_util.ravel_pytree(grads)[0][i])
        np.testing.assert_allclose(analytic, numeric, rtol=1e-6, atol=1e-7)


def test_se3_and_so3_leaves_equal_jaxlie_manifold_grad():
    """jaxlie's manifold gradient is also of the right perturbation, `(v, omega)` order."""
    jaxlie = pytest.importorskip("jaxlie")
    rng = np.random.default_rng(1)
    T = jf.se3.exp(rng.normal(size=(3, 6)))
    R = jf.so3.exp(rng.normal(size=3))
    points = jnp.asarray(rng.normal(size=(5, 3)))

    def ours(p):
        return jnp.sum(jnp.sin(jf.apply(p["T"][:, None], points))) + jnp.sum(p["R"] @ points.T)

    def theirs(p):
        moved = jax.vmap(lambda pose: jax.vmap(pose.apply)(points))(p["T"])
        return jnp.sum(jnp.sin(moved)) + jnp.sum(p["R"].as_matrix() @ points.T)

    mine = jf.optim.tangent_grad(ours, {"T": "se3", "R": "so3"})({"T": T, "R": R})
    # jaxlie mixes integer and float constants and broadcasts ranks, which the suite's strict
    # settings reject; jaxframes' own code runs under them.
    with jax.numpy_dtype_promotion("standard"), jax.numpy_rank_promotion("allow"):
        reference = jaxlie.manifold.grad(theirs)(
            {"T": jax.vmap(jaxlie.SE3.from_matrix)(T), "R": jaxlie.SO3.from_matrix(R)}
        )
    np.testing.assert_allclose(np.asarray(mine["T"]), np.asarray(reference["T"]), atol=1e-12)
    np.testing.assert_allclose(np.asarray(mine["R"]), np.asarray(reference["R"]), atol=1e-12)
    # And the one-pose conversion of a Euclidean gradient agrees.
    G = jax.grad(lambda T: ours({"T": T, "R": R}))(T)
    np.testing.assert_allclose(
        np.asarray(jf.optim.tangent_gradient(T, G)), np.asarray(mine["T"]), atol=1e-12
    )


def test_manifold_optimizer_reaches_a_pytree_target_and_stays_on_the_groups():
    rng = np.random.default_rng(2)
    target = _params(rng)
    kinds = _KINDS

    def loss(p):
        terms = [
            jf.se3.local(target["poses"], p["poses"]),
            jf.so3.local(target["R"], p["R"]),
            jf.sim3.local(target["S"], p["S"]),
            jf.se2.local(target["planar"], p["planar"]),
            jf.so2.local(target["heading"], p["heading"]),
            p["x"] - target["x"],
        ]
        return sum(jnp.sum(t**2) for t in terms)

    offsets = jax.tree.map(lambda z: z + 0.3, jf.optim.zero_tangents(target, kinds))
    params = jf.optim.retract(target, offsets, kinds)
    opt = jf.optim.manifold_optimizer(optax.adam(0.02), kinds)
    state = opt.init(params)
    grad = jf.optim.tangent_grad(loss, kinds)
    step = jax.jit(lambda p, s: opt.update(grad(p), s, p))
    start = float(loss(params))
    # optax's bias correction mixes Python floats and int32 counts (strict promotion rejects it).
    with jax.numpy_dtype_promotion("standard"):
        for _ in range(600):
            params, state = step(params, state)
    assert float(loss(params)) < 1e-6 * start
    np.testing.assert_allclose(np.asarray(jf.is_rigid(params["poses"])), True)
    R = np.asarray(params["R"])
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)


def test_kinds_prefix_has_aux_and_errors():
    rng = np.random.default_rng(4)
    poses = {"a": jf.se3.exp(rng.normal(size=6)), "b": jf.se3.exp(rng.normal(size=(2, 6)))}
    # One kind for every leaf, and has_aux.
    g, aux = jf.optim.tangent_grad(
        lambda p, w: (w * jnp.sum(p["a"]) + jnp.sum(p["b"]), 7), "se3", has_aux=True
    )(poses, 2.0)
    assert g["a"].shape == (6,) and g["b"].shape == (2, 6) and aux == 7
    # argnums picks the differentiated argument.
    g = jf.optim.tangent_grad(lambda w, p: w * jnp.sum(p["a"]), "se3", argnums=1)(2.0, poses)
    assert np.abs(np.asarray(g["a"])).max() > 0 and not np.asarray(g["b"]).any()
    with pytest.raises(ValueError, match="unknown kind 'se4'"):
        jf.optim.zero_tangents(poses, "se4")
    with pytest.raises(
        ValueError, match=r"params\['a'\] is of kind 'so3' and must have shape \(\.\.\., 3, 3\)"
    ):
        jf.optim.zero_tangents(poses, {"a": "so3", "b": "se3"})
