"""`so3.mean` against SciPy's `Rotation.mean` and the Karcher condition, and
`so3.sample_uniform` / `se3.sample_uniform` against the Haar measure's angle distribution."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _samples import finite_difference_jacobian
from scipy import stats
from scipy.spatial.transform import Rotation

import jaxframes as jf


def _spread(rng, n, sigma):
    """n rotations scattered by `sigma` rad about a random centre."""
    centre = Rotation.random(random_state=rng)
    noise = Rotation.from_rotvec(sigma * rng.normal(size=(n, 3)))
    return (centre * noise).as_matrix()


def _frames_from(R, t):
    T = np.zeros(R.shape[:-2] + (4, 4))
    T[..., :3, :3], T[..., :3, 3], T[..., 3, 3] = R, t, 1.0
    return T


@pytest.mark.parametrize("sigma", [0.1, 1.0, 2.5])
def test_chordal_mean_equals_scipy(sigma):
    rng = np.random.default_rng(0)
    R = _spread(rng, 50, sigma)
    w = rng.uniform(0.1, 2.0, 50)
    ours = np.asarray(jf.so3.mean(R, w))
    theirs = Rotation.from_matrix(R).mean(weights=w).as_matrix()
    np.testing.assert_allclose(ours, theirs, atol=1e-12)
    np.testing.assert_allclose(
        np.asarray(jf.so3.mean(R)), Rotation.from_matrix(R).mean().as_matrix(), atol=1e-12
    )


def test_geodesic_mean_is_a_fixed_point_and_batches():
    rng = np.random.default_rng(1)
    R = np.stack([_spread(rng, 30, 0.5) for _ in range(4)])  # (4, 30, 3, 3)
    w = rng.uniform(0.1, 2.0, (4, 30))
    A = np.asarray(jf.so3.mean(R, w, method="geodesic", iterations=30))
    assert A.shape == (4, 3, 3)
    residual = np.einsum(
        "bn,bni->bi", w, np.asarray(jf.so3.log(np.swapaxes(A, -1, -2)[:, None] @ R))
    )
    assert np.abs(residual).max() < 1e-12
    # float32 keeps its dtype.
    assert jf.so3.mean(R.astype(np.float32), method="geodesic").dtype == jnp.float32


def test_mean_gradients_are_finite_and_bad_input():
    rng = np.random.default_rng(2)
    R = _spread(rng, 10, 0.3)
    for method in ("chordal", "geodesic"):
        g = jax.grad(lambda w: jnp.sum(jf.so3.mean(R, w, method=method) * R[0]))(jnp.ones(10))
        assert np.isfinite(np.asarray(g)).all()
    with pytest.raises(ValueError, match="method must be one of"):
        jf.so3.mean(R, method="median")
    with pytest.raises(ValueError, match=r"weights must have shape \(\.\.\., 10\)"):
        jf.so3.mean(R, np.ones(9))
    with pytest.raises(ValueError, match=r"\(\.\.\., N, 3, 3\)"):
        jf.so3.mean(R[0])


def test_uniform_rotations_follow_the_haar_measure():
    """20,000 samples: the angle's distribution against `(theta - sin theta) / pi` and the
    rotated x axis uniform on the sphere (its z coordinate uniform on [-1, 1])."""
    R = np.asarray(jf.so3.sample_uniform(jax.random.key(0), (20000,)))
    assert R.shape == (20000, 3, 3)
    np.testing.assert_allclose(
        R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-12
    )
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    angle = np.arccos(np.clip((np.trace(R, axis1=-2, axis2=-1) - 1) / 2, -1, 1))
    assert stats.kstest(angle, lambda t: (t - np.sin(t)) / np.pi).pvalue > 1e-3
    assert stats.kstest(R[:, 2, 0], stats.uniform(-1, 2).cdf).pvalue > 1e-3
    # Reproducible from the key, and a different key gives different rotations.
    np.testing.assert_array_equal(
        R[:5], np.asarray(jf.so3.sample_uniform(jax.random.key(0), (20000,)))[:5]
    )
    assert not np.allclose(
        R[:5], np.asarray(jf.so3.sample_uniform(jax.random.key(1), (20000,)))[:5]
    )
    assert jf.so3.sample_uniform(jax.random.key(0), 3, jnp.float32).dtype == jnp.float32


def test_uniform_frames():
    T = np.asarray(jf.se3.sample_uniform(jax.random.key(2), (5000,), scale=3.0))
    assert T.shape == (5000, 4, 4)
    np.testing.assert_array_equal(T[:, 3], np.broadcast_to([0.0, 0.0, 0.0, 1.0], (5000, 4)))
    t = T[:, :3, 3]
    assert np.abs(t).max() <= 3.0 and np.abs(t).max() > 2.9
    assert stats.kstest(t[:, 0], stats.uniform(-3, 6).cdf).pvalue > 1e-3
    angle = np.arccos(np.clip((np.trace(T[:, :3, :3], axis1=-2, axis2=-1) - 1) / 2, -1, 1))
    assert stats.kstest(angle, lambda x: (x - np.sin(x)) / np.pi).pvalue > 1e-3


def test_geodesic_median_is_robust_and_a_fixed_point():
    """20 rotations near a centre and 8 far off: the median stays by the centre (the mean does
    not), and its Weiszfeld condition `sum_i w_i v_i / |v_i|` vanishes."""
    rng = np.random.default_rng(3)
    centre = Rotation.random(random_state=rng)
    near = centre * Rotation.from_rotvec(0.05 * rng.normal(size=(20, 3)))
    far = Rotation.random(8, random_state=rng)
    R = np.concatenate([near.as_matrix(), far.as_matrix()])
    M = np.asarray(jf.so3.median(R, iterations=200))
    to_centre = np.linalg.norm((Rotation.from_matrix(M) * centre.inv()).as_rotvec())
    mean_to_centre = np.linalg.norm(
        (Rotation.from_matrix(np.asarray(jf.so3.mean(R))) * centre.inv()).as_rotvec()
    )
    assert to_centre < 0.06 and mean_to_centre > 3 * to_centre, (to_centre, mean_to_centre)
    v = np.asarray(jf.so3.log(M.T[None] @ R))
    g = np.sum(v / np.linalg.norm(v, axis=-1, keepdims=True), axis=0)
    assert np.linalg.norm(g) < 1e-6, g


def test_frame_means():
    rng = np.random.default_rng(4)
    R = _spread(rng, 40, 0.4)
    t = rng.normal(size=(40, 3)) + [5.0, -2.0, 1.0]
    T = _frames_from(R, t)
    w = rng.uniform(0.5, 1.5, 40)
    chordal = np.asarray(jf.se3.mean(T, w))
    np.testing.assert_allclose(
        chordal[:3, :3], Rotation.from_matrix(R).mean(weights=w).as_matrix(), atol=1e-12
    )
    np.testing.assert_allclose(chordal[:3, 3], np.average(t, axis=0, weights=w), atol=1e-12)
    geodesic = np.asarray(jf.se3.mean(T, w, method="geodesic", iterations=40))
    xi = np.asarray(jf.se3.log(np.linalg.inv(geodesic)[None] @ T))
    assert np.abs(np.einsum("n,ni->i", w, xi)).max() < 1e-10


@pytest.mark.float64("central differences of float64 means to 1e-6")
@pytest.mark.parametrize("group", ["so3", "se3"])
@pytest.mark.parametrize("sigma", [0.3, 1.2])
def test_geodesic_mean_derivatives_match_central_differences(group, sigma):
    """The Karcher mean's derivative with respect to each element's right perturbation and to
    the weights, reverse and forward mode, against central differences of a converged mean."""
    rng = np.random.default_rng(5)
    n = 6
    R = _spread(rng, n, sigma)
    if group == "so3":
        X, size, mean, retract = R, 3, jf.so3.mean, jf.so3.retract
    else:
        X, size, mean = _frames_from(R, rng.normal(size=(n, 3))), 6, jf.se3.mean
        retract = jf.se3.retract
    w0 = rng.uniform(0.5, 2.0, n)
    C = rng.normal(size=X.shape[-2:])

    def loss(eps, w):
        X_, C_ = (jnp.asarray(a, eps.dtype) for a in (X, C))
        average = mean(retract(X_, eps), w, method="geodesic", iterations=80)
        return jnp.sum(C_ * average)

    eps0 = np.zeros((n, size))
    g_eps, g_w = jax.grad(loss, argnums=(0, 1))(jnp.asarray(eps0), jnp.asarray(w0))
    direction = (rng.normal(size=eps0.shape), rng.normal(size=n))
    _, forward = jax.jvp(loss, (jnp.asarray(eps0), jnp.asarray(w0)), direction)
    central_eps = finite_difference_jacobian(lambda eps: loss(eps, jnp.asarray(w0)), eps0)
    central_w = finite_difference_jacobian(lambda w: loss(jnp.asarray(eps0), w), w0)
    np.testing.assert_allclose(g_eps, central_eps, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(g_w, central_w, rtol=1e-6, atol=1e-6)
    expected = np.sum(np.asarray(g_eps) * direction[0]) + np.sum(np.asarray(g_w) * direction[1])
    assert abs(float(forward) - expected) <= 1e-9 * (1 + abs(expected))
    # float32: finite.
    g32 = jax.grad(loss, argnums=(0, 1))(
        jnp.asarray(eps0, jnp.float32), jnp.asarray(w0, jnp.float32)
    )
    assert all(np.isfinite(np.asarray(g)).all() for g in g32)


@pytest.mark.float64("central differences of float64 gradients to 1e-6")
def test_geodesic_mean_second_derivatives_match_central_differences():
    """`jax.hessian` of a loss of the Karcher mean against central differences of its
    gradient: the implicit derivative is itself differentiated as the mean's."""
    rng = np.random.default_rng(6)
    R = jnp.asarray(_spread(rng, 4, 0.8))
    C = jnp.asarray(rng.normal(size=(3, 3)))

    def loss(eps):
        return jnp.sum(C * jf.so3.mean(jf.so3.retract(R, eps), method="geodesic", iterations=80))

    eps0 = jnp.zeros((4, 3))
    central = finite_difference_jacobian(jax.jit(jax.grad(loss)), eps0, h=1e-5)
    np.testing.assert_allclose(jax.hessian(loss)(eps0), central, rtol=1e-6, atol=1e-7)
