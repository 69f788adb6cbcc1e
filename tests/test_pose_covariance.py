"""`pose.covariance`: against COLMAP's `return_covariance` (reordered to jaxframes'
convention) and against the spread of refined poses over many noise draws."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pycolmap
import pytest

import jaxframes as jf

N = 100
K = np.array([[600.0, 0.0, 320.0], [0.0, 600.0, 240.0], [0.0, 0.0, 1.0]])


def _scene(rng, count=()):
    """A pose and N points at depths 4-8 over a 640x480 image, exact pixels."""
    R = np.asarray(jf.so3.exp(jnp.asarray(0.3 * rng.normal(size=3))))
    t = 0.5 * rng.normal(size=3)
    uv = rng.uniform([0, 0], [640, 480], size=(N, 2))
    depth = rng.uniform(4, 8, size=N)
    X_cam = np.concatenate([(uv - K[:2, 2]) / 600 * depth[:, None], depth[:, None]], axis=-1)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T, (X_cam - t) @ R, uv


def _to_colmap(Sigma, R):
    """COLMAP's (omega_q, delta_t) from jaxframes' (v, omega): A = [[0, R / 2], [R, 0]]."""
    A = np.zeros((6, 6))
    A[:3, 3:], A[3:, :3] = R / 2, R
    return A @ Sigma @ A.T


@pytest.mark.parametrize("loss, scale", [("l2", 1e6), ("cauchy", 1.0)])
def test_matches_colmap(loss, scale):
    """COLMAP refines with a Cauchy loss (`loss_function_scale`; 1e6 makes it least squares)
    and reports (J^T W J)^-1 at its optimum: ours at ours, with pixel_sigma=1."""
    rng = np.random.default_rng(0)
    T, X, uv = _scene(rng)
    pixels = uv + rng.normal(size=uv.shape)
    pixels[:5] += 8.0  # a few larger errors for the robust loss to weigh down
    refined = jf.pose.refine(K, T, X, pixels, loss=loss, loss_scale=scale, step_tolerance=1e-14)
    assert bool(refined.ok)
    T_ours = np.asarray(refined.T_cam_world)
    ours = np.asarray(
        jf.pose.covariance(K, T_ours, X, pixels, loss=loss, loss_scale=scale, pixel_sigma=1.0)
    )
    camera = pycolmap.Camera(
        model="PINHOLE", width=640, height=480, params=[600, 600, 320.5, 240.5]
    )
    options = pycolmap.AbsolutePoseRefinementOptions()
    options.loss_function_scale = scale
    options.gradient_tolerance = 1e-14
    theirs = pycolmap.refine_absolute_pose(
        pycolmap.Rigid3d(T_ours[:3]),
        pixels + 0.5,
        X,
        np.ones(N, bool),
        camera,
        options,
        return_covariance=True,
    )
    np.testing.assert_allclose(theirs["cam_from_world"].matrix(), T_ours[:3], atol=1e-7)
    C = np.asarray(theirs["covariance"])
    error = np.abs(_to_colmap(ours, T_ours[:3, :3]) - C).max() / np.abs(C).max()
    assert error < 1e-6, error


def test_matches_the_spread_of_refined_poses():
    """1 px noise, 2000 draws: the empirical covariance of `log(T_true^-1 T_refined)` within
    sampling error (about 3 % on the variances) of the predicted one, and the estimated
    sigma about 1."""
    rng = np.random.default_rng(1)
    T, X, uv = _scene(rng)
    draws = 2000
    pixels = uv + rng.normal(size=(draws, N, 2))
    refined = jf.pose.refine(K, T, X, pixels)
    assert bool(np.all(refined.ok))
    T_est = np.asarray(refined.T_cam_world)
    errors = np.asarray(jf.se3.log(jnp.asarray(np.linalg.inv(T) @ T_est)))
    empirical = np.cov(errors.T)
    predicted = np.asarray(jf.pose.covariance(K, T, X, uv, pixel_sigma=1.0))
    np.testing.assert_allclose(np.diag(empirical), np.diag(predicted), rtol=0.1)
    d = np.sqrt(np.diag(predicted))
    np.testing.assert_allclose(empirical / np.outer(d, d), predicted / np.outer(d, d), atol=0.08)
    estimated = np.asarray(jf.pose.covariance(K, T_est[:50], X, pixels[:50]))
    ratio = np.diagonal(estimated, axis1=-2, axis2=-1) / np.diag(predicted)
    assert 0.8 < np.median(ratio) < 1.2, np.median(ratio)


def test_batches_degenerate_and_bad_input():
    rng = np.random.default_rng(2)
    T, X, uv = _scene(rng)
    mask = np.ones((3, N), bool)
    mask[1, 3:] = False  # three usable points
    Xs = np.stack([X, X, X])
    Xs[2] = np.linspace(-1, 1, N)[:, None] * np.array([0.3, 0.2, 0.1]) + X[:1]  # a line
    Sigma = np.asarray(jf.pose.covariance(K, T, Xs, uv, mask=mask, pixel_sigma=1.0))
    assert Sigma.shape == (3, 6, 6)
    assert np.isfinite(Sigma[0]).all() and np.isnan(Sigma[1:]).all()
    np.testing.assert_allclose(Sigma[0], Sigma[0].T, rtol=1e-12)
    assert np.linalg.eigvalsh(Sigma[0]).min() > 0
    with pytest.raises(ValueError, match="loss must be one of"):
        jf.pose.covariance(K, T, X, uv, loss="tukey")
    with pytest.raises(ValueError, match=r"T_cam_world \(2, 4, 4\) does not broadcast"):
        jf.pose.covariance(K, np.stack([T, T]), Xs, uv)
    with pytest.raises(ValueError, match="at least 4 points"):
        jf.pose.covariance(K, T, X[:3], uv[:3])
