"""Tests of `jaxframes.pose` (refine, pnp, align) and `jaxframes.optim`.

References are independent of jaxframes: OpenCV's `solvePnPRefineLM` / `solvePnP` /
`projectPoints` (float64, tight criteria), SciPy's `least_squares(method="lm")` on a
rotation-vector parameterisation (float64, xtol = ftol = gtol = 1e-15), a NumPy Umeyama (SVD)
alignment, and central finite differences.

The synthetic problems are those of a 640 x 480 camera with fx ~ fy ~ 500 px: N = 120 points
4-8 m in front of it, anywhere in the image, random camera rotations, pixel noise with a
standard deviation drawn in [0.5, 1] px per problem. The starts are the true pose rotated by
5 degrees about a random axis and with the camera centre moved by 5 % of its distance to the
points' centroid ("easy"), or 30 degrees and 30 % ("hard").

Compilation dominates the run time, so every `refine` call on the main problem sets goes through
one jitted function with one shape, (B, N) = (64, 120), float64 with a per-problem K and an
explicit mask (the ragged, degenerate, robust and finite-difference batches are all laid out in
that shape). OpenCV is optional: the tests that need it are skipped without it.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from _samples import assert_close, assert_finite, rigid_frames, rodrigues
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

import jaxframes as jf
import jaxframes._pose as pose_impl
import jaxframes.camera as camera
import jaxframes.optim as optim
import jaxframes.pose as pose

WIDTH, HEIGHT = 640, 480
K = np.array([[500.0, 0.0, 319.5], [0.0, 502.0, 239.5], [0.0, 0.0, 1.0]])
B, N = 64, 120
KB = np.broadcast_to(K, (B, 3, 3)).copy()
ALL = np.ones((B, N), bool)
DIST5 = np.array([-0.28, 0.07, 1e-3, -2e-3, 0.01])


_refine = jax.jit(
    pose.refine,
    static_argnames=(
        "loss",
        "max_iterations",
        "step_tolerance",
        "cost_tolerance",
        "gradient_tolerance",
        "initial_damping",
    ),
)
_pnp = jax.jit(pose.pnp)
_align = jax.jit(pose.align, static_argnames="with_scale")

CONVERGED = {int(pose.Status.CONVERGED_STEP), int(pose.Status.CONVERGED_COST)}
CONVERGED |= {int(pose.Status.CONVERGED_GRADIENT)}


def _cv2():
    return pytest.importorskip("cv2")


# ----------------------------------------------------------------------------------------------
# Synthetic problems and references


def _frames(R, t):
    T = np.zeros(R.shape[:-2] + (4, 4))
    T[..., :3, :3], T[..., :3, 3], T[..., 3, 3] = R, t, 1.0
    return T


def _scene(rng, b=B, n=N, noise=(0.5, 1.0), planar=False):
    """`b` problems: true T_cam_world, world points, noisy pixels and noise-free pixels."""
    u = rng.uniform(10, WIDTH - 10, (b, n))
    v = rng.uniform(10, HEIGHT - 10, (b, n))
    x, y = (u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1]
    if planar:  # a tilted plane Z = c + a X + b Y in the camera frame, depths ~ 4-9 m
        a, bb = rng.uniform(-0.25, 0.25, (2, b, 1))
        c = rng.uniform(5.0, 6.0, (b, 1))
        z = c / (1 - a * x - bb * y)
    else:
        z = rng.uniform(4.0, 8.0, (b, n))
    p_cam = np.stack([x * z, y * z, z], -1)
    R = Rotation.random(b, random_state=rng).as_matrix()
    t = rng.normal(size=(b, 3))
    P = np.einsum("bji,bnj->bni", R, p_cam - t[:, None])  # R^T (p_cam - t)
    clean = np.stack([u, v], -1)
    sigma = rng.uniform(*noise, (b, 1, 1))
    return _frames(R, t), P, clean + sigma * rng.normal(size=clean.shape), clean


def _centres(T):
    return -np.einsum("...ji,...j->...i", T[..., :3, :3], T[..., :3, 3])


def _perturb(rng, T, P, degrees, fraction):
    """Rotate each camera by `degrees` about a random axis and move its centre by `fraction`
    of its distance to the points' centroid, in a random direction."""
    b = len(T)
    axes = rng.normal(size=(b, 3))
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    R0 = rodrigues(np.deg2rad(degrees) * axes) @ T[:, :3, :3]
    c = _centres(T)
    distance = np.linalg.norm(P.mean(1) - c, axis=-1, keepdims=True)
    d = rng.normal(size=(b, 3))
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    c0 = c + fraction * distance * d
    return _frames(R0, -np.einsum("bij,bj->bi", R0, c0))


def _pose_errors(T_a, T_b):
    """Rotation angle of `R_a^T R_b` (radians) and camera-centre distance (m), per problem."""
    T_a, T_b = np.asarray(T_a, np.float64), np.asarray(T_b, np.float64)
    R = np.swapaxes(T_a[..., :3, :3], -1, -2) @ T_b[..., :3, :3]
    angle = Rotation.from_matrix(R.reshape(-1, 3, 3)).magnitude().reshape(R.shape[:-2])
    return angle, np.linalg.norm(_centres(T_a) - _centres(T_b), axis=-1)


def _rms(T, P, U, dist=None, mask=None):
    """Float64 OpenCV reprojection RMS (root mean squared point residual norm), per problem."""
    cv2 = _cv2()
    T, P, U = (np.asarray(a, np.float64) for a in (T, P, U))
    out = []
    for b in range(len(T)):
        keep = slice(None) if mask is None else mask[b]
        rvec, _ = cv2.Rodrigues(T[b, :3, :3])
        d = np.zeros(5) if dist is None else dist
        uv, _ = cv2.projectPoints(P[b][keep], rvec, T[b, :3, 3], K, d)
        out.append(np.sqrt(np.mean(np.sum((uv[:, 0] - U[b][keep]) ** 2, -1))))
    return np.array(out)


def _cv_refine(T0, P, U, dist=None):
    """cv2.solvePnPRefineLM from the same starts, tight criteria: poses and RMS."""
    cv2 = _cv2()
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 200, 1e-15)
    T0, P, U = (np.asarray(a, np.float64) for a in (T0, P, U))
    d = np.zeros(5) if dist is None else np.asarray(dist, np.float64)
    out = []
    for b in range(len(T0)):
        rvec, _ = cv2.Rodrigues(T0[b, :3, :3])
        tvec = T0[b, :3, 3].reshape(3, 1).copy()
        rvec, tvec = cv2.solvePnPRefineLM(P[b], U[b], K, d, rvec, tvec, criteria)
        out.append(_frames(cv2.Rodrigues(rvec)[0], tvec[:, 0]))
    T = np.stack(out)
    return T, _rms(T, P, U, dist)


def _robust_rho(s, loss, c):
    if loss == "l2":
        return s
    if loss == "huber":
        return np.where(s <= c * c, s, 2 * c * np.sqrt(s) - c * c)
    return c * c * np.log1p(s / (c * c))  # cauchy


def _scipy_refine(T0, P, U, loss="l2", c=1.0, mask=None):
    """Independent float64 optimum: LM on (rotation vector, t) from the same start.

    The robust cost `1/2 sum rho(|r_i|^2)` is written as least squares of `sqrt(rho(|r_i|^2))`.
    Returns the poses and the costs `1/2 sum_i rho(|r_i|^2)`.
    """
    poses, costs = [], []
    for b in range(len(T0)):
        keep = slice(None) if mask is None else mask[b]
        Pb, Ub = P[b][keep], U[b][keep]

        def residuals(x, Pb=Pb, Ub=Ub):
            p = Pb @ rodrigues(x[:3]).T + x[3:]
            r = (p[:, :2] / p[:, 2:]) @ K[:2, :2].T + K[:2, 2] - Ub
            if loss == "l2":
                return r.ravel()
            return np.sqrt(_robust_rho(np.sum(r * r, -1), loss, c))

        x0 = np.concatenate([Rotation.from_matrix(T0[b, :3, :3]).as_rotvec(), T0[b, :3, 3]])
        sol = least_squares(residuals, x0, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15)
        poses.append(_frames(rodrigues(sol.x[:3]), sol.x[3:]))
        costs.append(0.5 * np.sum(sol.fun**2))
    return np.stack(poses), np.array(costs)


def _numpy(result):
    return jax.tree_util.tree_map(np.asarray, result)


def _run(T0, P, U, mask=ALL, K_=KB, dtype=np.float64, **kwargs):
    """The shared jitted refine on a (B, N) batch, as NumPy arrays."""
    args = (np.asarray(a, dtype) for a in (K_, T0, P, U))
    return _numpy(_refine(*args, mask=mask, **kwargs))


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(20240601)
    T, P, U, _ = _scene(rng)
    starts = {"easy": _perturb(rng, T, P, 5, 0.05), "hard": _perturb(rng, T, P, 30, 0.30)}
    return T, P, U, starts


@pytest.fixture(scope="module")
def refined(scene):
    _, P, U, starts = scene
    cache = {}

    def get(start, dtype=np.float64):
        if (start, dtype) not in cache:
            cache[start, dtype] = _run(starts[start], P, U, dtype=dtype)
        return cache[start, dtype]

    return get


# ----------------------------------------------------------------------------------------------
# refine: accuracy against OpenCV and SciPy


@pytest.mark.parametrize("start", ["easy", "hard"])
def test_refine_matches_opencv_float64(scene, refined, start):
    _, P, U, starts = scene
    result = refined(start)
    assert set(np.unique(result.status)) <= CONVERGED, result.status
    assert np.all(result.ok)
    T_cv, rms_cv = _cv_refine(starts[start], P, U)
    # The RMS refine reports, and the RMS of its pose evaluated by OpenCV.
    assert_close(result.rms, rms_cv, atol=1e-9)
    assert_close(_rms(result.T_cam_world, P, U), rms_cv, atol=1e-9)
    # OpenCV's LM stops a little early (its pose is up to 3e-7 m / 3e-8 rad from SciPy's and
    # refine's optimum, which agree to 1e-8, see below): the pose agrees to 1e-6.
    angle, centre = _pose_errors(result.T_cam_world, T_cv)
    assert angle.max() <= 1e-6 and centre.max() <= 1e-6, (angle.max(), centre.max())
    assert np.all(jf.is_rigid(result.T_cam_world, atol=1e-12))


@pytest.mark.parametrize("start", ["easy", "hard"])
def test_refine_matches_scipy_optimum(scene, refined, start):
    _, P, U, starts = scene
    result = refined(start)
    T_sp, cost_sp = _scipy_refine(starts[start], P, U)
    excess = (result.cost - cost_sp) / cost_sp
    assert excess.max() <= 1e-9, excess.max()  # measured <= 2e-14
    # The cost is flat at the optimum (an excess e moves the pose by ~sqrt(e)): 1e-7.
    angle, centre = _pose_errors(result.T_cam_world, T_sp)
    assert angle.max() <= 1e-7 and centre.max() <= 1e-7, (angle.max(), centre.max())


@pytest.mark.parametrize("start", ["easy", "hard"])
def test_refine_matches_opencv_float32(scene, refined, start):
    _, P, U, starts = scene
    result = refined(start, np.float32)
    assert result.T_cam_world.dtype == np.float32 and result.rms.dtype == np.float32
    assert np.all(result.ok), result.status
    # The reference: OpenCV in float64 on the same float32-rounded data and start.
    P32, U32, T32 = (np.asarray(a, np.float32) for a in (P, U, starts[start]))
    T_cv, rms_cv = _cv_refine(T32, P32, U32)
    assert_close(result.rms, rms_cv, atol=1e-4)
    # Float32 fixes the optimum only to where the cost changes by its rounding (eps * cost):
    # ~1e-4 relative in the pose (measured 2e-5 m at 6 m, 5e-6 rad).
    angle, centre = _pose_errors(result.T_cam_world, T_cv)
    assert angle.max() <= 5e-5 and centre.max() <= 2e-4, (angle.max(), centre.max())


def test_refine_predicted_decrease_saves_an_evaluation(scene, refined):
    """Least squares: a proposed step whose predicted decrease is below cost_tolerance * cost
    is taken without evaluating it. Without that criterion (cost_tolerance = 0) the same
    optimum takes one more pass over the points."""
    _, P, U, starts = scene
    default = refined("easy")
    without = _run(starts["easy"], P, U, cost_tolerance=0.0)
    assert np.all(default.ok) and np.all(without.ok)
    assert np.all(default.status == int(pose.Status.CONVERGED_COST)), default.status
    saved = without.iterations - default.iterations
    assert np.all(saved >= 0) and saved.mean() >= 0.9, saved
    # Both stop within step_tolerance * (1 + |t|) ~ 5e-8 of the optimum, where the cost is flat.
    assert_close(default.T_cam_world, without.T_cam_world, atol=1e-7)
    assert_close(default.cost, without.cost, atol=0, rtol=1e-13)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_refine_called_directly(scene, refined, dtype):
    """Called outside a trace, refine compiles with CPU_COMPILER_OPTIONS (reassociated sums):
    the same accuracy against OpenCV as the jitted call above, and the same poses; as does a
    caller's own jit with those options (the documented way inside a jit)."""
    _, P, U, starts = scene
    cpu = jax.default_backend() == "cpu"
    compiled_before = pose_impl._refine_cpu._cache_size()
    args = tuple(np.asarray(a, dtype) for a in (KB, starts["hard"], P, U))
    direct = _numpy(pose.refine(*args, mask=ALL))
    assert pose_impl._refine_cpu._cache_size() == compiled_before + cpu
    # A second call reuses the checks of the first (by argument signature) and its compilation.
    again = _numpy(pose.refine(*args, mask=ALL))
    assert pose_impl._refine_cpu._cache_size() == compiled_before + cpu
    np.testing.assert_array_equal(again.T_cam_world, direct.T_cam_world)
    with pytest.raises(ValueError, match="mask"):  # another signature is checked again
        pose.refine(*args, mask=ALL[:, :-1])
    own_jit = jax.jit(pose.refine, compiler_options=pose.CPU_COMPILER_OPTIONS if cpu else None)
    own = _numpy(own_jit(*args, mask=ALL))
    assert np.all(own.ok) and np.all(own.iterations == direct.iterations)
    assert_close(own.T_cam_world, direct.T_cam_world, atol=1e-12 if dtype == np.float64 else 1e-5)
    assert direct.T_cam_world.dtype == dtype
    assert np.all(direct.ok), direct.status
    P_, U_, T_ = (np.asarray(a, dtype) for a in (P, U, starts["hard"]))
    _, rms_cv = _cv_refine(T_, P_, U_)
    jitted = refined("hard", dtype)
    if dtype == np.float64:
        assert_close(direct.rms, rms_cv, atol=1e-9)
        assert_close(direct.T_cam_world, jitted.T_cam_world, atol=1e-7)
    else:
        assert_close(direct.rms, rms_cv, atol=1e-4)
        angle, centre = _pose_errors(direct.T_cam_world, jitted.T_cam_world)
        assert angle.max() <= 5e-5 and centre.max() <= 2e-4, (angle.max(), centre.max())


# ----------------------------------------------------------------------------------------------
# refine: batching, vmap, ragged masks


def test_refine_batch_equals_one_by_one(scene, refined):
    _, P, U, starts = scene
    batch = refined("hard")
    single = jax.jit(lambda k, t, p, u: pose.refine(k, t, p, u, mask=np.ones(N, bool)))
    for b in range(B):
        one = _numpy(single(K, starts["hard"][b], P[b], U[b]))
        assert one.T_cam_world.shape == (4, 4) and one.status.shape == ()
        # Batched reductions round differently from single ones, and near the optimum either
        # convergence test may fire first: both stop converged, within an iteration.
        assert bool(one.ok) and bool(batch.ok[b]), (one.status, batch.status[b])
        assert abs(int(one.iterations) - int(batch.iterations[b])) <= 1
        # Both stop where the step is below step_tolerance * (1 + |t|) ~ 5e-8 (float64).
        assert_close(one.T_cam_world, batch.T_cam_world[b], atol=1e-7, err_msg=str(b))
        assert_close(one.cost, batch.cost[b], atol=0, rtol=1e-12)


def test_refine_leading_batch_and_vmap(scene, refined):
    _, P, U, starts = scene
    batch = refined("easy")
    T0, P6, U6 = starts["easy"][:6], P[:6], U[:6]
    shaped = _numpy(
        jax.jit(pose.refine)(
            K, T0.reshape(2, 3, 4, 4), P6.reshape(2, 3, N, 3), U6.reshape(2, 3, N, 2)
        )
    )
    assert shaped.T_cam_world.shape == (2, 3, 4, 4)
    for field in ("cost", "rms", "iterations", "ok", "status"):
        assert getattr(shaped, field).shape == (2, 3), field
    assert_close(shaped.T_cam_world.reshape(6, 4, 4), batch.T_cam_world[:6], atol=1e-12)
    np.testing.assert_array_equal(shaped.status.reshape(6), batch.status[:6])

    vmapped = _numpy(jax.jit(jax.vmap(lambda t, p, u: pose.refine(K, t, p, u)))(T0, P6, U6))
    assert vmapped.T_cam_world.shape == (6, 4, 4)
    assert_close(vmapped.T_cam_world, batch.T_cam_world[:6], atol=1e-12)
    np.testing.assert_array_equal(vmapped.status, batch.status[:6])


def test_refine_ragged_mask_padding(scene, refined):
    """Even problems: 50 real points scattered among 120 slots, garbage in the others."""
    _, P, U, starts = scene
    rng = np.random.default_rng(7)
    n_real = 50
    even = np.arange(0, B, 2)
    mask = ALL.copy()
    P_pad, U_pad = P.copy(), U.copy()
    P_small, U_small = np.zeros((len(even), n_real, 3)), np.zeros((len(even), n_real, 2))
    for i, b in enumerate(even):
        slots = np.sort(rng.choice(N, n_real, replace=False))
        mask[b] = False
        mask[b, slots] = True
        P_small[i], U_small[i] = P[b, :n_real], U[b, :n_real]
        P_pad[b, slots], U_pad[b, slots] = P_small[i], U_small[i]
        junk = ~mask[b]
        # NaN, infinity, huge values, points at the camera centre or behind it.
        P_pad[b, junk] = rng.choice([np.nan, np.inf, -1e300, 0.0, 3.0], size=(junk.sum(), 3))
        U_pad[b, junk] = rng.choice([np.nan, -np.inf, 1e300, 320.0], size=(junk.sum(), 2))
        P_pad[b, np.flatnonzero(junk)[:3]] = _centres(starts["easy"][b])  # at the centre
    padded = _run(starts["easy"], P_pad, U_pad, mask=mask)
    small = _numpy(
        jax.jit(pose.refine)(
            np.broadcast_to(K, (len(even), 3, 3)), starts["easy"][even], P_small, U_small
        )
    )
    assert np.all(padded.ok) and np.all(small.ok)
    np.testing.assert_array_equal(padded.status[even], small.status)
    # Summation order differs (120 slots against 50), so equality is to rounding.
    assert_close(padded.T_cam_world[even], small.T_cam_world, atol=1e-10)
    assert_close(padded.cost[even], small.cost, atol=0, rtol=1e-10)
    assert_close(padded.rms[even], small.rms, atol=0, rtol=1e-10)
    # The odd problems are the full ones, unaffected by their garbage-padded neighbours.
    assert_close(padded.T_cam_world[1::2], refined("easy").T_cam_world[1::2], atol=1e-12)


# ----------------------------------------------------------------------------------------------
# refine: robust losses


@pytest.fixture(scope="module")
def outlier_scene():
    rng = np.random.default_rng(99)
    T, P, U, _ = _scene(rng)
    outlier = rng.random((B, N)) < 0.2
    direction = rng.normal(size=(B, N, 2))
    direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
    U_out = U + outlier[..., None] * direction * rng.uniform(20, 100, (B, N, 1))
    T0 = _perturb(rng, T, P, 5, 0.05)
    inlier_optimum = _run(T0, P, U_out, mask=~outlier)
    l2 = _run(T0, P, U_out)
    return T0, P, U_out, inlier_optimum, l2


@pytest.mark.parametrize("loss", ["huber", "cauchy"])
def test_refine_robust_loss(outlier_scene, loss):
    T0, P, U, inliers_only, l2 = outlier_scene
    assert np.all(inliers_only.ok) and np.all(l2.ok)
    c = 2.0
    result = _run(T0, P, U, loss=loss, loss_scale=c)
    assert np.all(result.ok), result.status
    # Its cost is the independent optimum of the same robust cost.
    T_sp, cost_sp = _scipy_refine(T0, P, U, loss=loss, c=c)
    assert ((result.cost - cost_sp) / cost_sp).max() <= 2e-9
    angle_sp, centre_sp = _pose_errors(result.T_cam_world, T_sp)
    # The pose is fixed only as well as the cost: with the default tolerances the cost is
    # within 1e-9 (measured 5e-11 huber, 1e-9 cauchy) and, tightened to 1e-12, even 3e-13 below
    # SciPy's; the pose then still differs by up to 8e-7 m along the cost's flattest
    # direction (camera centre vs depth). So the pose is compared to 1e-6 rad / 1e-5 m.
    assert angle_sp.max() <= 1e-6 and centre_sp.max() <= 1e-5, (angle_sp.max(), centre_sp.max())
    # Close to the inlier-only optimum: the outliers (20 %, 20-100 px) still pull with a
    # bounded weight (huber: |rho'| sqrt(s) = c; cauchy decays), measured max 0.12 deg /
    # 1.2 cm (huber) and 0.04 deg / 0.5 cm (cauchy): tolerance 0.25 deg and 3 cm.
    angle, centre = _pose_errors(result.T_cam_world, inliers_only.T_cam_world)
    assert np.rad2deg(angle.max()) <= 0.25 and centre.max() <= 0.03, (angle.max(), centre.max())
    # The L2 solution is measurably worse, problem by problem (measured >= 0.22 deg).
    angle_l2, centre_l2 = _pose_errors(l2.T_cam_world, inliers_only.T_cam_world)
    assert np.all(angle_l2 > 2 * angle) and np.rad2deg(angle_l2.min()) > 0.1


# ----------------------------------------------------------------------------------------------
# refine: distortion


def test_refine_with_distortion_matches_opencv():
    cv2 = _cv2()
    rng = np.random.default_rng(5)
    T, P, _, _ = _scene(rng)
    U = np.zeros((B, N, 2))
    for b in range(B):
        rvec, _ = cv2.Rodrigues(T[b, :3, :3])
        U[b] = cv2.projectPoints(P[b], rvec, T[b, :3, 3], K, DIST5)[0][:, 0]
    U += rng.uniform(0.5, 1.0, (B, 1, 1)) * rng.normal(size=U.shape)
    T0 = _perturb(rng, T, P, 5, 0.05)
    result = _run(T0, P, U, distortion=DIST5)
    assert np.all(result.ok), result.status
    T_cv, rms_cv = _cv_refine(T0, P, U, DIST5)
    assert_close(result.rms, rms_cv, atol=1e-9)
    angle, centre = _pose_errors(result.T_cam_world, T_cv)
    assert angle.max() <= 1e-6 and centre.max() <= 1e-6, (angle.max(), centre.max())
    # Ignoring the distortion gives a measurably different pose.
    angle_truth, _ = _pose_errors(result.T_cam_world, T)
    angle_nodist, _ = _pose_errors(_run(T0, P, U).T_cam_world, T)
    assert np.median(angle_nodist) > 5 * np.median(angle_truth)


# ----------------------------------------------------------------------------------------------
# refine: degenerate and bad input


@pytest.mark.parametrize("call", ["jit", "direct"])
def test_refine_degenerate_batch(scene, refined, call):
    """Bad problems in one batch with good ones: each is reported, the others are unaffected.
    Under a plain jit, and called directly (compiled with CPU_COMPILER_OPTIONS on CPU: NaN and
    infinity must be honoured there too)."""
    T_true, P, U, starts = scene
    T0, P, U, K_ = starts["easy"].copy(), P.copy(), U.copy(), KB.copy()
    mask = ALL.copy()
    S = pose.Status
    expected = {}
    P[0, 5, 1] = np.nan  # NaN in an unmasked point
    expected[0] = S.INVALID_INPUT
    U[1, 7, 0] = np.inf  # non-finite unmasked pixel
    expected[1] = S.INVALID_INPUT
    mask[2] = False  # everything masked out
    expected[2] = S.TOO_FEW_POINTS
    mask[3, 2:] = False  # two usable points
    expected[3] = S.TOO_FEW_POINTS
    P[4, 3:] = np.nan  # three finite points, the rest NaN and masked out ...
    mask[4, 3:] = False
    mask[5, 2:] = False  # ... two usable and one finite-but-masked
    expected[5] = S.TOO_FEW_POINTS
    T0[6, 0, 0] = np.nan  # a non-finite start
    expected[6] = S.INVALID_INPUT
    K_[7, 0, 0] = np.nan  # non-finite intrinsics
    expected[7] = S.INVALID_INPUT
    # Collinear world points (a segment 4 m long, 6 m in front): the rotation about the line
    # is not determined.
    R, t = T_true[8, :3, :3], T_true[8, :3, 3]
    line_cam = np.array([0.3, -0.2, 6.0]) + np.linspace(-2, 2, N)[:, None] * np.array(
        [0.8, 0.3, 0.2]
    )
    P[8] = (line_cam - t) @ R
    U[8] = (
        line_cam[:, :2] / line_cam[:, 2:] * np.diag(K)[:2]
        + K[:2, 2]
        + 0.5 * np.random.default_rng(1).normal(size=(N, 2))
    )
    expected[8] = S.DEGENERATE
    # Starts that put the points behind the camera: turned around (180 degrees about y), and
    # moved beyond the points.
    flip = np.diag([-1.0, 1.0, -1.0, 1.0])
    T0[9] = flip @ starts["easy"][9]
    T0[10] = T_true[10].copy()
    T0[10, 2, 3] -= 20.0
    behind = (9, 10)

    if call == "jit":
        result = _run(T0, P, U, mask=mask, K_=K_)
    else:
        result = _numpy(pose.refine(K_, T0, P, U, mask=mask))
    for b, status in expected.items():
        assert result.status[b] == status, (b, result.status[b], status)
        assert not result.ok[b], b
    for b in behind:
        # Never a converged wrong pose: either reported, or (if it escaped) the right optimum.
        if result.ok[b]:
            angle, centre = _pose_errors(result.T_cam_world[b], refined("easy").T_cam_world[b])
            assert angle <= 1e-7 and centre <= 1e-7, (b, angle, centre)
        else:
            assert result.status[b] in (S.POINTS_BEHIND, S.MAX_ITERATIONS), result.status[b]
    # Problem 4 (three usable points) is a valid, exactly solvable problem.
    assert result.ok[4] and result.rms[4] < 1e-6
    # The good problems are unaffected by their neighbours.
    good = np.arange(11, B)
    assert np.all(result.ok[good])
    # Bit for bit under the same compilation; the direct call's reassociated sums move the
    # stopping point within the step tolerance (~5e-8).
    atol = 1e-12 if call == "jit" else 1e-7
    assert_close(result.T_cam_world[good], refined("easy").T_cam_world[good], atol=atol)
    # Reported failures carry no NaN pose where the input was finite.
    assert_finite(result.T_cam_world[[2, 3, 5, 8, 9, 10]])


def test_refine_bad_input_raises(scene):
    _, P, U, starts = scene
    T0 = starts["easy"][0]
    p, u = P[0], U[0]
    with pytest.raises(ValueError, match=r"at least 3 points.*N = 2"):
        jax.jit(pose.refine).lower(K, T0, p[:2], u[:2])  # at trace time
    with pytest.raises(ValueError, match=r"same N.*\(120, 3\).*\(100, 2\)"):
        pose.refine(K, T0, p, u[:100])
    with pytest.raises(ValueError, match="loss"):
        pose.refine(K, T0, p, u, loss="hubber")
    with pytest.raises(ValueError, match="loss"):
        pose.refine(K, T0, p, u, loss="L2")
    with pytest.raises(ValueError, match=r"K.*\(3, 4\)"):
        pose.refine(np.ones((3, 4)), T0, p, u)
    with pytest.raises(ValueError, match="T_cam_world"):
        pose.refine(K, np.eye(3), p, u)
    with pytest.raises(ValueError, match="points_world"):
        pose.refine(K, T0, p[:, :2], u)
    with pytest.raises(ValueError, match="pixels"):
        pose.refine(K, T0, p, p)
    with pytest.raises(ValueError, match="mask"):
        pose.refine(K, T0, p, u, mask=np.ones(N - 1, bool))
    with pytest.raises(TypeError, match="mask"):
        pose.refine(K, T0, p, u, mask=np.ones(N))
    with pytest.raises(ValueError, match="distortion"):
        pose.refine(K, T0, p, u, distortion=np.zeros(6))
    with pytest.raises(ValueError, match="batch"):
        pose.refine(K, np.broadcast_to(T0, (3, 4, 4)), np.broadcast_to(p, (2, N, 3)), u)
    with pytest.raises(TypeError, match="points_world"):
        pose.refine(K, T0, p.astype(np.complex128), u)
    with pytest.raises(TypeError, match="pixels"):
        pose.refine(K, T0, p, u.astype(bool))
    with pytest.raises(ValueError, match="max_iterations"):
        pose.refine(K, T0, p, u, max_iterations=0)


# ----------------------------------------------------------------------------------------------
# refine: implicit gradients


def test_refine_implicit_gradients(scene):
    """jax.grad of a scalar of the refined pose, and of the final RMS, against central
    differences of refine."""
    _, P_all, U_all, starts = scene
    n_real = 30  # 30 of the 120 slots used: their gradients are checked, the others must be 0
    mask = np.zeros(N, bool)
    mask[:n_real] = True
    P, U, T0 = P_all[0], U_all[0], starts["easy"][0]
    W = np.random.default_rng(3).normal(size=(3, 4))

    def objective(T):
        return jnp.sum(W * T[..., :3, :])

    def f(K_, P_, U_, T0_):
        return objective(pose.refine(K_, T0_, P_, U_, mask=mask).T_cam_world)

    g_K, g_P, g_U, g_T0 = jax.jit(jax.grad(f, argnums=(0, 1, 2, 3)))(K, P, U, T0)

    def rms(K_, P_, U_):
        return pose.refine(K_, T0, P_, U_, mask=mask).rms

    rms_grads = jax.jit(jax.grad(rms, argnums=(0, 1, 2)))(K, P, U)
    assert_finite((g_K, g_P, g_U))
    np.testing.assert_array_equal(np.asarray(g_T0), 0.0)  # the start does not matter
    np.testing.assert_array_equal(np.asarray(g_P)[n_real:], 0.0)  # masked points do not
    np.testing.assert_array_equal(np.asarray(g_U)[n_real:], 0.0)

    # Central differences, every perturbed problem one entry of the shared (64, 120) batch.
    h = 1e-6
    entries = [("K", i) for i in range(9)]
    entries += [("P", i) for i in range(3 * n_real)] + [("U", i) for i in range(2 * n_real)]
    rows = []
    for sign in (1, -1):
        for name, i in entries:
            k, p, u = K.copy(), P.copy(), U.copy()
            {"K": k, "P": p, "U": u}[name].reshape(-1)[i] += sign * h
            rows.append((k, p, u))
    values, rms_values = [], []
    for start in range(0, len(rows), B):
        chunk = rows[start : start + B]
        chunk = chunk + [chunk[-1]] * (B - len(chunk))
        k, p, u = (np.stack(a) for a in zip(*chunk, strict=True))
        result = _run(
            np.broadcast_to(T0, (B, 4, 4)), p, u, mask=np.broadcast_to(mask, (B, N)), K_=k
        )
        assert np.all(result.ok)
        values.append(np.sum(W * result.T_cam_world[:, :3, :], axis=(-2, -1)))
        rms_values.append(result.rms)

    def differences(values):
        values = np.concatenate(values)[: len(rows)]
        fd = (values[: len(entries)] - values[len(entries) :]) / (2 * h)
        return fd[:9].reshape(3, 3), fd[9 : 9 + 3 * n_real], fd[9 + 3 * n_real :]

    fd_K, fd_P, fd_U = differences(values)
    rms_K, rms_P, rms_U = differences(rms_values)
    # refine's pose is converged to ~1e-12 (quadratic convergence below the step tolerance),
    # so the differences carry ~1e-12 / h = 1e-6 relative noise: 1e-5 relative to the largest
    # entry of each gradient.
    for name, grad, ref in [
        ("K", g_K, fd_K),
        ("points_world", np.asarray(g_P)[:n_real].reshape(-1), fd_P),
        ("pixels", np.asarray(g_U)[:n_real].reshape(-1), fd_U),
        ("rms by K", rms_grads[0], rms_K),
        ("rms by points_world", np.asarray(rms_grads[1])[:n_real].reshape(-1), rms_P),
        ("rms by pixels", np.asarray(rms_grads[2])[:n_real].reshape(-1), rms_U),
    ]:
        grad = np.asarray(grad)
        scale = np.abs(ref).max()
        assert scale > 0, name
        assert_close(grad, ref, atol=1e-5 * scale, err_msg=name)
    # K's third row and the (1, 0) entry are not used by the camera model.
    np.testing.assert_array_equal(np.asarray(g_K)[2], 0.0)


# ----------------------------------------------------------------------------------------------
# pnp


@pytest.fixture(scope="module")
def pnp_scenes():
    rng = np.random.default_rng(11)
    scenes = {}
    for planar in (False, True):
        T, P, U, clean = _scene(rng, planar=planar, noise=(1.0, 1.0))
        scenes[planar] = (T, P, U, clean)
    return scenes


@pytest.mark.parametrize("planar", [False, True])
def test_pnp_noise_free(pnp_scenes, planar):
    T, P, _, clean = pnp_scenes[planar]
    result = _numpy(_pnp(KB, P, clean, mask=ALL))
    np.testing.assert_array_equal(result.status, int(pose.Status.SUCCESS))
    assert np.all(result.ok)
    np.testing.assert_array_equal(result.planar, planar)
    angle, centre = _pose_errors(result.T_cam_world, T)
    assert angle.max() <= 1e-8 and centre.max() <= 1e-8, (angle.max(), centre.max())
    assert np.all(jf.is_rigid(result.T_cam_world, atol=1e-12))


@pytest.mark.parametrize("planar", [False, True])
def test_pnp_noisy_and_refine_pipeline(pnp_scenes, planar):
    cv2 = _cv2()
    T, P, U, _ = pnp_scenes[planar]
    initial = _numpy(_pnp(KB, P, U, mask=ALL))
    assert np.all(initial.ok)
    # 1 px noise on 120 points: a closed-form start within a few degrees (measured 0.13 deg,
    # 0.23 deg planar) and a few percent of the 4-8 m depth.
    angle, centre = _pose_errors(initial.T_cam_world, T)
    assert np.rad2deg(angle.max()) <= 3.0 and centre.max() <= 0.3, (angle.max(), centre.max())
    result = _run(initial.T_cam_world, P, U)
    assert np.all(result.ok)
    # OpenCV's complete pipeline, then its LM run to convergence from its own answer.
    T_cv = []
    for b in range(B):
        ok, rvec, tvec = cv2.solvePnP(P[b], U[b], K, None, flags=cv2.SOLVEPNP_ITERATIVE)
        assert ok
        T_cv.append(_frames(cv2.Rodrigues(rvec)[0], tvec[:, 0]))
    T_cv = np.stack(T_cv)
    rms_cv = _rms(T_cv, P, U)
    T_opt, rms_opt = _cv_refine(T_cv, P, U)
    assert np.all(result.rms <= rms_cv + 1e-9)  # never worse than OpenCV's solvePnP
    assert_close(result.rms, rms_opt, atol=1e-9)  # and the same optimum
    angle, centre = _pose_errors(result.T_cam_world, T_opt)
    assert angle.max() <= 1e-6 and centre.max() <= 1e-6, (angle.max(), centre.max())


def test_pnp_degenerate_batch(pnp_scenes):
    T, P, _, clean = (a.copy() for a in pnp_scenes[False])
    T_planar, P_planar, _, clean_planar = pnp_scenes[True]
    mask = ALL.copy()
    S = pose.Status
    expected = {}
    mask[0, 5:] = False  # five points in general position (the DLT needs six)
    expected[0] = S.TOO_FEW_POINTS
    mask[1, 3:] = False
    expected[1] = S.TOO_FEW_POINTS
    mask[2] = False
    expected[2] = S.TOO_FEW_POINTS
    R, t = T[3, :3, :3], T[3, :3, 3]
    line_cam = np.array([0.3, -0.2, 6.0]) + np.linspace(-2, 2, N)[:, None] * np.array(
        [0.8, 0.3, 0.2]
    )
    P[3] = (line_cam - t) @ R
    clean[3] = line_cam[:, :2] / line_cam[:, 2:] * np.diag(K)[:2] + K[:2, 2]
    expected[3] = S.DEGENERATE
    P[4, 10, 2] = np.nan
    expected[4] = S.INVALID_INPUT
    clean[5, 10, 0] = np.nan
    expected[5] = S.INVALID_INPUT
    P[6, 10] = np.nan  # NaN, but masked out: fine
    mask[6, 10] = False
    expected[6] = S.SUCCESS
    P[7], clean[7] = P_planar[7], clean_planar[7]  # planar with four usable points: fine
    mask[7, 4:] = False
    expected[7] = S.SUCCESS
    result = _numpy(_pnp(KB, P, clean, mask=mask))
    for b, status in expected.items():
        assert result.status[b] == status, (b, result.status[b], status)
        assert result.ok[b] == (status == S.SUCCESS)
    assert_finite(result.T_cam_world)
    failed = [b for b, s in expected.items() if s != S.SUCCESS]
    assert_close(result.T_cam_world[failed], np.broadcast_to(np.eye(4), (len(failed), 4, 4)), 0)
    angle, centre = _pose_errors(result.T_cam_world[[6, 7]], np.stack([T[6], T_planar[7]]))
    assert angle.max() <= 1e-8 and centre.max() <= 1e-8
    assert np.all(result.ok[8:])
    with pytest.raises(ValueError, match=r"at least 4 points.*N = 3"):
        pose.pnp(K, P[0, :3], clean[0, :3])
    with pytest.raises(ValueError, match="same N"):
        pose.pnp(K, P[0], clean[0, :10])
    with pytest.raises(ValueError, match="mask"):
        pose.pnp(K, P[0], clean[0], mask=np.ones(N - 1, bool))
    with pytest.raises(TypeError, match="mask must be boolean"):
        pose.pnp(K, P[0], clean[0], mask=np.ones(N))


def test_pnp_and_refine_share_one_status_vocabulary(pnp_scenes):
    """One `pose.Status` for both solvers: the same condition gets the same code from pnp and
    from refine, `ok` names a usable result in both, and a mask of the wrong dtype is the same
    TypeError in both."""
    codes = {s.name: int(s) for s in pose.Status}
    assert codes == {
        "SUCCESS": 0,
        "CONVERGED_STEP": 1,
        "CONVERGED_COST": 2,
        "CONVERGED_GRADIENT": 3,
        "MAX_ITERATIONS": 4,
        "TOO_FEW_POINTS": 5,
        "INVALID_INPUT": 6,
        "POINTS_BEHIND": 7,
        "DEGENERATE": 8,
        "TOO_FEW_INLIERS": 9,
    }
    assert not hasattr(pose, "PnPStatus")
    for result_type in (pose.RefineResult, pose.PnPResult):
        names = [f.name for f in dataclasses.fields(result_type)]
        assert "ok" in names and "converged" not in names, names
    T, P, U, clean = (a[:4].copy() for a in pnp_scenes[False])
    mask = np.ones((4, N), bool)
    mask[0, 2:] = False  # two usable points: too few for either solver
    P[1, 7, 0] = np.nan  # an unmasked NaN
    R, t = T[2, :3, :3], T[2, :3, 3]  # collinear world points
    line_cam = np.array([0.3, -0.2, 6.0]) + np.linspace(-2, 2, N)[:, None] * np.array(
        [0.8, 0.3, 0.2]
    )
    P[2] = (line_cam - t) @ R
    clean[2] = line_cam[:, :2] / line_cam[:, 2:] * np.diag(K)[:2] + K[:2, 2]
    initial = _numpy(pose.pnp(K, P, clean, mask=mask))
    refined = _numpy(pose.refine(K, T, P, clean, mask=mask))
    S = pose.Status
    expected = [S.TOO_FEW_POINTS, S.INVALID_INPUT, S.DEGENERATE]
    np.testing.assert_array_equal(initial.status, expected + [S.SUCCESS])
    np.testing.assert_array_equal(refined.status[:3], expected)
    assert refined.status[3] in CONVERGED
    np.testing.assert_array_equal(initial.ok, [False, False, False, True])
    np.testing.assert_array_equal(refined.ok, [False, False, False, True])
    for bad in (np.ones(N), np.ones(N, np.int32), np.ones(N, np.uint8)):
        message = f"mask must be boolean, got dtype {bad.dtype}"
        with pytest.raises(TypeError, match=message):
            pose.pnp(K, P[3], clean[3], mask=bad)
        with pytest.raises(TypeError, match=message):
            pose.refine(K, T[3], P[3], clean[3], mask=bad)
    for short in (np.ones(N - 1, bool), np.ones((), bool)):
        with pytest.raises(ValueError, match=rf"mask must have shape \(\.\.\., {N}\)"):
            pose.pnp(K, P[3], clean[3], mask=short)
        with pytest.raises(ValueError, match=rf"mask must have shape \(\.\.\., {N}\)"):
            pose.refine(K, T[3], P[3], clean[3], mask=short)


# ----------------------------------------------------------------------------------------------
# align


def _umeyama(src, dst, w, with_scale):
    """NumPy reference (Umeyama 1991, eqs 40-42), weighted, one problem."""
    w = w / w.sum()
    mu_s, mu_d = w @ src, w @ dst
    a, b = src - mu_s, dst - mu_d
    Sigma = (w[:, None] * b).T @ a
    U, D, Vt = np.linalg.svd(Sigma)
    S = np.diag([1.0, 1.0, np.sign(np.linalg.det(U) * np.linalg.det(Vt))])
    R = U @ S @ Vt
    s = np.trace(np.diag(D) @ S) / (w @ np.sum(a * a, -1)) if with_scale else 1.0
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = s * R, mu_d - s * R @ mu_s
    return T, s


@pytest.mark.parametrize("with_scale", [False, True])
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_align_matches_numpy_umeyama(with_scale, dtype):
    rng = np.random.default_rng(21)
    b, n = 32, 40
    src = rng.normal(scale=3, size=(b, n, 3))
    truth = rigid_frames(rng, b)
    s_true = rng.uniform(0.5, 2.0, b) if with_scale else np.ones(b)
    dst = s_true[:, None, None] * src @ np.swapaxes(truth[:, :3, :3], -1, -2)
    dst += truth[:, None, :3, 3] + 0.1 * rng.normal(size=dst.shape)
    w = rng.uniform(0.0, 2.0, (b, n))
    w[:, :5] = 0.0  # zero weights ignore a point
    src_c, dst_c, w_c = (a.astype(dtype) for a in (src, dst, w))
    T, scale = _align(src_c, dst_c, weights=w_c, with_scale=with_scale)
    assert T.dtype == dtype and scale.dtype == dtype and T.shape == (b, 4, 4)
    ref = [
        _umeyama(*(a[i].astype(np.float64) for a in (src_c, dst_c, w_c)), with_scale)
        for i in range(b)
    ]
    T_ref, s_ref = np.stack([r[0] for r in ref]), np.array([r[1] for r in ref])
    # Float32: the covariance sums 40 products of ~10-unit coordinates before the SVD.
    tolerance = 1e-12 if dtype == np.float64 else 2e-5
    assert_close(T, T_ref, atol=tolerance * 10)  # translations ~10
    assert_close(scale, s_ref, atol=tolerance)
    R = np.asarray(T, np.float64)[:, :3, :3] / np.asarray(scale, np.float64)[:, None, None]
    assert_close(np.linalg.det(R), np.ones(b), atol=tolerance)
    # Unweighted: the default weights are all ones.
    T1, s1 = _align(src_c, dst_c, weights=np.ones((b, n), dtype), with_scale=with_scale)
    T2, s2 = pose.align(src_c, dst_c, with_scale=with_scale)
    assert_close(T2, T1, atol=tolerance * 10)


def test_align_recovers_similarity_exactly():
    rng = np.random.default_rng(22)
    src = rng.normal(size=(16, 25, 3))
    truth = rigid_frames(rng, 16)
    s = rng.uniform(0.1, 10.0, 16)
    dst = s[:, None, None] * src @ np.swapaxes(truth[:, :3, :3], -1, -2) + truth[:, None, :3, 3]
    T, scale = _align(src, dst, with_scale=True)
    assert_close(scale, s, atol=0, rtol=1e-12)
    expected = truth.copy()
    expected[:, :3, :3] *= s[:, None, None]
    assert_close(T, expected, atol=1e-11)  # translations ~10
    assert_close(jf.apply(T[:, None], src), dst, atol=1e-10)
    T_rigid, one = _align(
        src, src @ np.swapaxes(truth[:, :3, :3], -1, -2) + truth[:, None, :3, 3], with_scale=False
    )
    np.testing.assert_array_equal(np.asarray(one), 1.0)
    assert_close(T_rigid, truth, atol=1e-11)


def test_align_reflection_gives_rotation():
    rng = np.random.default_rng(23)
    src = rng.normal(size=(8, 30, 3))
    mirror = np.diag([-1.0, 1.0, 1.0])
    dst = src @ mirror + 0.01 * rng.normal(size=src.shape)  # a reflection: no rotation fits
    for with_scale in (False, True):
        T, scale = _align(src, dst, with_scale=with_scale)
        R = np.asarray(T)[:, :3, :3] / np.asarray(scale)[:, None, None]
        assert_close(np.linalg.det(R), np.ones(8), atol=1e-12)
        assert_close(np.swapaxes(R, -1, -2) @ R, np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
        for i in range(8):
            T_ref, s_ref = _umeyama(src[i], dst[i], np.ones(30), with_scale)
            assert_close(T[i], T_ref, atol=1e-12)
            assert_close(scale[i], s_ref, atol=1e-12)


def test_align_broadcasting_and_bad_input():
    rng = np.random.default_rng(24)
    src = rng.normal(size=(3, 1, 10, 3))
    dst = rng.normal(size=(1, 5, 10, 3))
    T, scale = pose.align(src, dst, with_scale=True)
    assert T.shape == (3, 5, 4, 4) and scale.shape == (3, 5)
    T_ref, s_ref = _umeyama(src[2, 0], dst[0, 4], np.ones(10), True)
    assert_close(T[2, 4], T_ref, atol=1e-12)
    with pytest.raises(ValueError, match="same N"):
        pose.align(src, dst[..., :9, :])
    with pytest.raises(ValueError, match="src"):
        pose.align(src[..., :2], dst)
    with pytest.raises(ValueError, match="weights"):
        pose.align(src, dst, weights=np.ones(9))
    with pytest.raises(TypeError, match="dst"):
        pose.align(src, dst.astype(np.complex64))


def test_align_gradients():
    rng = np.random.default_rng(25)
    n = 10
    src = rng.normal(size=(n, 3))
    truth = rigid_frames(rng, 1)[0]
    dst = 1.5 * src @ truth[:3, :3].T + truth[:3, 3] + 0.05 * rng.normal(size=(n, 3))
    w = rng.uniform(0.5, 1.5, n)
    W = rng.normal(size=(3, 4))

    def f(src, dst, w):
        T, s = pose.align(src, dst, weights=w, with_scale=True)
        return jnp.einsum("ij,...ij->...", W, T[..., :3, :]) + s

    gradient = jax.jit(jax.grad(f, argnums=(0, 1, 2)))
    grads = gradient(src, dst, w)
    assert_finite(grads)
    # Central differences, all perturbed problems in one batched call.
    h = 1e-6
    sizes = (3 * n, 3 * n, n)
    rows = []
    for sign in (1, -1):
        for which, size in enumerate(sizes):
            for i in range(size):
                args = [src.copy(), dst.copy(), w.copy()]
                args[which].reshape(-1)[i] += sign * h
                rows.append(args)
    s_b, d_b, w_b = (np.stack(a) for a in zip(*rows, strict=True))
    values = np.asarray(jax.jit(f)(s_b, d_b, w_b))
    half = sum(sizes)
    fd = (values[:half] - values[half:]) / (2 * h)
    # Truncation ~h^2 and rounding ~eps/h = 2e-10 on O(1) values: 1e-7.
    assert_close(np.concatenate([np.asarray(g).reshape(-1) for g in grads]), fd, atol=1e-7)
    # Symmetric configurations (repeated singular values of the covariance, e.g. dst = src
    # with isotropic spread) still have finite gradients.
    cube = np.array([[1.0, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]])
    assert_finite(gradient(cube, cube, np.ones(6)), "symmetric")


# ----------------------------------------------------------------------------------------------
# optim


def _loss_entries(T):
    """A smooth nonlinear scalar of the entries of T (not only of its rotation/translation)."""
    A = jnp.asarray(np.random.default_rng(30).normal(size=(4, 4)), T.dtype)
    return jnp.sum(jnp.sin(T @ A)) + jnp.sum(T[..., :3, 3] ** 3)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_tangent_gradient_matches_retract_gradient(scene, dtype):
    T_true, P, U, _ = scene
    rng = np.random.default_rng(31)
    frames = np.concatenate([rigid_frames(rng, 6, scale=2.0), T_true[:2]]).astype(dtype)
    Pc, Uc = P[0].astype(dtype), U[0].astype(dtype)

    def reprojection(T):
        r, valid = camera.reprojection_residuals(K.astype(dtype), T, Pc, Uc)
        return jnp.sum(jnp.where(valid[..., None], r, 0.0) ** 2)

    for loss in (_loss_entries, reprojection):

        def loss_sum(T, loss=loss):
            return jnp.sum(jax.vmap(loss)(T))

        @jax.jit
        def both(T, loss=loss, loss_sum=loss_sum):
            g = optim.tangent_gradient(T, jax.grad(loss_sum)(T))
            zero = jnp.zeros(T.shape[:-2] + (6,), T.dtype)
            ref = jax.grad(lambda d: loss_sum(jf.se3.retract(T, d)))(zero)
            return g, ref

        g, ref = both(frames)
        assert g.dtype == dtype and g.shape == (8, 6)
        # The same derivative by two routes: rounding only, relative to the largest entry.
        scale = np.abs(np.asarray(ref, np.float64)).max(-1, keepdims=True)
        rtol = 1e-12 if dtype == np.float64 else 2e-5
        assert np.all(
            np.abs(np.asarray(g, np.float64) - np.asarray(ref, np.float64)) <= rtol * scale
        )


def test_se3_optimizer_adam_minimises_reprojection(scene, refined):
    _, P, U, starts = scene
    idx = np.arange(4)
    T0, Pb, Ub = starts["easy"][idx], P[idx], U[idx]
    optimum = refined("easy")

    def loss(T):
        r, _ = camera.reprojection_residuals(K, T, Pb, Ub)
        return jnp.sum(jnp.mean(jnp.sum(r * r, -1), -1))

    opt = optim.se3_optimizer(optax.adam(optax.exponential_decay(0.02, 2000, 0.01)))

    @jax.jit
    def run(T0):
        def step(carry, _):
            T, state = carry
            T, state = opt.update(jax.grad(loss)(T), state, T)
            return (T, state), None

        (T, _), _ = jax.lax.scan(step, (T0, opt.init(T0)), None, length=2000)
        return T

    # optax's bias correction mixes Python floats and int32 counts, which the suite's strict
    # promotion rejects; jaxframes' own code runs under strict promotion.
    with jax.numpy_dtype_promotion("standard"):
        T = np.asarray(run(T0))
    rms = _rms(T, Pb, Ub)
    rms0 = _rms(T0, Pb, Ub)
    assert np.all(rms0 > 10.0)  # the start is tens of pixels off
    # Adam with a decaying step gets within 1e-3 px RMS (measured 1e-5) of the LM optimum.
    assert np.all(rms <= optimum.rms[idx] + 1e-3), (rms, optimum.rms[idx])
    angle, centre = _pose_errors(T, optimum.T_cam_world[idx])
    assert np.rad2deg(angle.max()) <= 0.1 and centre.max() <= 0.05
    # 2000 retractions later the pose is still exactly rigid (measured |R^T R - I| 2e-14).
    assert np.all(jf.is_rigid(T, atol=1e-12))
    np.testing.assert_array_equal(T[:, 3], np.broadcast_to([0.0, 0.0, 0.0, 1.0], (4, 4)))


def test_se3_optimizer_state_shapes_and_bad_input():
    opt = optim.se3_optimizer(optax.sgd(0.1))
    T = jf.identity((2, 3))
    state = opt.init(T)
    T1, _ = opt.update(jnp.ones((2, 3, 4, 4)), state, T)
    assert T1.shape == (2, 3, 4, 4)
    assert np.all(jf.is_rigid(T1))
    with pytest.raises(ValueError, match="euclidean_gradient"):
        optim.tangent_gradient(np.eye(4), np.eye(3))
    with pytest.raises(ValueError, match="T"):
        optim.tangent_gradient(np.eye(3), np.eye(4))
