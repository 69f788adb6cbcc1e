"""Absolute pose from correspondences with outliers: LO-RANSAC over P3P hypotheses.

Each step draws batches of minimal samples (three distinct usable points) from a `jax.random`
key, solves each by `p3p` (up to four poses), previews every pose on a few random points
(its sample's own left out; the preview's cost with three times the threshold) and scores the
best previews on all points with the MSAC cost `sum_i min(e_i^2, threshold^2)` (Torr and
Zisserman 2000; a point behind the camera costs `threshold^2`). A problem's search stops once
its best pose's inlier ratio `w` makes a sample of three inliers likely enough: after
`log(1 - confidence) / log(1 - w^3)` samples (Fischler and Bolles 1981), or at `max_rounds`. A
step of B problems runs B lanes of samples; the lanes of problems that have stopped go to those
still searching. The best pose is then refined by `refine` on its inliers and its inliers
recomputed, `local_rounds` times (the local optimisation of Chum, Matas and Kittler 2003, run
once on the winner); with two rounds or more, the first takes its inliers within three
thresholds, as the preview does (the same paper's iterative scheme shrinks its threshold so).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import cast

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from ._camera import _normalized_from_pixels, _project, _undistort
from ._numerics import eps
from ._p3p import _p3p
from ._pnp import _correspondences, _flatten
from ._pose import Status, _collinear, _ok, _problem, refine
from ._xla_cpu import FastCompileJit, materialize

__all__ = ["RansacResult", "ransac"]


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class RansacResult:
    """The outcome of `ransac` (leading batch axes `...`).

    Attributes:
      T_cam_world: (..., 4, 4) world-to-camera poses (identity where no pose was found).
      inliers: (..., N) bool, the points within `threshold` pixels of the final pose's
        projections (masked-out points never).
      num_inliers: (...) int32 their number.
      rounds: (...) int32 minimal samples drawn.
      ok: (...) bool, true where the pose is usable: `status == Status.SUCCESS`.
      status: (...) int32 `pose.Status` codes: SUCCESS, TOO_FEW_POINTS, INVALID_INPUT,
        DEGENERATE, TOO_FEW_INLIERS, or the code of a failed final refinement.
    """

    T_cam_world: jax.Array
    inliers: jax.Array
    num_inliers: jax.Array
    rounds: jax.Array
    ok: jax.Array
    status: jax.Array


# Each step scores its poses on _PREVIEW random usable points first (drawn with replacement)
# and only the _FINALISTS best on all points: a pose from an all-inlier sample still wins its
# preview unless none of the drawn points (its own left out) is an inlier (at 10 % inliers,
# 0.9^32 = 3 %).
_PREVIEW = 32
_FINALISTS = 8
# The preview's MSAC threshold and the first local round's inlier window, in inlier
# thresholds. A pose from a noisy all-inlier sample is often off by more than the threshold
# away from its own three points; at 90 % outliers (1 px noise, 4 px threshold) about a quarter
# of such poses saw none of their preview's other inliers within 4 px, and so tied with the
# wrong poses, and a refinement on the few inliers within 4 px can stop short of the pose
# (benchmarks/NOTES.md, "Log").
_WIDE = 3.0


@dataclasses.dataclass(frozen=True)
class _Options:
    threshold: float
    confidence: float
    max_rounds: int
    samples_per_step: int
    min_inliers: int | None
    local_rounds: int
    distortion_model: str = "opencv"


def _bearings(K: jax.Array, uv: jax.Array, dist: jax.Array | None, model: str) -> jax.Array:
    """(N, 3) camera-frame rays `(x, y, 1)` of one problem's (N, 2) pixels."""
    xy = _normalized_from_pixels(K, uv)
    if dist is not None:
        xy = _undistort(xy, dist, 20, model)
    return jnp.concatenate([xy, jnp.ones_like(xy[..., :1])], axis=-1)


def _errors(K, T, P, uv, dist, model: str) -> jax.Array:
    """(H, N) squared reprojection errors of (H, 4, 4) poses on one problem's (N,) points,
    infinite behind the camera."""
    # The camera-frame points as element-wise sums, not a batched product.
    x, y, z = (
        sum(T[:, i, j, None] * P[None, :, j] for j in range(3)) + T[:, i, 3, None] for i in range(3)
    )
    if dist is not None:
        pixels = _project(K, jnp.stack([x, y, z], axis=-1), dist[None, None, :], model)
        e2 = jnp.sum((pixels - uv[None]) ** 2, axis=-1)
        return jnp.where(jnp.isnan(e2), jnp.inf, e2)
    # Without distortion, as one element-wise formula: `_project`'s pinhole and its test of
    # `z > sqrt(eps) |p|` squared (benchmarks/NOTES.md, "ransac").
    front = (z > 0) & (z * z > eps(P.dtype) * (x * x + y * y + z * z))
    inverse = 1 / cast(jax.Array, jnp.where(front, z, 1.0))
    xn, yn = x * inverse, y * inverse
    du = K[0, 0] * xn + K[0, 1] * yn + K[0, 2] - uv[None, :, 0]
    dv = K[1, 1] * yn + K[1, 2] - uv[None, :, 1]
    e2 = du * du + dv * dv
    return cast(jax.Array, jnp.where(front & ~jnp.isnan(e2), e2, jnp.inf))


def _msac(e2: jax.Array, usable: jax.Array, threshold: float) -> jax.Array:
    return jnp.sum(jnp.where(usable, jnp.minimum(e2, threshold * threshold), 0.0), axis=-1)


def _distinct_triples(u: jax.Array, n: jax.Array) -> jax.Array:
    """(count, 3) triples of distinct integers in [0, n), n >= 3, uniformly distributed for
    (count, 3) uniform `u` in [0, 1)."""
    nf = n.astype(u.dtype)
    i0 = jnp.minimum((u[:, 0] * nf).astype(jnp.int32), n - 1)
    i1 = jnp.minimum((u[:, 1] * (nf - 1)).astype(jnp.int32), n - 2)
    i1 = i1 + (i1 >= i0).astype(jnp.int32)
    i2 = jnp.minimum((u[:, 2] * (nf - 2)).astype(jnp.int32), n - 3)
    lo, hi = jnp.minimum(i0, i1), jnp.maximum(i0, i1)
    i2 = i2 + (i2 >= lo).astype(jnp.int32)
    i2 = i2 + (i2 >= hi).astype(jnp.int32)
    return jnp.stack([i0, i1, i2], axis=-1)


def _required_rounds(inliers: jax.Array, n: jax.Array, confidence: float) -> jax.Array:
    """Samples after which one all-inlier sample was drawn with `confidence`, given the
    inlier ratio `inliers / n` (float; inf where no inlier is known)."""
    w = inliers.astype(jnp.float32) / jnp.maximum(n, 1).astype(jnp.float32)
    miss = 1 - w * w * w
    rounds = math.log(1 - confidence) / jnp.log(jnp.where(miss > 0, miss, 0.5))
    return jnp.where(miss > 0, jnp.where(miss < 1, rounds, jnp.inf), 0.0)


def _sample(options: _Options, P, n, order, rays, key):
    """One lane's draws: (S, 3) triples of distinct usable points (`samples_per_step` of them),
    their (S, 3, 3) world points and bearings, and (_PREVIEW,) the preview's points."""
    # One draw of uniforms for the lane: its samples' points, then its preview's points.
    samples = options.samples_per_step
    u = jax.random.uniform(key, (3 * samples + _PREVIEW,))
    triples = order[_distinct_triples(u[: 3 * samples].reshape(samples, 3), n)]
    picks = (u[3 * samples :] * n.astype(u.dtype)).astype(jnp.int32)
    subset = order[jnp.clip(picks, 0, jnp.maximum(n - 1, 0))]
    return triples, P[triples], rays[triples], subset


def _score(options: _Options, K, P, uv, usable, dist, triples, subset, T, valid):
    """One lane's (4 S, 4, 4) poses of its (S, 3) `triples`, scored: the best pose by MSAC
    cost, its cost (inf if none is valid) and its inliers' number."""
    model = options.distortion_model
    # A preview on a random subset of the points, then the most promising poses on all.
    # A sample's own points fit its poses by construction: they do not count in its preview
    # (else most poses of wrong samples would tie with the right ones).
    own = jnp.any(subset[None, :, None] == triples[:, None, :], axis=-1)  # (S, _PREVIEW)
    own = jnp.repeat(own, 4, axis=0)  # the four poses of each sample
    preview = jnp.where(own, jnp.inf, _errors(K, T, P[subset], uv[subset], dist, model))
    preview = _msac(preview, jnp.ones(_PREVIEW, bool), _WIDE * options.threshold)
    _, top = jax.lax.top_k(-jnp.where(valid, preview, jnp.inf), _FINALISTS)
    T, valid = T[top], valid[top]
    e2 = _errors(K, T, P, uv, dist, model)
    cost = jnp.where(valid, _msac(e2, usable, options.threshold), jnp.inf)
    k = jnp.argmin(cost)
    count = jnp.sum(usable & (e2[k] < options.threshold**2), dtype=jnp.int32)
    return cost[k], T[k], count


def _lanes(searching: jax.Array, rounds: jax.Array, options: _Options):
    """`(problem, idle, count)`: (B,) the problem of each of the step's B lanes and whether it
    is idle, and (B,) each problem's number of lanes. The problems still searching share the
    lanes evenly (the first ones one more where B does not divide), each at most as many as
    its remaining `max_rounds` allow; lanes left over are idle."""
    B = searching.shape[0]
    active = jnp.maximum(jnp.sum(searching, dtype=jnp.int32), 1)
    rank = jnp.cumsum(searching, dtype=jnp.int32) - 1
    share = B // active + (rank < B % active).astype(jnp.int32)
    left = -(-(options.max_rounds - rounds) // options.samples_per_step)
    count = jnp.where(searching, jnp.minimum(share, left), 0)
    ends = jnp.cumsum(count)
    lane = jnp.arange(B, dtype=ends.dtype)
    problem = jnp.minimum(jnp.searchsorted(ends, lane, side="right"), B - 1)
    return problem, lane >= ends[-1], count


def _search(options: _Options, K, P, uv, usable, dist, key):
    """The sampling loop of B problems: per problem the best pose by MSAC cost, whether one
    was found, and the samples drawn.

    Each step runs B lanes of `samples_per_step` samples (drawn by `_sample`, solved by `p3p`,
    scored by `_score`). A problem searches until its samples reach `_required_rounds` of its
    best pose's inliers or `max_rounds`; the lanes of problems that have stopped go to those
    still searching (`_lanes`), so a batch takes about as many steps as its problems' samples
    need in all, not as many as its slowest problem needs alone."""
    B = P.shape[0]
    n = jnp.sum(usable, axis=-1, dtype=jnp.int32)
    order = jnp.argsort(~usable, axis=-1, stable=True)  # the usable points first
    rays = jax.vmap(functools.partial(_bearings, model=options.distortion_model))(K, uv, dist)

    def searching(state):
        _, rounds, _, _, required = state
        return (rounds < options.max_rounds) & (rounds.astype(jnp.float32) < required) & (n >= 4)

    def body(state):
        key, rounds, best_cost, best_T, required = state
        key, sub = jax.random.split(key)
        problem, idle, lanes = _lanes(searching(state), rounds, options)

        def sample(p, key):
            return _sample(options, P[p], n[p], order[p], rays[p], key)

        def score(p, *lane):
            d = None if dist is None else dist[p]
            return _score(options, K[p], P[p], uv[p], usable[p], d, *lane)

        triples, X, y, subset = jax.vmap(sample)(problem, jax.random.split(sub, B))
        # All lanes' samples in one call, outside the `vmap` (which would trace it again for
        # its batch), written out once: XLA would otherwise fuse the solver into each pose's
        # scoring and repeat it there.
        T, valid = materialize(_p3p(X, y, derivatives=False))
        T, valid = T.reshape(B, -1, 4, 4), valid.reshape(B, -1)
        cost, T, count = jax.vmap(score)(problem, triples, subset, T, valid)
        # Per problem, the best of its lanes (the first on ties).
        cost = jnp.where(idle, jnp.inf, cost)
        lowest = jnp.full(B, jnp.inf, cost.dtype).at[problem].min(cost)
        lane = jnp.arange(B)
        winner = (
            jnp.full(B, B, lane.dtype)
            .at[problem]
            .min(jnp.where(~idle & (cost == lowest[problem]), lane, B))
        )
        winner = jnp.minimum(winner, B - 1)
        better = lowest < best_cost
        best_cost = cast(jax.Array, jnp.where(better, lowest, best_cost))
        best_T = cast(jax.Array, jnp.where(better[:, None, None], T[winner], best_T))
        found = _required_rounds(count[winner], n, options.confidence)
        required = jnp.where(better, found, required)
        return key, rounds + options.samples_per_step * lanes, best_cost, best_T, required

    inf = jnp.full(B, jnp.inf, P.dtype)
    eye = jnp.broadcast_to(jnp.eye(4, dtype=P.dtype), (B, 4, 4))
    state = (key, jnp.zeros(B, jnp.int32), inf, eye, jnp.full(B, jnp.inf, jnp.float32))
    state = jax.lax.while_loop(lambda s: jnp.any(searching(s)), body, state)
    _, rounds, best_cost, best_T, _ = state
    return best_T, jnp.isfinite(best_cost), rounds


def _inliers(options: _Options, K, T, P, uv, usable, dist, scale: float = 1.0) -> jax.Array:
    """(B, N) the points within `scale` thresholds of (B, 4, 4) poses."""
    errors = functools.partial(_errors, model=options.distortion_model)
    e2 = jax.vmap(errors)(K, T[:, None], P, uv, dist)[:, 0]
    return usable & (e2 < (scale * options.threshold) ** 2)


# The chance-based least number of inliers (`_chance_inliers`): the probability allowed for a
# wrong pose to reach it, over all of a search's poses.
_CHANCE = 1e-3


def _chance_inliers(options: _Options, uv: jax.Array, usable: jax.Array) -> jax.Array:
    """(B,) int32 the fewest inliers of a usable pose where `min_inliers` is None: more than a
    wrong pose gathers by chance, except with probability `_CHANCE` over all `4 max_rounds`
    poses a search may score.

    A wrong pose fits its own sample's three points, and its refinement about one more; each
    other point falls within its threshold by chance with probability `beta = pi t^2 / A`, `A`
    the area of the usable pixels' bounding box (the outliers' extent, at most the image's;
    a smaller area only raises `beta`). Their number is about Poisson with mean
    `lambda = (n - 3) beta` (the non-randomness test of Chum and Matas, PROSAC, CVPR 2005, for
    the most inliers of many poses): the count needed is `4 + k`, `k` the least with
    `4 max_rounds P(Poisson(lambda) >= k) <= _CHANCE`."""
    N = uv.shape[-2]
    n = jnp.sum(usable, axis=-1)
    lo = jnp.min(jnp.where(usable[..., None], uv, jnp.inf), axis=-2)
    hi = jnp.max(jnp.where(usable[..., None], uv, -jnp.inf), axis=-2)
    area = jnp.prod(jnp.where(n[:, None] > 0, hi - lo, 0.0), axis=-1)
    disc = math.pi * options.threshold**2
    beta = jnp.where(area > disc, disc / jnp.where(area > disc, area, 1.0), 1.0)
    lam = jnp.maximum(n - 3, 0).astype(jnp.float32) * beta.astype(jnp.float32)
    k = jnp.arange(N + 1, dtype=jnp.float32)[None, :]
    log_pmf = k * jnp.log(jnp.maximum(lam, 1e-30))[:, None] - lam[:, None]
    log_pmf = log_pmf - jax.lax.lgamma(k + 1)
    tail = jnp.cumsum(jnp.exp(log_pmf)[:, ::-1], axis=-1)[:, ::-1]  # P(Poisson >= k)
    k_min = jnp.sum(4 * options.max_rounds * tail > _CHANCE, axis=-1, dtype=jnp.int32)
    return 4 + k_min


def _local_optimisation(options: _Options, K, T, P, uv, usable, dist):
    """`local_rounds` refinements of (B, 4, 4) poses on their inliers: `(T, inliers, ok,
    status)`, the final poses and their inliers, and the last refinement's `ok` and status
    (true and 0 without rounds). The first of two or more rounds takes the points within `_WIDE`
    thresholds, the others those within the threshold.

    Only the last round is differentiated: the rounds before choose its start and its inliers,
    on which its optimum does not depend (`refine`'s implicit derivative)."""
    held = jax.lax.stop_gradient((K, P, uv, dist))
    wide = _WIDE if options.local_rounds > 1 else 1.0
    inliers = _inliers(options, K, T, P, uv, usable, dist, wide)
    ok = jnp.ones(P.shape[0], bool)
    status = jnp.zeros(P.shape[0], jnp.int32)
    for i in range(options.local_rounds):
        K_i, P_i, uv_i, dist_i = held if i < options.local_rounds - 1 else (K, P, uv, dist)
        result = refine(
            K_i,
            T,
            P_i,
            uv_i,
            mask=inliers,
            distortion=dist_i,
            distortion_model=options.distortion_model,
        )
        T = cast(jax.Array, jnp.where(result.ok[:, None, None], result.T_cam_world, T))
        ok, status = result.ok, result.status
        inliers = _inliers(options, K, T, P, uv, usable, dist)
    return T, inliers, ok, status


@functools.partial(FastCompileJit, static_argnums=(0, 1, 2))
def _ransac(options: _Options, batch, dtype, K, P, uv, mask, dist, key) -> RansacResult:
    """`ransac` after its checks: the inputs flattened to (B, ...) (inside the jit, so that a
    call does no device work of its own), solved, and reshaped to `batch`."""
    result = _ransac_flat(options, *_flatten(batch, dtype, K, P, uv, mask, dist), key)
    return jax.tree_util.tree_map(lambda a: a.reshape(batch + a.shape[1:]), result)


def _ransac_flat(options: _Options, K, P, uv, mask, dist, key) -> RansacResult:
    """`ransac` on (B, ...) inputs."""
    finite = jnp.all(jnp.isfinite(P), axis=-1) & jnp.all(jnp.isfinite(uv), axis=-1)
    usable = mask & finite
    invalid = jnp.any(mask & ~finite, axis=-1) | ~jnp.all(jnp.isfinite(K), axis=(-2, -1))
    if dist is not None:
        invalid = invalid | ~jnp.all(jnp.isfinite(dist), axis=-1)
    ones = jnp.ones(P.shape[0], P.dtype)
    degenerate = _collinear(_problem(K, P, uv, usable, dist, ones))
    # The search selects a pose and its inliers; derivatives flow through the refinement that
    # follows, with that selection held (a while loop has no reverse-mode derivative).
    K_held, P_held, uv_held, dist_held = jax.lax.stop_gradient((K, P, uv, dist))
    T, found, rounds = _search(options, K_held, P_held, uv_held, usable, dist_held, key)
    T, inliers, refined_ok, refined_status = _local_optimisation(options, K, T, P, uv, usable, dist)
    count = jnp.sum(inliers, axis=-1, dtype=jnp.int32)
    n = jnp.sum(usable, axis=-1, dtype=jnp.int32)
    status = jnp.full(P.shape[0], Status.SUCCESS, jnp.int32)
    status = jnp.where(refined_ok, status, refined_status)
    if options.min_inliers is None:
        fewest = _chance_inliers(options, jax.lax.stop_gradient(uv), usable)
    else:
        fewest = jnp.full(P.shape[0], options.min_inliers, jnp.int32)
    status = jnp.where(~found | (count < fewest), Status.TOO_FEW_INLIERS, status)
    status = jnp.where(degenerate, Status.DEGENERATE, status)
    status = jnp.where(n < 4, Status.TOO_FEW_POINTS, status)
    status = jnp.where(invalid, Status.INVALID_INPUT, status)
    ok = _ok(status)
    T = cast(jax.Array, jnp.where(ok[:, None, None], T, jnp.eye(4, dtype=T.dtype)))
    return RansacResult(T, inliers & ok[:, None], jnp.where(ok, count, 0), rounds, ok, status)


def ransac(
    K: ArrayLike,
    points_world: ArrayLike,
    pixels: ArrayLike,
    *,
    key: jax.Array,
    mask: ArrayLike | None = None,
    distortion: ArrayLike | None = None,
    threshold: float = 4.0,
    confidence: float = 0.9999,
    max_rounds: int = 10000,
    samples_per_step: int = 64,
    min_inliers: int | None = None,
    local_rounds: int = 2,
    distortion_model: str = "opencv",
) -> RansacResult:
    """A camera pose from 3D-2D correspondences with outliers (LO-RANSAC over `p3p`).

    The counterpart of OpenCV's `solvePnPRansac` and COLMAP's `estimate_absolute_pose`,
    batched: every leading axis is a separate problem (the same key and batch give the same
    result). Each step runs one lane of `samples_per_step` samples per problem, their up to
    four poses each scored in one vectorised pass; once a problem's search has stopped, its
    lanes serve the problems still searching, so a batch takes about as many steps as its
    problems need samples in all, not as many as its slowest problem needs alone (which
    samples a problem draws thus depends on the rest of its batch). The best pose by the
    MSAC cost is refined by `refine` on its inliers (module docstring). Gradients flow
    through that final refinement with the inlier set held.

    Args:
      K: (..., 3, 3) intrinsics, pixels.
      points_world: (..., N, 3) world points, N >= 4.
      pixels: (..., N, 2) their observed pixels.
      key: a `jax.random` key.
      mask: optional (..., N) booleans; false entries (padding) are ignored.
      distortion: optional coefficients of `distortion_model` (OpenCV's (..., 4 | 5 | 8) by
        default).
      threshold: the inlier threshold on the reprojection error, pixels (the preview of
        each sample's poses uses three times this).
      confidence: the probability of having drawn one all-inlier sample when the search
        stops early.
      max_rounds: the most samples per problem (rounded up to whole lanes).
      samples_per_step: samples drawn and scored together in one lane.
      min_inliers: the fewest inliers of a usable pose (fewer: TOO_FEW_INLIERS). By default
        (None) more than a wrong pose reaches by chance: with the threshold's disc covering
        a fraction `beta` of the pixels' bounding box, 4 plus the least `k` with `4
        max_rounds P(Poisson((n - 3) beta) >= k) <= 1e-3`, `n` the usable points (9 for 200
        points over 640x480 pixels at 4 px, 10 for 1000).
      local_rounds: refinements on the inliers after the search.
      distortion_model: the lens model, a name in `camera.DISTORTION_MODELS`.

    Returns:
      A `RansacResult`. Fewer than 4 usable points (TOO_FEW_POINTS), non-finite unmasked
      input (INVALID_INPUT), collinear points (DEGENERATE), no pose that enough points agree
      with (TOO_FEW_INLIERS, for instance all outliers) and a failed refinement (its status)
      leave `ok` false and an identity pose.

    Raises:
      ValueError: bad shapes or options, N < 4, batch axes that do not broadcast.
      TypeError: a non-float array argument or a mask that is not boolean.
    """
    batch, dtype, arrays = _correspondences(
        "ransac", K, points_world, pixels, mask, distortion, distortion_model
    )
    if not threshold > 0 or not 0 < confidence < 1:
        raise ValueError(
            f"threshold must be > 0 and confidence in (0, 1), got {threshold}, {confidence}"
        )
    fewest = 1 if min_inliers is None else min_inliers
    if min(max_rounds, samples_per_step, fewest) < 1 or local_rounds < 0:
        raise ValueError(
            "max_rounds, samples_per_step and min_inliers must be >= 1 and local_rounds >= 0, "
            f"got {max_rounds}, {samples_per_step}, {min_inliers}, {local_rounds}"
        )
    options = _Options(
        float(threshold),
        float(confidence),
        int(max_rounds),
        int(samples_per_step),
        None if min_inliers is None else int(min_inliers),
        int(local_rounds),
        distortion_model,
    )
    return _ransac(options, batch, dtype, *arrays, key)
