"""`pose.p3p` (Lambda Twist): the ground truth of noise-free triples, OpenCV's P3P solutions on
the same triples, and degenerate input."""

from __future__ import annotations

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxframes as jf


def _triples(rng, n, dtype=np.float64):
    """n random poses and three camera-frame points about 6 units ahead (their rays within
    about 20 degrees), with the world points they come from."""
    R = np.asarray(jf.so3.exp(jnp.asarray(rng.normal(size=(n, 3)))))
    t = rng.normal(size=(n, 3))
    X_cam = rng.normal(size=(n, 3, 3)) + np.array([0.0, 0.0, 6.0])
    X_world = np.einsum("nji,nkj->nki", R, X_cam - t[:, None])
    T = np.zeros((n, 4, 4))
    T[:, :3, :3], T[:, :3, 3], T[:, 3, 3] = R, t, 1.0
    return T, X_world.astype(dtype), X_cam.astype(dtype)


def _closest(T_solutions, valid, T):
    """Per problem, the largest entry error of the valid solution closest to T (inf if none)."""
    error = np.abs(np.asarray(T_solutions, np.float64) - T[:, None]).max(axis=(-2, -1))
    return np.where(np.asarray(valid), error, np.inf).min(axis=-1)


def _opencv(X_world, X_cam):
    """OpenCV's P3P solutions, per problem a list of 4x4 poses."""
    solutions = []
    for X, P in zip(X_world, X_cam, strict=True):
        uv = P[:, :2] / P[:, 2:]
        _, rvecs, tvecs = cv2.solveP3P(X, uv, np.eye(3), None, flags=cv2.SOLVEPNP_P3P)
        poses = []
        for r, t in zip(rvecs, tvecs, strict=True):
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = cv2.Rodrigues(r)[0], t.ravel()
            poses.append(T)
        solutions.append(poses)
    return solutions


def test_noise_free_triples_give_the_true_pose_float64():
    """At least as exact as OpenCV's P3P on the same 2000 triples."""
    rng = np.random.default_rng(0)
    T, X, P = _triples(rng, 2000)
    error = _closest(*jf.pose.p3p(X, P), T)
    reference = np.array(
        [min(np.abs(S - T_k).max() for S in s) for s, T_k in zip(_opencv(X, P), T, strict=True)]
    )
    assert np.isfinite(error).all()
    assert np.median(error) < 1e-13 and np.quantile(error, 0.99) < 1e-10
    # The worst triples are nearly collinear in the world (the rotation about that line is
    # ill-conditioned); there OpenCV's error is as large or larger.
    assert error.max() <= max(reference.max(), 1e-10), (error.max(), reference.max())


def test_solutions_match_opencv():
    rng = np.random.default_rng(1)
    _, X, P = _triples(rng, 300)
    ours, valid = (np.asarray(a) for a in jf.pose.p3p(X, P))
    matched = 0
    for k, reference in enumerate(_opencv(X, P)):
        mine = ours[k][valid[k]]
        for S in reference:
            assert np.abs(mine - S).max(axis=(-2, -1)).min() < 1e-7
            matched += 1
        # Each of ours is one of OpenCV's (ours may repeat a double root).
        for S in mine:
            assert min(np.abs(S - R).max() for R in reference) < 1e-7
    assert matched >= 300


def test_float32():
    """float32 finds the true pose to about 1e-6 (median) and within 1e-2 on almost every
    triple."""
    rng = np.random.default_rng(2)
    T, X, P = _triples(rng, 2000, np.float32)
    T_solutions, valid = jf.pose.p3p(X, P)
    assert T_solutions.dtype == jnp.float32
    error = _closest(T_solutions, valid, T)
    assert np.median(error) < 1e-5
    assert np.mean(error < 1e-2) > 0.99


def _near_degenerate(rng, n, kind):
    """n random poses and camera-frame points that make nearly parallel bearings: distant
    points (about 1000 units ahead) or a thin triangle (the third point 0.1 per axis off the line
    through the other two, which are about 2.3 apart)."""
    T, _, X_cam = _triples(rng, n)
    if kind == "distant":
        X_cam = X_cam + np.array([0.0, 0.0, 994.0])
    else:
        X_cam[:, 2] = 0.3 * X_cam[:, 0] + 0.7 * X_cam[:, 1] + 0.1 * rng.normal(size=(n, 3))
    X_world = np.einsum("nji,nkj->nki", T[:, :3, :3], X_cam - T[:, None, :3, 3])
    return T, X_world, X_cam


@pytest.mark.parametrize(
    ("kind", "median_factor", "p90_factor"), [("distant", 3, 3), ("thin", 10, 20)]
)
def test_float32_near_degenerate_as_exact_as_its_input_allows(kind, median_factor, p90_factor):
    """Nearly parallel bearings in float32: almost always a solution, and errors within a few
    times those of a float64 solve of the same float32 input (the error its rounding alone
    causes). `y_i . y_j` near 1 in float32 would lose them (module docstring)."""
    rng = np.random.default_rng(5)
    T, X, P = _near_degenerate(rng, 2000, kind)
    X, P = X.astype(np.float32), P.astype(np.float32)
    error = _closest(*jf.pose.p3p(X, P), T)
    floor = _closest(*jf.pose.p3p(X.astype(np.float64), P.astype(np.float64)), T)
    found, floor_found = np.isfinite(error), np.isfinite(floor)
    assert found.mean() > 0.99 and floor_found.mean() > 0.99
    error, floor = error[found], floor[floor_found]
    assert np.median(error) < median_factor * np.median(floor)
    assert np.quantile(error, 0.9) < p90_factor * np.quantile(floor, 0.9)


def test_degenerate_and_bad_input():
    rng = np.random.default_rng(3)
    T, X, P = _triples(rng, 4)
    collinear = X.copy()
    collinear[:, 2] = 0.3 * X[:, 0] + 0.7 * X[:, 1]
    _, valid = jf.pose.p3p(collinear, P)
    assert not np.asarray(valid).any()
    nan = P.copy()
    nan[0, 1, 0] = np.nan
    T_solutions, valid = jf.pose.p3p(X, nan)
    assert not np.asarray(valid)[0].any() and np.asarray(valid)[1:].any(axis=-1).all()
    assert np.isfinite(np.asarray(T_solutions)).all()
    coincident = X.copy()
    coincident[:, 1] = X[:, 0]
    assert not np.asarray(jf.pose.p3p(coincident, P)[1]).any()
    with pytest.raises(ValueError, match=r"points_world must have shape \(\.\.\., 3, 3\)"):
        jf.pose.p3p(X[:, :2], P)
    with pytest.raises(ValueError, match="batch dimensions do not broadcast"):
        jf.pose.p3p(X[:3], P)


def test_jit_vmap_and_broadcasting():
    rng = np.random.default_rng(4)
    T, X, P = _triples(rng, 6)
    direct = jf.pose.p3p(X, P)
    jitted = jax.jit(jax.vmap(jf.pose.p3p))(X, P)
    for a, b in zip(direct, jitted, strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-12)
    # One set of world points against a (2, 6) batch of bearings.
    T_b, valid_b = jf.pose.p3p(X[0], np.stack([P, P]))
    assert T_b.shape == (2, 6, 4, 4, 4) and valid_b.shape == (2, 6, 4)


def _solution_loss(weights, index):
    """A loss of each problem's solution `index` (fixed), summed over the problems."""

    def loss(X, y):
        T_solutions, _ = jf.pose.p3p(X, y)
        chosen = jnp.take_along_axis(T_solutions, index[:, None, None, None], axis=1)[:, 0]
        return jnp.sum(weights * chosen)

    return loss


def test_gradients_match_finite_differences():
    """Reverse and forward mode through the solver, with respect to the world points and the
    bearings, against central differences (float64); finite in float32. The derivative is that
    of the depths solving the three quadrics (implicit in the solve), so it holds for every
    valid solution, not only the true pose."""
    rng = np.random.default_rng(5)
    T, X, P = _triples(rng, 6)
    T_solutions, valid = jf.pose.p3p(X, P)
    valid = np.asarray(valid)
    # Per problem its last valid solution (the true pose is not always among the last).
    index = jnp.asarray(3 - np.argmax(valid[:, ::-1], axis=1))
    weights = jnp.asarray(rng.normal(size=(1, 4, 4)))
    loss = _solution_loss(weights, index)
    grad_X, grad_y = (np.asarray(g) for g in jax.grad(loss, argnums=(0, 1))(X, P))
    assert np.isfinite(grad_X).all() and np.isfinite(grad_y).all()
    h = 1e-6
    for argnum, (base, gradient) in enumerate(((X, grad_X), (P, grad_y))):
        numeric = np.zeros_like(base)
        for k in np.ndindex(base.shape[1:]):
            step = np.zeros_like(base)
            step[(slice(None), *k)] = h
            args_plus, args_minus = [X, P], [X, P]
            args_plus[argnum], args_minus[argnum] = base + step, base - step
            # Each problem's loss depends on its own inputs only: one difference per entry.
            plus = jax.vmap(lambda a, b, i: _solution_loss(weights, i[None])(a[None], b[None]))
            numeric[(slice(None), *k)] = (
                np.asarray(plus(*args_plus, index)) - np.asarray(plus(*args_minus, index))
            ) / (2 * h)
        np.testing.assert_allclose(gradient, numeric, rtol=1e-5, atol=1e-6 * np.abs(numeric).max())
    # Forward mode: the directional derivative along a random direction of the bearings.
    direction = rng.normal(size=P.shape)
    _, forward = jax.jvp(lambda y: loss(X, y), (jnp.asarray(P),), (jnp.asarray(direction),))
    np.testing.assert_allclose(float(forward), np.sum(grad_y * direction), rtol=1e-9)
    # float32: finite.
    X32, P32 = X.astype(np.float32), P.astype(np.float32)
    grads32 = jax.grad(_solution_loss(weights.astype(np.float32), index), argnums=(0, 1))(X32, P32)
    assert all(np.isfinite(np.asarray(g)).all() for g in grads32)


def test_gradients_of_degenerate_and_invalid_entries_are_zero_not_nan():
    """A loss of the valid solutions only (invalid entries masked): a degenerate problem in the
    batch (collinear world points, no valid solution) gets a zero gradient and leaves the other
    problems' gradients as they are alone."""
    rng = np.random.default_rng(6)
    _, X, P = _triples(rng, 3)
    X[1, 2] = 0.3 * X[1, 0] + 0.7 * X[1, 1]

    def loss(X, y):
        T_solutions, valid = jf.pose.p3p(X, y)
        return jnp.sum(jnp.where(valid[..., None, None], T_solutions, 0.0) ** 2)

    grad_X, grad_y = (np.asarray(g) for g in jax.grad(loss, argnums=(0, 1))(X, P))
    assert np.isfinite(grad_X).all() and np.isfinite(grad_y).all()
    assert not np.asarray(jf.pose.p3p(X[1], P[1])[1]).any()
    np.testing.assert_array_equal(grad_X[1], 0.0)
    np.testing.assert_array_equal(grad_y[1], 0.0)
    alone = jax.grad(loss, argnums=(0, 1))(X[::2], P[::2])
    np.testing.assert_allclose(grad_X[::2], np.asarray(alone[0]), rtol=1e-12)
    np.testing.assert_allclose(grad_y[::2], np.asarray(alone[1]), rtol=1e-12)
