"""Trajectory evaluation with the definitions of evo (Grupp 2017, github.com/MichaelGrupp/evo)
and of the KITTI odometry benchmark (Geiger et al. 2012, its devkit's evaluate_odometry.cpp).

Trajectories are (..., N, 4, 4) rigid frames `T_world_body` (pose `i` maps body coordinates
at time `i` to the world frame). Association and pair selection read timestamps and paths, so
they run on the host (NumPy) and return index arrays (`associate_interpolated` also returns
the interpolated poses, computed in JAX); alignment, the errors and the KITTI segments (a
search in the reference's path length, inside the computation) are pure JAX functions of the
poses: batched over leading axes, jit-able and differentiable, computed in the poses' dtype
(float32 under JAX's defaults, where float64 input becomes float32). The command line (`main`)
computes in float64 whatever `jax_enable_x64` says, as evo.

Definitions (evo's `metrics.APE` / `metrics.RPE`, in jaxframes' names):
- APE: `E_i = inv(P_i) @ Q_i` for estimate `P` and reference `Q`;
- RPE: `E_ij = inv(inv(Q_i) @ Q_j) @ (inv(P_i) @ P_j)` over pairs `(i, j)` chosen by `delta`;
- the error of `E` is given by `relation` (evo's `--pose_relation` names):
  `"trans_part"` `|t(E)|` (for APE `|p_est - p_ref|`), `"rot_part"` `|R(E) - I|_F`,
  `"full"` `|E - I|_F`, `"angle_rad"` / `"angle_deg"` the rotation angle of `E`, and
  `"point_distance"` `| |p_ref_j - p_ref_i| - |p_est_j - p_est_i| |` (for APE: `"trans_part"`);
- KITTI drift (`kitti_drift`): the RPE's `|t(E_ij)|` and angle of `E_ij` divided by the
  segment's length, over segments `(i, j)` of fixed path lengths of the reference.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from . import _host, _so3
from ._align import align as _align_points
from ._frames import _assemble, compose, invert_rigid
from ._matrix import eye_like, matmul, matvec, trace
from ._numerics import safe_norm
from ._se3 import interpolate as _interpolate
from ._validation import align_batch, as_float_arrays, check_trailing_shape

__all__ = [
    "KittiDrift",
    "absolute_pose_error",
    "align",
    "apply_alignment",
    "associate",
    "associate_interpolated",
    "delta_pairs",
    "kitti_drift",
    "relative_pose_error",
    "statistics",
]

RELATIONS = ("trans_part", "rot_part", "full", "angle_rad", "angle_deg", "point_distance")
DELTA_UNITS = ("f", "m", "d", "r")
# The segment lengths of the KITTI odometry benchmark (metres; `lengths` in evaluate_odometry.cpp).
KITTI_LENGTHS = (100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0)


def associate(
    timestamps_ref: ArrayLike,
    timestamps_est: ArrayLike,
    *,
    max_difference: float = 0.01,
    offset: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Matches poses of two trajectories by their timestamps, as evo does.

    Each timestamp of the shorter trajectory (the estimate when both are as long) is matched
    with the nearest timestamp of the other within `max_difference`; a tie goes to the earlier
    one (evo's `sync.associate_trajectories`). `offset` is added to the estimate's timestamps.

    Args:
      timestamps_ref: (N,) reference timestamps (seconds, or any unit shared with the rest).
      timestamps_est: (M,) estimate timestamps.
      max_difference: the largest accepted time difference.
      offset: added to `timestamps_est` before matching.

    Returns:
      `(i_ref, i_est)`: int64 index arrays of equal length, in the order of the shorter
      trajectory; `T_ref[i_ref]` and `T_est[i_est]` are the associated poses.

    Raises:
      ValueError: for timestamps that are not 1-D and finite, or when nothing matches.
    """
    t_ref = _timestamps_arg(timestamps_ref, "timestamps_ref")
    t_est = _timestamps_arg(timestamps_est, "timestamps_est") + offset
    est_is_short = len(t_est) <= len(t_ref)
    short, long = (t_est, t_ref) if est_is_short else (t_ref, t_est)
    order = np.argsort(long, kind="stable")
    ordered = long[order]
    upper = np.clip(np.searchsorted(ordered, short, side="right"), 0, len(long) - 1)
    lower = np.clip(upper - 1, 0, len(long) - 1)
    d_upper = np.abs(ordered[upper] - short)
    d_lower = np.where(upper > 0, np.abs(short - ordered[lower]), np.inf)
    take_upper = d_upper < d_lower
    best = np.where(take_upper, upper, lower)
    matched = np.minimum(d_upper, d_lower) <= max_difference
    i_short = np.flatnonzero(matched)
    i_long = order[best[matched]]
    if len(i_short) == 0:
        raise ValueError(
            f"no timestamps match within max_difference={max_difference} (offset {offset}): "
            f"reference spans [{t_ref.min()}, {t_ref.max()}], estimate "
            f"[{t_est.min()}, {t_est.max()}] after the offset"
        )
    if est_is_short:
        return i_long.astype(np.int64), i_short.astype(np.int64)
    return i_short.astype(np.int64), i_long.astype(np.int64)


def _timestamps_arg(t: ArrayLike, name: str) -> np.ndarray:
    t = np.asarray(t, dtype=np.float64)
    if t.ndim != 1 or len(t) == 0:
        raise ValueError(f"{name} must have shape (N,) with N >= 1, got {t.shape}")
    if not np.all(np.isfinite(t)):
        raise ValueError(f"{name} must be finite")
    return t


def associate_interpolated(
    timestamps_ref: ArrayLike,
    timestamps_est: ArrayLike,
    T_est: ArrayLike,
    *,
    max_gap: float = 0.5,
    offset: float = 0.0,
) -> tuple[np.ndarray, jax.Array]:
    """The estimate's poses at the reference's timestamps, by geodesic interpolation.

    For each reference timestamp `t`, the two estimate poses that bracket it (the latest at or
    before `t`, `T_0` at `t_0`, and the earliest at or after it, `T_1` at `t_1`) are
    interpolated along the SE(3) geodesic (a screw motion, `se3.interpolate`):
    `T_0 @ exp(s log(inv(T_0) T_1))`, `s = (t - t_0) / (t_1 - t_0)`; where `t` is an estimate
    timestamp, that pose itself. A reference timestamp outside the estimate's time span, or
    bracketed by two poses more than `max_gap` apart, is dropped. `offset` is added to the
    estimate's timestamps, as in `associate`. (evo's `PoseTrajectory3D.interpolate` moves the
    position linearly and the rotation by slerp instead: the same rotations, and the same
    positions where the motion between the two poses is a translation.)

    The timestamps are read on the host in float64; the poses are interpolated in JAX, in
    `T_est`'s dtype, batched over its leading axes and differentiable with respect to it
    (concrete timestamps, traced poses: it works under `jit`).

    Args:
      timestamps_ref: (N,) reference timestamps (seconds, or any unit shared with the rest).
      timestamps_est: (M,) strictly increasing estimate timestamps, M >= 2.
      T_est: (..., M, 4, 4) estimated poses at `timestamps_est`.
      max_gap: the largest time between the two bracketing estimate poses (seconds).
      offset: added to `timestamps_est` before interpolating.

    Returns:
      `(i_ref, T_est_at_ref)`: the int64 (K,) indices of the reference poses kept, in
      increasing order, and the (..., K, 4, 4) estimated poses at their timestamps;
      `T_ref[i_ref]` and `T_est_at_ref` are the associated poses.

    Raises:
      ValueError: for timestamps that are not 1-D and finite, estimate timestamps that do not
        increase strictly, `T_est` not of M poses, a negative `max_gap`, or when no
        reference timestamp is kept.
    """
    t_ref = _timestamps_arg(timestamps_ref, "timestamps_ref")
    t_est = _timestamps_arg(timestamps_est, "timestamps_est") + offset
    if len(t_est) < 2 or np.any(np.diff(t_est) <= 0):
        raise ValueError(
            "timestamps_est must increase strictly (at least 2 of them) to interpolate between "
            f"them, got {len(t_est)} timestamps"
        )
    if not max_gap >= 0:
        raise ValueError(f"max_gap must be >= 0, got {max_gap}")
    (T_est,) = as_float_arrays(T_est=T_est)
    check_trailing_shape(T_est, "T_est", (4, 4))
    if T_est.ndim < 3 or T_est.shape[-3] != len(t_est):
        raise ValueError(
            f"T_est must have shape (..., {len(t_est)}, 4, 4) (one pose per estimate "
            f"timestamp), got {tuple(T_est.shape)}"
        )
    before = np.searchsorted(t_est, t_ref, side="right") - 1  # the latest at or before t
    after = np.searchsorted(t_est, t_ref, side="left")  # the earliest at or after t
    inside = (before >= 0) & (after < len(t_est))
    before, after = before.clip(0, len(t_est) - 1), after.clip(0, len(t_est) - 1)
    gap = t_est[after] - t_est[before]  # 0 where t is an estimate timestamp
    i_ref = np.flatnonzero(inside & (gap <= max_gap))
    if len(i_ref) == 0:
        raise ValueError(
            f"no reference timestamp lies between estimate poses at most max_gap={max_gap} "
            f"apart (offset {offset}): reference spans [{t_ref.min()}, {t_ref.max()}], estimate "
            f"[{t_est.min()}, {t_est.max()}] after the offset"
        )
    before, after, gap = before[i_ref], after[i_ref], gap[i_ref]
    s = np.where(gap > 0, (t_ref[i_ref] - t_est[before]) / np.where(gap > 0, gap, 1.0), 0.0)
    return i_ref.astype(np.int64), _interpolated(T_est, before, after, s.astype(T_est.dtype))


@jax.jit
def _interpolated(T_est, before, after, s) -> jax.Array:
    """(..., K, 4, 4) geodesic interpolations between the poses `before` and `after`."""
    return _interpolate(T_est[..., before, :, :], T_est[..., after, :, :], s)


def _pair_args(T_ref: ArrayLike, T_est: ArrayLike) -> tuple[jax.Array, jax.Array]:
    """Trajectories of one dtype and batch rank with the same number of poses."""
    T_ref, T_est = as_float_arrays(T_ref=T_ref, T_est=T_est)
    check_trailing_shape(T_ref, "T_ref", (4, 4))
    check_trailing_shape(T_est, "T_est", (4, 4))
    if T_ref.ndim < 3 or T_est.ndim < 3 or T_ref.shape[-3] != T_est.shape[-3]:
        raise ValueError(
            "T_ref and T_est must be trajectories (..., N, 4, 4) of the same length N (use "
            f"associate first), got {tuple(T_ref.shape)} and {tuple(T_est.shape)}"
        )
    T_ref, T_est = align_batch((T_ref, 3, "T_ref"), (T_est, 3, "T_est"))
    return T_ref, T_est


def align(
    T_ref: ArrayLike,
    T_est: ArrayLike,
    *,
    with_scale: bool = False,
    only_scale: bool = False,
    n: int | None = None,
    yaw_only: bool = False,
    yaw_axis: tuple[float, float, float] | None = None,
) -> tuple[jax.Array, jax.Array]:
    """The alignment of an estimated trajectory to the reference: Umeyama's on the positions.

    As evo's `align`, and as `pose.align` of the estimated positions onto the reference ones:
    the similarity `(s, R, t)` minimising `sum_i |p_ref_i - (s R p_est_i + t)|^2`.
    `only_scale` estimates the same similarity and keeps only `s` (evo's `--correct_scale`
    without `--align`). `apply_alignment` moves the estimated poses with it.

    `yaw_only` restricts `R` to rotations about the vertical axis `yaw_axis` (gravity; `z` by
    default, the same direction in both world frames), the 4-DoF alignment of visual-inertial
    odometry, whose roll and pitch are observable (5-DoF with `with_scale`). The least squares
    solution is closed-form: with centred positions `a_i` (estimate) and `b_i` (reference) and
    `u = yaw_axis`, the angle is `atan2(sum b.(u x a), sum a.b - (u.a)(u.b))` (about `z`: the
    2D Umeyama of the horizontal components, Zhang and Scaramuzza 2018, eqs. 15-17, the
    formula of evo's pull request #746); then, as in Umeyama's eqs. 41-42 with that rotation,
    `s = tr(R^T C) / var(a)` (`C` the cross-covariance, the exact minimiser over `s`; the
    pull request keeps the unconstrained scale) and `t = mean(b) - s R mean(a)`, the vertical
    offset included. Roll and pitch are left as they are.

    Args:
      T_ref: (..., N, 4, 4) reference poses.
      T_est: (..., N, 4, 4) estimated poses at the same times (leading axes broadcast).
      with_scale: also estimate the scale (Sim(3)); otherwise SE(3) with `s = 1`.
      only_scale: estimate the scale and keep only it (`[[s I, 0], [0, 1]]`).
      n: align on the first `n` poses only (evo's `--n_to_align`); all by default.
      yaw_only: rotate about `yaw_axis` only (4-DoF; not with `only_scale`).
      yaw_axis: the vertical axis, three numbers (normalised here); `(0, 0, 1)` by default.
        KITTI's camera poses have `y` down: `(0, 1, 0)`.

    Returns:
      `(T_ref_est, scale)`, as `pose.align` returns them: the (..., 4, 4) similarity
      `[[s R, t], [0, 1]]` from estimate to reference coordinates and the (...) scale `s`
      (1 without `with_scale` or `only_scale`).

    Raises:
      ValueError: for `n` out of range, `yaw_only` with `only_scale`, or a `yaw_axis` that is
        given without `yaw_only` or is not three finite numbers, not all zero.
    """
    if yaw_axis is not None and not yaw_only:
        raise ValueError(f"yaw_axis={yaw_axis!r} is given without yaw_only=True")
    if yaw_only and only_scale:
        raise ValueError(
            "yaw_only aligns a rotation and a translation, only_scale neither: choose one"
        )
    axis = _yaw_axis_arg((0.0, 0.0, 1.0) if yaw_axis is None else yaw_axis) if yaw_only else None
    return _align(T_ref, T_est, with_scale, only_scale, n, axis)


def _yaw_axis_arg(yaw_axis) -> tuple[float, float, float]:
    """`yaw_axis` as a unit 3-tuple of floats (hashable: a static argument of `_align`)."""
    u = np.asarray(yaw_axis, dtype=np.float64)
    norm = float(np.linalg.norm(u)) if u.shape == (3,) else 0.0
    if not (np.isfinite(norm) and norm > 0):
        raise ValueError(f"yaw_axis must be three finite numbers, not all 0, got {yaw_axis!r}")
    x, y, z = (float(c) for c in u / norm)
    return x, y, z


# The errors and the alignment each run as one jitted computation: executed op by op, a first
# call on a new shape compiles every operation on its own (benchmarks/NOTES.md, "trajectory").
@functools.partial(jax.jit, static_argnums=(2, 3, 4, 5))
def _align(T_ref, T_est, with_scale: bool, only_scale: bool, n: int | None, yaw_axis):
    T_ref, T_est = _pair_args(T_ref, T_est)
    count = T_ref.shape[-3] if n is None else n
    if not 1 <= count <= T_ref.shape[-3]:
        raise ValueError(f"n must be in [1, {T_ref.shape[-3]}], got {n}")
    p_ref, p_est = T_ref[..., :count, :3, 3], T_est[..., :count, :3, 3]
    if yaw_axis is not None:
        return _align_about(p_est, p_ref, yaw_axis, with_scale)
    S, scale = _align_points(p_est, p_ref, with_scale=with_scale or only_scale)
    if only_scale:
        eye = eye_like(S[..., :3, :3])
        S = _assemble(scale[..., None, None] * eye, jnp.zeros_like(S[..., :3, 3]))
    return S, scale


def _align_about(p_est, p_ref, axis: tuple[float, float, float], with_scale: bool):
    """`align(..., yaw_only=True)` on (..., N, 3) positions: `R` a rotation about `axis`."""
    p_est, p_ref = align_batch((p_est, 2, "p_est"), (p_ref, 2, "p_ref"))
    mu_est, mu_ref = jnp.mean(p_est, axis=-2), jnp.mean(p_ref, axis=-2)
    a, b = p_est - mu_est[..., None, :], p_ref - mu_ref[..., None, :]
    C = jnp.einsum("...ni,...nj->...ij", b, a) / a.shape[-2]  # sum b a^T / N
    u = jnp.asarray(axis, dtype=C.dtype)
    unit = (1,) * (C.ndim - 2) + (3, 3)
    K, uu = _so3.hat(u).reshape(unit), jnp.outer(u, u).reshape(unit)  # K a = u x a
    # cos / sin of the best angle, up to a common positive factor: the components of
    # sum b . R(theta) a = cos sum (a.b - (u.a)(u.b)) + sin sum b.(u x a) + const.
    cos = trace(C) - jnp.sum(uu * C, axis=(-2, -1))
    sin = jnp.sum(K * C, axis=(-2, -1))
    r = safe_norm(jnp.stack([cos, sin], axis=-1))
    # No horizontal extent (all positions on one vertical line): every angle is optimal; 0.
    some = r > 0
    r = jnp.where(some, r, 1)
    cos, sin = (
        jnp.where(some, cos / r, 1)[..., None, None],
        jnp.where(some, sin / r, 0)[..., None, None],
    )
    R = cos * eye_like(C) + sin * K + (1 - cos) * uu  # Rodrigues' formula about u
    if with_scale:
        variance = jnp.sum(a * a, axis=(-2, -1)) / a.shape[-2]
        scale = jnp.sum(R * C, axis=(-2, -1)) / variance
    else:
        scale = jnp.ones_like(cos[..., 0, 0])
    sR = scale[..., None, None] * R
    return _assemble(sR, mu_ref - matvec(sR, mu_est)), scale


def apply_alignment(T_ref_est: ArrayLike, T_est: ArrayLike) -> jax.Array:
    """Moves estimated poses by an alignment `T_ref_est = [[s R, t], [0, 1]]` (from `align`).

    Pose `i` becomes the rigid pose with rotation `R R_est_i` and position `s R p_est_i + t`
    (evo's aligned trajectory): the scale moves the positions and leaves the rotations
    rigid. For a rigid `T_ref_est` (`s = 1`) this is `compose(T_ref_est, T_est)`.

    Args:
      T_ref_est: (..., 4, 4) similarities with `s > 0`.
      T_est: (..., N, 4, 4) rigid poses; leading axes broadcast against `T_ref_est`'s.

    Returns:
      (..., N, 4, 4) rigid poses in reference coordinates.
    """
    return _apply_alignment(T_ref_est, T_est)


@jax.jit
def _apply_alignment(T_ref_est, T_est) -> jax.Array:
    S, T_est = as_float_arrays(T_ref_est=T_ref_est, T_est=T_est)
    check_trailing_shape(S, "T_ref_est", (4, 4))
    check_trailing_shape(T_est, "T_est", (4, 4))
    if T_est.ndim < 3:
        raise ValueError(f"T_est must be (..., N, 4, 4) poses, got {tuple(T_est.shape)}")
    S, T_est = align_batch((S[..., None, :, :], 3, "T_ref_est"), (T_est, 3, "T_est"))
    sR, t = S[..., :3, :3], S[..., :3, 3]
    R = sR / safe_norm(sR[..., :, 0])[..., None, None]
    return _assemble(matmul(R, T_est[..., :3, :3]), matvec(sR, T_est[..., :3, 3]) + t)


def _error(E: jax.Array, relation: str) -> jax.Array:
    """The scalar error of (..., 4, 4) error poses `E` for an evo pose relation."""
    if relation == "trans_part":
        return safe_norm(E[..., :3, 3])
    if relation == "rot_part":
        return safe_norm((E[..., :3, :3] - eye_like(E[..., :3, :3])).reshape(E.shape[:-2] + (9,)))
    if relation == "full":
        return safe_norm((E - eye_like(E)).reshape(E.shape[:-2] + (16,)))
    angle = _so3.angle_between(eye_like(E[..., :3, :3]), E[..., :3, :3])
    return jnp.degrees(angle) if relation == "angle_deg" else angle


def _relation_arg(relation: str, allowed: tuple[str, ...]) -> None:
    if relation not in allowed:
        raise ValueError(f"relation must be one of {', '.join(allowed)}, got {relation!r}")


def absolute_pose_error(
    T_ref: ArrayLike, T_est: ArrayLike, *, relation: str = "trans_part"
) -> jax.Array:
    """evo's absolute pose error of each pose: the error of `E_i = inv(P_i) @ Q_i`.

    Align first (`align`, then `apply_alignment`) for evo's `--align` / `--correct_scale`.

    Args:
      T_ref: (..., N, 4, 4) reference poses `Q_i`.
      T_est: (..., N, 4, 4) estimated poses `P_i` at the same times (leading axes broadcast).
      relation: `"trans_part"` (metres; `|p_est_i - p_ref_i|`, `"point_distance"` is the
        same), `"rot_part"`, `"full"`, `"angle_rad"` or `"angle_deg"` (see the module).

    Returns:
      (..., N) errors; gradients are finite at zero error.
    """
    _relation_arg(relation, RELATIONS)
    return _absolute_pose_error(T_ref, T_est, relation)


@functools.partial(jax.jit, static_argnums=2)
def _absolute_pose_error(T_ref, T_est, relation: str) -> jax.Array:
    T_ref, T_est = _pair_args(T_ref, T_est)
    if relation in ("trans_part", "point_distance"):
        return safe_norm(T_est[..., :3, 3] - T_ref[..., :3, 3])
    return _error(compose(invert_rigid(T_est), T_ref), relation)


def delta_pairs(
    T: ArrayLike,
    delta: float = 1,
    delta_unit: str = "f",
    *,
    all_pairs: bool = False,
    rel_tol: float = 0.1,
) -> np.ndarray:
    """The pose pairs `(i, j)` that evo's RPE compares for a `delta` (evo's `filters`).

    `delta_unit`: `"f"` frames (`j = i + delta`), `"m"` metres of path length, `"d"` / `"r"`
    degrees / radians of rotation. Consecutive pairs (default) split the trajectory into
    segments: each ends at the first pose whose path length (or summed rotation angle) since
    the segment's start reaches `delta`. With `all_pairs`, every `i` is paired with each `j > i`
    (frames: `i + delta`; metres: the `j` whose path length from `i` is nearest to `delta`,
    kept if within `rel_tol * delta`; angles: every `j` whose direct angle to `i` is within
    `rel_tol * delta` of `delta`).

    Args:
      T: (N, 4, 4) poses (evo uses the estimate's; concrete, not traced).
      delta: the distance between the poses of a pair, in `delta_unit`.
      delta_unit: `"f"`, `"m"`, `"d"` or `"r"`.
      all_pairs: every start pose instead of consecutive segments.
      rel_tol: relative tolerance of the all-pairs search in metres and angles.

    Returns:
      (M, 2) int64 pairs.

    Raises:
      ValueError: for a bad unit, a negative delta, a non-integer frame delta, an angle
        outside [0, 180] degrees / [0, pi] radians, or when no pair is found.
    """
    if delta_unit not in DELTA_UNITS:
        raise ValueError(f"delta_unit must be one of {', '.join(DELTA_UNITS)}, got {delta_unit!r}")
    try:
        T = np.asarray(T, dtype=np.float64)
    except jax.errors.TracerArrayConversionError:
        raise ValueError(
            "delta_pairs needs concrete poses (it selects pairs on the host); call it outside "
            "jit and pass the pairs to relative_pose_error(..., pairs=...)"
        ) from None
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise ValueError(f"T must have shape (N, 4, 4), got {T.shape}")
    if delta < 0:
        raise ValueError(f"delta must be >= 0, got {delta}")
    if delta_unit == "f":
        return _frame_pairs(len(T), delta, all_pairs)
    if delta_unit == "m":
        steps = np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=-1)
        pairs = _pairs_by_accumulation(steps, delta, rel_tol, all_pairs, direct=None)
    else:
        bound = 180.0 if delta_unit == "d" else math.pi
        if delta > bound:
            raise ValueError(f"an angle delta must be within [0, {bound}], got {delta}")
        delta = math.radians(delta) if delta_unit == "d" else delta
        R = T[:, :3, :3]
        steps = _host.angle_between(R[:-1], R[1:])
        pairs = _pairs_by_accumulation(steps, delta, rel_tol, all_pairs, direct=R)
    return _some_pairs(pairs, delta, delta_unit, len(T))


def _frame_pairs(n: int, delta: float, all_pairs: bool) -> np.ndarray:
    """evo's pairs `(i, i + delta)` in frames: consecutive segments, or every start."""
    if delta != int(delta) or delta < 1:
        raise ValueError(f"a delta in frames must be a positive integer, got {delta}")
    step = int(delta)
    if all_pairs:
        i = np.arange(n - step)
        return _some_pairs(np.stack([i, i + step], axis=-1), delta, "f", n)
    ids = np.arange(0, n, step)
    return _some_pairs(np.stack([ids[:-1], ids[1:]], axis=-1), delta, "f", n)


def _some_pairs(pairs, delta: float, delta_unit: str, n: int) -> np.ndarray:
    """The pairs as (M, 2) int64, or a `ValueError` when there are none."""
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    if len(pairs) == 0:
        raise ValueError(
            f"delta = {delta} ({delta_unit}) gives no pose pairs among {n} poses; use a smaller "
            "delta or a larger rel_tol"
        )
    return pairs


def _pairs_by_accumulation(steps, delta, rel_tol, all_pairs, direct):
    """Pairs by accumulated path length (or rotation angle) `steps` between poses."""
    tol = delta * rel_tol
    if not all_pairs:
        # Segments: accumulate from the segment's start until `delta` is reached.
        ids, accumulated = [0], 0.0
        for j, step in enumerate(steps.tolist(), start=1):
            accumulated += step
            if accumulated >= delta:
                ids.append(j)
                accumulated = 0.0
        return [(i, j) for i, j in zip(ids, ids[1:])]
    pairs = []
    if direct is None:
        # Metres: the later pose whose path length from i is nearest to delta, within tol.
        distance = np.concatenate([[0.0], np.cumsum(steps)])
        for i in range(len(distance) - 1):
            ahead = distance[i + 1 :] - distance[i]
            k = int(np.argmin(np.abs(ahead - delta)))
            if abs(ahead[k] - delta) <= tol:
                pairs.append((i, i + 1 + k))
        return pairs
    # Angles: every later pose whose direct rotation angle from i is within tol of delta.
    for i in range(len(direct) - 1):
        angles = _host.angle_between(direct[i][None], direct[i + 1 :])
        pairs.extend((i, i + 1 + int(k)) for k in np.flatnonzero(np.abs(angles - delta) <= tol))
    return pairs


def relative_pose_error(
    T_ref: ArrayLike,
    T_est: ArrayLike,
    *,
    delta: float = 1,
    delta_unit: str = "f",
    all_pairs: bool = False,
    relation: str = "trans_part",
    pairs: ArrayLike | None = None,
    rel_tol: float = 0.1,
) -> jax.Array:
    """evo's relative pose error: the error of `E_ij = inv(inv(Q_i) Q_j) @ (inv(P_i) P_j)`.

    Args:
      T_ref: (..., N, 4, 4) reference poses `Q`.
      T_est: (..., N, 4, 4) estimated poses `P` at the same times (leading axes broadcast).
      delta, delta_unit, all_pairs, rel_tol: the pairs, chosen on the estimate's poses as evo
        does (`delta_pairs`); frames need only N, so they work under `jit`.
      relation: `"trans_part"` (metres), `"rot_part"`, `"full"`, `"angle_rad"`,
        `"angle_deg"` or `"point_distance"` (see the module).
      pairs: explicit (M, 2) index pairs, instead of `delta` (e.g. `delta_pairs` computed
        outside `jit` for metres or angles).

    Returns:
      (..., M) errors, one per pair.
    """
    _relation_arg(relation, RELATIONS)
    T_ref, T_est = _pair_args(T_ref, T_est)
    if pairs is None:
        if delta_unit == "f":
            pairs = _frame_pairs(T_est.shape[-3], delta, all_pairs)  # depend only on N
        elif T_est.ndim != 3:
            raise ValueError(
                f"pairs by {delta_unit!r} differ between trajectories; for a batch "
                f"{tuple(T_est.shape)} pass pairs= (from delta_pairs) instead"
            )
        else:
            pairs = delta_pairs(T_est, delta, delta_unit, all_pairs=all_pairs, rel_tol=rel_tol)
    pairs = jnp.asarray(pairs)
    if pairs.ndim != 2 or pairs.shape[1] != 2 or not jnp.issubdtype(pairs.dtype, jnp.integer):
        raise ValueError(f"pairs must be (M, 2) integers, got {tuple(pairs.shape)} {pairs.dtype}")
    return _relative_pose_error(T_ref, T_est, pairs[:, 0], pairs[:, 1], relation)


@functools.partial(jax.jit, static_argnums=4)
def _relative_pose_error(T_ref, T_est, i, j, relation: str) -> jax.Array:
    Q_i, Q_j = T_ref[..., i, :, :], T_ref[..., j, :, :]
    P_i, P_j = T_est[..., i, :, :], T_est[..., j, :, :]
    if relation == "point_distance":
        ref = safe_norm(Q_j[..., :3, 3] - Q_i[..., :3, 3])
        est = safe_norm(P_j[..., :3, 3] - P_i[..., :3, 3])
        return jnp.abs(ref - est)
    return _error(_relative_error_pose(Q_i, Q_j, P_i, P_j), relation)


def _relative_error_pose(Q_i, Q_j, P_i, P_j) -> jax.Array:
    """The RPE's error pose `E_ij = inv(inv(Q_i) Q_j) @ (inv(P_i) P_j)`, (..., 4, 4)."""
    Q_rel = compose(invert_rigid(Q_i), Q_j)
    P_rel = compose(invert_rigid(P_i), P_j)
    return compose(invert_rigid(Q_rel), P_rel)


@functools.partial(
    jax.tree_util.register_dataclass,
    data_fields=[
        "translation",
        "rotation",
        "translation_by_length",
        "rotation_by_length",
        "count_by_length",
        "segment_translation",
        "segment_rotation",
        "first",
        "last",
        "lengths",
    ],
    meta_fields=[],
)
@dataclasses.dataclass(frozen=True)
class KittiDrift:
    """The KITTI odometry benchmark's errors of an estimate (`kitti_drift`).

    Translational errors are in percent (`100 |t(E)| / length`), rotational errors in degrees
    per metre (`angle(E) / length`), the units of the benchmark's leaderboard and of the
    devkit's plots. `...` is the batch shape of the trajectories, `L` the number of lengths,
    `F = ceil(N / step)` the number of first frames.

    Attributes:
      translation: (...) mean translational error over all segments of all lengths (%): the
        leaderboard's "Translation" (the devkit's `stats.txt`, times 100).
      rotation: (...) mean rotational error over all segments (deg/m): its "Rotation".
      translation_by_length: (..., L) mean translational error of the segments of each length
        (%), NaN for a length without segments. The devkit plots a length only where it has
        at least 3 segments (`count_by_length >= 3`).
      rotation_by_length: (..., L) the same for the rotational error (deg/m).
      count_by_length: (..., L) int32 number of segments of each length.
      segment_translation: (..., F, L) translational error of the segment that starts at
        frame `first[f]` and has length `lengths[l]` (%), NaN where there is none.
      segment_rotation: (..., F, L) its rotational error (deg/m), NaN where there is none.
      first: (F,) int32 first frames `0, step, 2 step, ...`.
      last: (..., F, L) int32 last frames, -1 where the segment runs past the trajectory's end.
      lengths: (L,) the segment lengths (metres), in the poses' dtype.
    """

    translation: jax.Array
    rotation: jax.Array
    translation_by_length: jax.Array
    rotation_by_length: jax.Array
    count_by_length: jax.Array
    segment_translation: jax.Array
    segment_rotation: jax.Array
    first: jax.Array
    last: jax.Array
    lengths: jax.Array


def kitti_drift(
    T_ref: ArrayLike,
    T_est: ArrayLike,
    *,
    lengths: tuple[float, ...] = KITTI_LENGTHS,
    step: int = 10,
) -> KittiDrift:
    """The KITTI odometry benchmark's translational and rotational drift of an estimate.

    The definition of evaluate_odometry.cpp in the benchmark's development kit
    (devkit_odometry.zip, cvlibs.net/datasets/kitti/eval_odometry.php: `calcSequenceErrors`,
    `saveErrorPlots`, `saveStats`), with the reference as its ground truth:
      * `dist[i]`, the reference's path length from frame 0 to frame `i` (the sum of the
        distances between consecutive positions, `trajectoryDistances`);
      * for every first frame `i = 0, step, 2 step, ...` (every 10th frame, "every second" at
        KITTI's 10 Hz) and every length `L`, the last frame `j` is the first frame with
        `dist[j] > dist[i] + L` (`lastFrameFromSegmentLength`); a segment without one (running
        past the end) is dropped;
      * the segment's error pose is the RPE's `E = inv(inv(Q_i) Q_j) @ (inv(P_i) P_j)`
        (the devkit's `inv(inv(P_i) P_j) @ (inv(Q_i) Q_j)` is its inverse, which has the same
        translation norm and angle); its errors are `|t(E)| / L` and `angle(E) / L`;
      * per length, the mean over its segments; overall, the mean over all segments.
    The devkit accumulates the distances and the errors in single precision and computes the
    angle as `acos(max(min(0.5 (tr(R) - 1), 1), -1))`; here everything is in the poses' dtype
    and the angle is the same angle by `atan2` (`so3.angle_between`), which keeps its digits
    near 0, where `acos` of a float resolves no angle below about 3e-4 rad, and has a finite
    gradient there. The devkit's speed (`L / (0.1 (j - i + 1))` m/s at 10 Hz) is
    `lengths / (0.1 * (last - first[:, None] + 1))`.

    The segments are found by a binary search in the reference's path lengths inside the
    computation, so the function works under `jit` and `vmap` (a fixed number of lengths and
    first frames); it is differentiable with respect to both trajectories' poses (the choice
    of segments is piecewise constant).

    Args:
      T_ref: (..., N, 4, 4) reference (ground-truth) poses `Q`, N >= 2.
      T_est: (..., N, 4, 4) estimated poses `P` at the same frames (leading axes broadcast).
      lengths: the segment lengths in metres, positive (the benchmark's 100, 200, ..., 800
        by default).
      step: the number of frames between first frames (10, the benchmark's).

    Returns:
      A `KittiDrift` (translational errors in %, rotational errors in deg/m).

    Raises:
      ValueError: for trajectories of different lengths or fewer than 2 poses, lengths that
        are empty or not positive and finite, or a step that is not a positive integer.
    """
    lengths = _lengths_arg(lengths)
    if isinstance(step, bool) or not isinstance(step, (int, np.integer)) or step < 1:
        raise ValueError(f"step must be a positive integer number of frames, got {step!r}")
    return _kitti_drift(T_ref, T_est, lengths, int(step))


def _lengths_arg(lengths) -> tuple[float, ...]:
    """`lengths` as a tuple of floats (hashable: a static argument of `_kitti_drift`)."""
    try:
        values = np.asarray(lengths, dtype=np.float64)
    except (TypeError, ValueError, jax.errors.TracerArrayConversionError):
        raise ValueError(f"lengths must be numbers known before tracing, got {lengths!r}") from None
    values = values.reshape(-1) if values.ndim <= 1 else values
    if values.ndim != 1 or len(values) == 0 or not np.all(np.isfinite(values) & (values > 0)):
        raise ValueError(f"lengths must be positive finite numbers (metres), got {lengths!r}")
    return tuple(float(v) for v in values)


@functools.partial(jax.jit, static_argnums=(2, 3))
def _kitti_drift(T_ref, T_est, lengths: tuple[float, ...], step: int) -> KittiDrift:
    T_ref, T_est = _pair_args(T_ref, T_est)
    n = T_ref.shape[-3]
    if n < 2:
        raise ValueError(f"the trajectories must have at least 2 poses, got {n}")
    # trajectoryDistances; the segments are a discrete choice, without gradient.
    steps = safe_norm(jnp.diff(jax.lax.stop_gradient(T_ref[..., :3, 3]), axis=-2))
    dist = jnp.concatenate([jnp.zeros_like(steps[..., :1]), jnp.cumsum(steps, axis=-1)], -1)
    first = jnp.arange(0, n, step, dtype=jnp.int32)  # (F,)
    batch = (1,) * (dist.ndim - 1)
    length = jnp.asarray(lengths, dtype=dist.dtype)
    # lastFrameFromSegmentLength: the first j with dist[j] > dist[i] + L (j >= i as L > 0).
    target = dist[..., first, None] + length.reshape(batch + (1, -1))  # (..., F, L)
    last = _search_right(dist, target.reshape(target.shape[:-2] + (-1,))).reshape(target.shape)
    kept = last < n
    i = jnp.broadcast_to(first.reshape(batch + (-1, 1)), last.shape)
    j = jnp.where(kept, last, i)  # a dropped segment: E = I, a finite zero error

    def at(T, index):  # (..., N, 4, 4) poses at (..., F, L) indices: (..., F, L, 4, 4)
        flat = index.reshape(index.shape[:-2] + (-1, 1, 1))
        picked = jnp.take_along_axis(T, flat, axis=-3)
        return picked.reshape(picked.shape[:-3] + index.shape[-2:] + (4, 4))

    E = _relative_error_pose(at(T_ref, i), at(T_ref, j), at(T_est, i), at(T_est, j))
    per_metre = 1 / length.reshape(batch + (1, -1))
    translation = 100 * _error(E, "trans_part") * per_metre  # %
    rotation = _error(E, "angle_deg") * per_metre  # deg/m
    kept, last = (jnp.broadcast_to(x, translation.shape) for x in (kept, last))  # T_est's batch
    count = jnp.sum(kept, axis=-2, dtype=jnp.int32)
    return KittiDrift(
        translation=_kept_mean(translation, kept, (-2, -1)),
        rotation=_kept_mean(rotation, kept, (-2, -1)),
        translation_by_length=_kept_mean(translation, kept, -2),
        rotation_by_length=_kept_mean(rotation, kept, -2),
        count_by_length=count,
        segment_translation=jnp.where(kept, translation, jnp.nan),
        segment_rotation=jnp.where(kept, rotation, jnp.nan),
        first=first,
        last=jnp.where(kept, last, -1).astype(jnp.int32),
        lengths=length,
    )


# jnp.searchsorted is 1-D; this maps it over the leading axes of both arguments.
_search_right = jnp.vectorize(
    functools.partial(jnp.searchsorted, side="right"), signature="(n),(k)->(k)"
)


def _kept_mean(x: jax.Array, kept: jax.Array, axis) -> jax.Array:
    """The mean of `x` where `kept` over `axis`; NaN where nothing is kept."""
    count = jnp.sum(kept, axis=axis)
    total = jnp.sum(jnp.where(kept, x, 0), axis=axis)
    return jnp.where(count > 0, total / jnp.maximum(count, 1).astype(x.dtype), jnp.nan)


def statistics(errors: ArrayLike) -> dict[str, jax.Array]:
    """evo's statistics of errors over the last axis: rmse, mean, median, std (population),
    min, max and sse (sum of squares), each of shape (...)."""
    (errors,) = as_float_arrays(errors=errors)
    if errors.ndim < 1 or errors.shape[-1] == 0:
        raise ValueError(f"errors must have shape (..., M) with M >= 1, got {errors.shape}")
    squares = errors * errors
    return {
        "rmse": jnp.sqrt(jnp.mean(squares, axis=-1)),
        "mean": jnp.mean(errors, axis=-1),
        "median": jnp.median(errors, axis=-1),
        "std": jnp.std(errors, axis=-1),
        "min": jnp.min(errors, axis=-1),
        "max": jnp.max(errors, axis=-1),
        "sse": jnp.sum(squares, axis=-1),
    }
