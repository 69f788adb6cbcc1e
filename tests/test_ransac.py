"""`pose.ransac`: poses from correspondences with outliers against the truth and OpenCV's
`solvePnPRansac`, reproducibility, and every way the input can defeat it (one batch, one
compile)."""

from __future__ import annotations

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxframes as jf
from jaxframes import _ransac
from jaxframes.pose import Status

N = 200
K = np.array([[600.0, 0.0, 320.0], [0.0, 600.0, 240.0], [0.0, 0.0, 1.0]])


def _scene(rng, outliers):
    """A pose, N world points seen at depths 4-8 over a 640x480 image with 1 px noise, and
    the first `outliers * N` pixels replaced by uniform ones."""
    R = np.asarray(jf.so3.exp(jnp.asarray(0.3 * rng.normal(size=3))))
    t = 0.5 * rng.normal(size=3)
    uv = rng.uniform([0, 0], [640, 480], size=(N, 2))
    depth = rng.uniform(4, 8, size=N)
    X_cam = np.concatenate([(uv - K[:2, 2]) / 600 * depth[:, None], depth[:, None]], axis=-1)
    X = (X_cam - t) @ R
    pixels = uv + rng.normal(size=uv.shape)
    bad = int(outliers * N)
    pixels[:bad] = rng.uniform([0, 0], [640, 480], size=(bad, 2))
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T, X, pixels, np.arange(N) >= bad


@pytest.fixture(scope="module")
def batch():
    """Eight problems: four solvable ones (0, 50, 80 % outliers, and 50 % with masked NaN
    rows), then all outliers, collinear points, an unmasked NaN pixel, three usable points."""
    rng = np.random.default_rng(0)
    scenes = [_scene(rng, r) for r in (0.0, 0.5, 0.8, 0.5, 1.0, 0.3, 0.3, 0.3)]
    T, X, uv, truth = (np.stack(a) for a in zip(*scenes, strict=True))
    mask = np.ones((8, N), bool)
    mask[3, :20] = False
    uv[3, :20] = np.nan
    line = rng.normal(size=3)
    X[5] = np.linspace(-1, 1, N)[:, None] * line + X[5, :1]
    uv[5] = np.asarray(jf.camera.project(K, X[5] @ T[5, :3, :3].T + T[5, :3, 3]))
    uv[6, 100, 0] = np.nan
    mask[7, 3:] = False
    result = jf.pose.ransac(K, X, uv, key=jax.random.key(0), mask=mask)
    return T, X, uv, truth, mask, result


def _rotation_error_deg(A, B):
    R = np.asarray(A)[..., :3, :3] @ np.swapaxes(np.asarray(B)[..., :3, :3], -1, -2)
    return np.degrees(np.arccos(np.clip((np.trace(R, axis1=-2, axis2=-1) - 1) / 2, -1, 1)))


def test_solvable_problems_find_the_pose_and_the_inliers(batch):
    T, X, uv, truth, mask, result = batch
    solvable = slice(0, 4)
    assert np.asarray(result.ok)[solvable].all(), np.asarray(result.status)
    assert (_rotation_error_deg(result.T_cam_world, T)[solvable] < 0.5).all()
    t_error = np.linalg.norm(
        np.asarray(result.T_cam_world)[solvable, :3, 3] - T[solvable, :3, 3], axis=-1
    )
    assert (t_error < 0.05).all()
    inliers = np.asarray(result.inliers)[solvable]
    true = truth[solvable] & mask[solvable]
    recall = (inliers & true).sum() / true.sum()
    precision = (inliers & true).sum() / inliers.sum()
    assert recall > 0.97 and precision > 0.97, (recall, precision)
    np.testing.assert_array_equal(np.asarray(result.num_inliers)[solvable], inliers.sum(-1))
    assert not inliers[3, :20].any()  # masked rows are never inliers
    # The adaptive stop: one step without outliers (two lanes of 64 samples: seven problems
    # search at first, in eight lanes), more at 80 %.
    rounds = np.asarray(result.rounds)
    assert rounds[0] == 128 and rounds[2] > rounds[1] >= 64


def test_failures_report_a_status_and_no_pose(batch):
    *_, result = batch
    status = np.asarray(result.status)[4:]
    expected = [
        Status.TOO_FEW_INLIERS,
        Status.DEGENERATE,
        Status.INVALID_INPUT,
        Status.TOO_FEW_POINTS,
    ]
    np.testing.assert_array_equal(status, expected)
    assert not np.asarray(result.ok)[4:].any()
    np.testing.assert_array_equal(
        np.asarray(result.T_cam_world)[4:], np.broadcast_to(np.eye(4), (4, 4, 4))
    )
    assert not np.asarray(result.inliers)[4:].any() and not np.asarray(result.num_inliers)[4:].any()


def test_matches_opencv_solvepnpransac(batch):
    """OpenCV's AP3P RANSAC (its own LM refinement on the inliers) on the solvable problems:
    our rotation error is no larger than about OpenCV's."""
    T, X, uv, _, mask, result = batch
    ours = _rotation_error_deg(result.T_cam_world, T)[:4]
    theirs = []
    for k in range(4):
        use = mask[k]
        ok, r, t, _ = cv2.solvePnPRansac(
            X[k, use],
            uv[k, use],
            K,
            None,
            iterationsCount=10000,
            reprojectionError=4.0,
            confidence=0.9999,
            flags=cv2.SOLVEPNP_AP3P,
        )
        assert ok
        theirs.append(_rotation_error_deg(cv2.Rodrigues(r)[0], T[k]))
    assert np.median(ours) <= 1.25 * np.median(theirs) + 1e-3, (ours, theirs)


def test_same_key_same_result_and_batch_axes(batch):
    T, X, uv, _, mask, result = batch
    again = jf.pose.ransac(K, X, uv, key=jax.random.key(0), mask=mask)
    for a, b in zip(
        jax.tree_util.tree_leaves(result), jax.tree_util.tree_leaves(again), strict=True
    ):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    other = jf.pose.ransac(K, X, uv, key=jax.random.key(1), mask=mask)
    assert np.asarray(other.ok)[:4].all()
    assert _rotation_error_deg(other.T_cam_world, T)[:4].max() < 0.5


def test_stopped_problems_hand_their_lanes_to_those_still_searching():
    """Seven problems without outliers stop after their first lane; the eighth (all outliers,
    so it searches to `max_rounds`) then runs all eight lanes a step: 1000 samples in 64-sample
    lanes are 16 lanes (1024 samples) in three steps (1, 8 and 7 lanes), not sixteen."""
    rng = np.random.default_rng(11)
    scenes = [_scene(rng, 0.0) for _ in range(7)] + [_scene(rng, 1.0)]
    T, X, uv, _ = (np.stack(a) for a in zip(*scenes, strict=True))
    result = jf.pose.ransac(K, X, uv, key=jax.random.key(2), max_rounds=1000)
    rounds, status = np.asarray(result.rounds), np.asarray(result.status)
    np.testing.assert_array_equal(rounds, [64] * 7 + [1024])
    assert np.asarray(result.ok)[:7].all() and status[7] == Status.TOO_FEW_INLIERS
    assert (_rotation_error_deg(result.T_cam_world, T)[:7] < 0.5).all()
    # The allocation itself: the eighth problem's lanes at its second and third steps, and
    # three searching problems sharing eight lanes.
    options = _ransac._Options(4.0, 0.9999, 1000, 64, 6, 2)
    searching = jnp.arange(8) == 7
    for before, lanes in ((64, 8), (576, 7)):
        problem, idle, _ = _ransac._lanes(searching, jnp.full(8, before), options)
        np.testing.assert_array_equal(problem[:lanes], 7)
        np.testing.assert_array_equal(idle, np.arange(8) >= lanes)
    problem, idle, _ = _ransac._lanes(jnp.arange(8) < 3, jnp.zeros(8, jnp.int32), options)
    np.testing.assert_array_equal(problem, [0, 0, 0, 1, 1, 1, 2, 2])
    assert not np.asarray(idle).any()


def test_all_outliers_give_no_pose_however_many_points():
    """Uniform pixels only: with 1000 of them, a wrong pose gathers 5-8 points within 4 px by
    chance (the most of its search's poses, refined), so a fixed least count of 6 let about a
    third of such problems through as successes. The default least count is above chance
    (`_ransac._chance_inliers`); with it none gets through, and a solvable problem of the same
    size still does."""
    rng = np.random.default_rng(6)
    X = rng.normal(size=(12, 1000, 3)) + np.array([0.0, 0.0, 6.0])
    uv = rng.uniform([0, 0], [640, 480], size=(12, 1000, 2))
    T = np.eye(4)
    T[:3, 3] = rng.normal(size=3) * 0.3
    inliers = slice(900, None)  # the last problem: 10 % inliers
    uv[-1, inliers] = np.asarray(jf.camera.project(K, X[-1, inliers] + T[:3, 3]))
    uv[-1, inliers] += rng.normal(size=(100, 2))
    result = jf.pose.ransac(K, X, uv, key=jax.random.key(0))
    status = np.asarray(result.status)
    np.testing.assert_array_equal(status[:-1], Status.TOO_FEW_INLIERS)
    assert status[-1] == Status.SUCCESS
    assert _rotation_error_deg(result.T_cam_world[-1], T) < 0.5
    fixed = jf.pose.ransac(K, X, uv, key=jax.random.key(0), min_inliers=6)
    assert np.asarray(fixed.ok)[:-1].any()  # what the fixed count of 6 let through


def test_local_optimisation_recovers_from_a_noisy_start():
    """At 90 % outliers a pose from a noisy all-inlier sample can be a few degrees off, with
    few of its 20 inliers within the threshold but most within three. From starts 2.5 degrees
    off (rotated about the inliers' centroid) the local optimisation ends within 0.5 degrees,
    with 19 or 20 of the inliers and at most one outlier. Its first round's wide window is what
    makes it: with both rounds at the threshold, two of these six end 2.5 and 10.7 degrees off
    (one refinement failing on its 2 inliers)."""
    rng = np.random.default_rng(0)
    scenes = [_scene(rng, 0.9) for _ in range(6)]
    T, X, uv, truth = (np.stack(a) for a in zip(*scenes, strict=True))
    axis = rng.normal(size=(6, 3))
    R = np.asarray(
        jf.so3.exp(
            jnp.asarray(axis * np.radians(2.5) / np.linalg.norm(axis, axis=-1, keepdims=True))
        )
    )
    centre = np.stack([X[b, truth[b]].mean(0) for b in range(6)])
    turn = np.broadcast_to(np.eye(4), (6, 4, 4)).copy()
    turn[:, :3, :3] = R
    turn[:, :3, 3] = centre - np.einsum("bij,bj->bi", R, centre)
    options = _ransac._Options(4.0, 0.9999, 10000, 64, 6, 2)
    K_, start, X_, uv_ = (
        jnp.asarray(a, jnp.float32) for a in (np.broadcast_to(K, (6, 3, 3)), T @ turn, X, uv)
    )
    usable = jnp.ones((6, N), bool)
    near = np.asarray(_ransac._inliers(options, K_, start, X_, uv_, usable, None)).sum(-1)
    assert (near < 6).any(), near  # some starts see few inliers within the threshold
    T_end, inliers, ok, _ = _ransac._local_optimisation(options, K_, start, X_, uv_, usable, None)
    assert np.asarray(ok).all()
    assert (_rotation_error_deg(T_end, T) < 0.5).all(), _rotation_error_deg(T_end, T)
    inliers = np.asarray(inliers)
    assert (inliers[truth].reshape(6, -1).sum(-1) >= 19).all()
    assert (inliers[~truth].reshape(6, -1).sum(-1) <= 1).all()


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_scores_without_distortion_equal_the_projection(dtype):
    """The scoring's element-wise pinhole (no distortion) against `camera.project`: the same
    squared errors, infinite for points behind the camera (or on its plane) and NaN pixels."""
    rng = np.random.default_rng(4)
    T = np.asarray(jf.se3.exp(jnp.asarray(rng.normal(size=(6, 6)) * 0.5)))
    P = rng.normal(size=(50, 3)) * 2 + np.array([0.0, 0.0, 3.0])
    P[0] = np.linalg.solve(T[0, :3, :3], -T[0, :3, 3])  # the first pose's camera centre
    uv = rng.uniform([0, 0], [640, 480], size=(50, 2))
    uv[1] = np.nan
    K_skew = K.copy()
    K_skew[0, 1] = 0.7
    ours = np.asarray(
        _ransac._errors(*(jnp.asarray(a, dtype) for a in (K_skew, T, P, uv)), None, "opencv")
    )
    p = np.einsum("hij,nj->hni", T[:, :3, :3], P) + T[:, None, :3, 3]
    pixels = np.asarray(jf.camera.project(jnp.asarray(K_skew, dtype), jnp.asarray(p, dtype)))
    e2 = ((pixels - uv) ** 2).sum(-1)
    expected = np.where(np.isnan(e2), np.inf, e2)
    assert (
        np.isinf(expected[:, 1]).all()
        and np.isinf(expected[0, 0])
        and (expected[:, 2:] < np.inf).any()
    )
    np.testing.assert_array_equal(np.isinf(ours), np.isinf(expected))
    finite = np.isfinite(expected)
    np.testing.assert_allclose(
        ours[finite], expected[finite], rtol=1e-4 if dtype == np.float32 else 1e-10
    )


def test_gradients_through_the_final_refinement_match_central_differences():
    """`jax.grad` of a loss of the pose with respect to the pixels and the points: the search's
    choice and the inlier set held, the derivative of the refined optimum, against central
    differences of whole ransac calls (small steps leave the choice as it is); outliers get
    none."""
    rng = np.random.default_rng(3)
    _, X, uv, truth = _scene(rng, 0.3)
    key = jax.random.key(0)
    W = jnp.asarray(rng.normal(size=(3, 4)))

    def loss(uv, X):
        return jnp.sum(jf.pose.ransac(K, X, uv, key=key).T_cam_world[:3] * W)

    g_uv, g_X = jax.grad(loss, argnums=(0, 1))(jnp.asarray(uv), jnp.asarray(X))
    g_uv, g_X = np.asarray(g_uv), np.asarray(g_X)
    assert np.isfinite(g_uv).all() and np.isfinite(g_X).all()
    assert not g_uv[~truth].any() and not g_X[~truth].any()
    h = 1e-5
    for which, grad, base in ((0, g_uv, uv), (1, g_X, X)):
        for row in rng.choice(np.flatnonzero(truth), 3, replace=False):
            for col in range(base.shape[1]):
                step = np.zeros_like(base)
                step[row, col] = h
                args = [uv, X]
                args[which] = base + step
                up = float(loss(*map(jnp.asarray, args)))
                args[which] = base - step
                down = float(loss(*map(jnp.asarray, args)))
                central = (up - down) / (2 * h)
                assert abs(grad[row, col] - central) <= 1e-5 * abs(central) + 1e-9, (
                    which,
                    row,
                    col,
                    grad[row, col],
                    central,
                )


def test_bad_arguments():
    rng = np.random.default_rng(1)
    _, X, uv, _ = _scene(rng, 0.0)
    key = jax.random.key(0)
    with pytest.raises(ValueError, match="at least 4 points"):
        jf.pose.ransac(K, X[:3], uv[:3], key=key)
    with pytest.raises(ValueError, match="same N"):
        jf.pose.ransac(K, X, uv[:-1], key=key)
    with pytest.raises(ValueError, match="threshold must be > 0"):
        jf.pose.ransac(K, X, uv, key=key, threshold=0.0)
    with pytest.raises(ValueError, match="max_rounds"):
        jf.pose.ransac(K, X, uv, key=key, max_rounds=0)
    with pytest.raises(TypeError):
        jf.pose.ransac(K, X, uv, key=key, mask=np.ones(N))


def test_distortion():
    """Pixels through OpenCV's distortion: the rays are undistorted before P3P and the poses
    scored and refined through it."""
    rng = np.random.default_rng(5)
    dist = np.array([-0.2, 0.05, 0.001, -0.002, 0.0])
    scenes = [_scene(rng, 0.5) for _ in range(2)]
    T, X, uv, truth = (np.stack(a) for a in zip(*scenes, strict=True))
    X_cam = np.einsum("bij,bnj->bni", T[:, :3, :3], X) + T[:, None, :3, 3]
    clean = np.asarray(jf.camera.project(K, X_cam, distortion=dist))
    uv = np.where(truth[..., None], clean + rng.normal(size=clean.shape), uv)
    result = jf.pose.ransac(K, X, uv, key=jax.random.key(3), distortion=dist)
    assert np.asarray(result.ok).all()
    assert (_rotation_error_deg(result.T_cam_world, T) < 0.5).all()
    inliers = np.asarray(result.inliers)
    assert (inliers & truth).sum() / truth.sum() > 0.97 and not (inliers & ~truth).sum() > 2


def test_under_jit_and_vmap(batch):
    """Inside a caller's jit, and vmapped over problems with a key each: the same poses as
    the direct batched call where the keys agree."""
    T, X, uv, _, mask, result = batch
    key = jax.random.key(0)
    jitted = jax.jit(lambda X, uv, mask: jf.pose.ransac(K, X, uv, key=key, mask=mask))
    again = jitted(X, uv, mask)
    np.testing.assert_array_equal(np.asarray(again.status), np.asarray(result.status))
    np.testing.assert_allclose(
        np.asarray(again.T_cam_world), np.asarray(result.T_cam_world), atol=1e-9
    )
    keys = jax.random.split(jax.random.key(7), 2)
    mapped = jax.vmap(lambda X, uv, k: jf.pose.ransac(K, X, uv, key=k))(X[:2], uv[:2], keys)
    assert np.asarray(mapped.ok).all()
    assert (_rotation_error_deg(mapped.T_cam_world, T[:2]) < 0.5).all()
