"""Camera pose refinement: batched Levenberg-Marquardt on SE(3), with implicit gradients.

`refine` minimises the (robust) reprojection cost

    C(T) = 1/2 sum_i m_i rho(|project(K, T p_i) - u_i|^2)

over world-to-camera poses `T = T_cam_world`, with right perturbations `T <- T @ exp(delta)`,
`delta = (v, omega)`. The Jacobian is analytic and the Gauss-Newton normal equations are
accumulated entry by entry from coordinate arrays of shape (batch, N), which XLA fuses into a
single pass over the points; the 6x6 damped system is solved by LAPACK's Cholesky
factorisation. Robust losses are handled by iteratively reweighted least squares: the weights
`rho'(s_i)` make `g = sum_i m_i rho'(s_i) J_i^T r_i` the exact gradient of `C`.

One iteration of the solver (`_iterate`) is a sequence of named steps: linearise at the
candidate (`_linearise`), accept or reject it (`_accept`), solve the damped system for the next
step (`_damped_step`), form the next candidate (`_xla_cpu.retract_rows`), apply the stopping
tests (`_stopping_tests`) and record the cost (`_record_cost`). The loop state is `_State`.

Gradients of the refined pose with respect to the points, pixels, intrinsics and distortion are
obtained by implicit differentiation of the optimality condition `grad C(T*) = 0`
(`custom_vjp`, exact Hessian of `C` in the tangent space), not by unrolling the iterations.

Formulations that exist for XLA CPU's speed are `_xla_cpu`'s, called by name.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
from typing import cast

import jax
import jax.numpy as jnp
import numpy as np
from jax.core import Tracer
from jax.typing import ArrayLike

from . import _se3, _xla_cpu
from ._camera import _distort_with_jacobian, _distortion_arg, _model_arg
from ._frames import _assemble
from ._matrix import matmul, matvec, transpose
from ._numerics import eps
from ._validation import check_mask, check_trailing_shape, common_float_dtype
from ._xla_cpu import CPU_COMPILER_OPTIONS

__all__ = ["Status", "RefineResult", "refine", "LOSSES", "CPU_COMPILER_OPTIONS"]

LOSSES = ("l2", "huber", "cauchy")


class Status(enum.IntEnum):
    """Why `pnp`, `ransac` or `refine` stopped, per problem (their results' `status`).

    One vocabulary for the solvers: a code means the same condition in each. A result is
    usable (its `ok` is true) for `SUCCESS` (pnp, ransac) and the `CONVERGED_*` codes
    (refine).
    """

    #: pnp: a pose was found with every usable point in front of the camera.
    SUCCESS = 0
    #: refine: the step became negligible: `|delta| <= step_tolerance * (1 + |t|)` (a proposed
    #: step that small is taken without evaluating it; a rejected one that small ends the
    #: search).
    CONVERGED_STEP = 1
    #: refine: the relative decrease of the cost fell below `cost_tolerance`, or (least
    #: squares) the decrease the Gauss-Newton model predicts for the next step did; that step
    #: is taken without evaluating it.
    CONVERGED_COST = 2
    #: refine: the gradient vanished: `max |g| <= gradient_tolerance * (1 + cost)`.
    CONVERGED_GRADIENT = 3
    #: refine: `max_iterations` were used without meeting a convergence criterion.
    MAX_ITERATIONS = 4
    #: Fewer usable points (masked in and finite; for refine also in front of the camera) than
    #: the solver needs: refine 3, pnp 6 in general position and 4 if planar.
    TOO_FEW_POINTS = 5
    #: Non-finite input: intrinsics, an unmasked point or pixel, or (refine) the start pose.
    INVALID_INPUT = 6
    #: Points behind the camera: refine: at the end some unmasked point lies behind the
    #: camera, so the pose cannot be right; pnp: no pose puts the points in front of the
    #: camera (the data are inconsistent).
    POINTS_BEHIND = 7
    #: The usable world points are (nearly) collinear: the rotation about their line is not
    #: determined by the data (refine: the second principal spread is below 1/1000 of the
    #: first; pnp: the second principal variance is below `sqrt(eps)` of the first).
    DEGENERATE = 8
    #: ransac: no pose agrees with `min_inliers` points (for instance all are outliers).
    TOO_FEW_INLIERS = 9


# The codes of a usable result (`ok`), in pnp and refine.
_OK = (Status.SUCCESS, Status.CONVERGED_STEP, Status.CONVERGED_COST, Status.CONVERGED_GRADIENT)
# The status of a problem that refine's loop is still iterating on (never returned).
_RUNNING = -1


def _ok(status: jax.Array) -> jax.Array:
    """Whether `Status` codes mark a usable result."""
    return functools.reduce(jnp.logical_or, [status == s for s in _OK])


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class RefineResult:
    """The outcome of `refine`, one entry per problem (leading batch axes `...`).

    Attributes:
      T_cam_world: (..., 4, 4) refined world-to-camera poses. Differentiable (implicitly).
      cost: (...) final cost `1/2 sum_i m_i rho(|r_i|^2)`, pixels squared.
      rms: (...) root-mean-square reprojection error over the unmasked points, pixels.
      iterations: (...) int32 iterations used (accepted and rejected steps).
      cost_history: (..., max_iterations) the best cost after each iteration, NaN after the
        problem stopped (for convergence plots).
      ok: (...) bool, true where the result is usable: the `CONVERGED_*` statuses.
      status: (...) int32 `Status` codes.
    """

    T_cam_world: jax.Array
    cost: jax.Array
    rms: jax.Array
    iterations: jax.Array
    cost_history: jax.Array
    ok: jax.Array
    status: jax.Array


@dataclasses.dataclass(frozen=True)
class _Options:
    """`refine`'s static options (hashable: a static argument of its jit)."""

    loss: str
    max_iterations: int
    step_tolerance: float
    cost_tolerance: float
    gradient_tolerance: float
    initial_damping: float
    distortion_model: str = "opencv"


@dataclasses.dataclass(frozen=True)
class _Problem:
    """The data of a batch of B problems of N points.

    Attributes:
      K: (B, 3, 3) intrinsics.
      data: (6, B, N) the points' world X, Y, Z, observed u, v, and their weight (1 for a
        usable point: masked in and finite; else 0, with zero coordinates). One array, written
        by one kernel: six would be six kernels ready at once (benchmarks/NOTES.md, "refine").
      distortion: (B, k) OpenCV distortion coefficients, or None.
      loss_scale: (B,) the robust loss's scale.
    """

    K: jax.Array
    data: jax.Array
    distortion: jax.Array | None
    loss_scale: jax.Array

    @property
    def X(self) -> jax.Array:
        """(B, N) world x."""
        return self.data[0]

    @property
    def Y(self) -> jax.Array:
        """(B, N) world y."""
        return self.data[1]

    @property
    def Z(self) -> jax.Array:
        """(B, N) world z."""
        return self.data[2]

    @property
    def u(self) -> jax.Array:
        """(B, N) observed pixel column."""
        return self.data[3]

    @property
    def v(self) -> jax.Array:
        """(B, N) observed pixel row."""
        return self.data[4]

    @property
    def weight(self) -> jax.Array:
        """(B, N) 1 for a usable point, else 0."""
        return self.data[5]


def _problem(K, P, uv, mask, dist, loss_scale) -> _Problem:
    """The `_Problem` of flattened (B, ...) inputs; unusable points get zero data."""
    coordinates = [P[..., 0], P[..., 1], P[..., 2], uv[..., 0], uv[..., 1]]
    use = _xla_cpu.all_of([mask] + [jnp.isfinite(c) for c in coordinates])
    data = jnp.stack(
        [cast(jax.Array, jnp.where(use, c, 0.0)) for c in coordinates] + [use.astype(P.dtype)]
    )
    # Materialised as one array and read as such: XLA would otherwise split it into its rows
    # in the loop, or recompute it from the interleaved inputs in each later pass.
    return _Problem(K=K, data=_xla_cpu.materialize(data), distortion=dist, loss_scale=loss_scale)


def _robust(s: jax.Array, loss: str, c: jax.Array) -> tuple[jax.Array, jax.Array]:
    """`rho(s)` and `rho'(s)` of a squared residual norm `s` (Triggs et al. 2000, sec. 3.3).

    l2: s. huber: s below c^2, else 2 c sqrt(s) - c^2. cauchy: c^2 log(1 + s / c^2).
    """
    if loss == "l2":
        return s, jnp.ones_like(s)
    c2 = c * c
    if loss == "huber":
        inlier = s <= c2
        root = jnp.sqrt(jnp.where(inlier, c2, s))  # double where: sqrt only of s > c^2 > 0
        return jnp.where(inlier, s, 2 * c * root - c2), jnp.where(inlier, 1.0, c / root)
    if loss == "cauchy":
        return c2 * jnp.log1p(s / c2), 1 / (1 + s / c2)
    raise ValueError(f"loss must be one of {LOSSES}, got {loss!r}")


@dataclasses.dataclass(frozen=True)
class _Residuals:
    """The reprojection residuals of a batch of poses, and what their Jacobian is built from.

    Every field is (B, N) unless noted.

    Attributes:
      q: (B, 3, N) the rotated world points `R p_i`.
      in_front: whether the point lies in front of the camera.
      inv_z: `1 / z` of the point in camera coordinates (1 behind the camera).
      x, y: the normalised image coordinates.
      distortion_jacobian: `(d x_d / d x, d x_d / d y, d y_d / d x, d y_d / d y)` of the
        distortion, or None without distortion.
      ru, rv: the residual `project(K, T p_i) - u_i`, pixels (0 behind the camera).
      squared: `|r_i|^2`.
      rho, rho_prime: the robust loss `rho(|r_i|^2)` and its derivative (the IRLS weight).
      usable: the point's weight `m_i`, 0 behind the camera.
    """

    q: jax.Array
    in_front: jax.Array
    inv_z: jax.Array
    x: jax.Array
    y: jax.Array
    distortion_jacobian: tuple[jax.Array, jax.Array, jax.Array, jax.Array] | None
    ru: jax.Array
    rv: jax.Array
    squared: jax.Array
    rho: jax.Array
    rho_prime: jax.Array
    usable: jax.Array


def _residuals(problem: _Problem, R: jax.Array, t: jax.Array, options: _Options) -> _Residuals:
    """The residuals of the poses `[R, t]` ((B, 3, 3), (B, 3)) on `problem`."""
    X, Y, Z = problem.X, problem.Y, problem.Z
    q = R[:, :, 0:1] * X[:, None] + R[:, :, 1:2] * Y[:, None] + R[:, :, 2:3] * Z[:, None]
    px, py, pz = q[:, 0] + t[:, 0:1], q[:, 1] + t[:, 1:2], q[:, 2] + t[:, 2:3]
    in_front = pz > eps(X.dtype) ** 0.5 * jnp.sqrt(px * px + py * py + pz * pz)
    inv_z = 1 / jnp.where(in_front, pz, 1.0)
    x, y = px * inv_z, py * inv_z
    K = problem.K
    fx, s, cx = K[:, 0, 0][:, None], K[:, 0, 1][:, None], K[:, 0, 2][:, None]
    fy, cy = K[:, 1, 1][:, None], K[:, 1, 2][:, None]
    jacobian = None
    if problem.distortion is not None:
        xy = jnp.stack([x, y], axis=-1)
        xy_d, entries = _distort_with_jacobian(
            xy, problem.distortion[:, None, :], options.distortion_model
        )
        xd, yd = xy_d[..., 0], xy_d[..., 1]
        j_xx, j_xy, j_yx, j_yy = (j[..., 0] for j in entries)
        jacobian = (j_xx, j_xy, j_yx, j_yy)
    else:
        xd, yd = x, y
    ru = jnp.where(in_front, fx * xd + s * yd + cx - problem.u, 0.0)
    rv = jnp.where(in_front, fy * yd + cy - problem.v, 0.0)
    squared = ru * ru + rv * rv
    rho, rho_prime = _robust(squared, options.loss, problem.loss_scale[:, None])
    return _Residuals(
        q=q,
        in_front=in_front,
        inv_z=inv_z,
        x=x,
        y=y,
        distortion_jacobian=jacobian,
        ru=ru,
        rv=rv,
        squared=squared,
        rho=rho,
        rho_prime=rho_prime,
        usable=jnp.where(in_front, problem.weight, 0.0),
    )


@dataclasses.dataclass(frozen=True)
class _CostTerms:
    """Per point (B, N): `rho` the terms `m_i rho_i` of twice the cost, `in_front`, and
    `squared` the terms `m_i |r_i|^2`, for the caller to sum with its other sums."""

    rho: jax.Array
    in_front: jax.Array
    squared: jax.Array


def _cost_terms(problem: _Problem, R: jax.Array, t: jax.Array, options: _Options) -> _CostTerms:
    """The per-point terms of the cost of the poses `[R, t]` on `problem`."""
    r = _residuals(problem, R, t, options)
    return _CostTerms(rho=r.usable * r.rho, in_front=r.in_front, squared=r.usable * r.squared)


@dataclasses.dataclass(frozen=True)
class _Linearisation:
    """The cost (B,) of a batch of poses and its rotated normal equations, H' (B, 6, 6) and
    g' (B, 6) (see `_linearise`)."""

    cost: jax.Array
    H: jax.Array
    g: jax.Array


def _linearise(problem: _Problem, R: jax.Array, t: jax.Array, options: _Options) -> _Linearisation:
    """The cost and Gauss-Newton normal equations of the poses `[R, t]`, in one pass over the
    points.

    The Jacobian of the residual of point i with respect to the right perturbation
    `delta = (v, omega)` of `T = [R, t]` is `[b^T R, (q x b)^T R]` per residual row, with
    `q = R p_i` and `b` the row of the projection Jacobian in camera coordinates
    (d r / d p_cam). The normal equations are accumulated in the rotated coordinates
    `[b, q x b]`, that is for `delta' = D delta` with `D = diag(R, R)`: `H' = D H D^T`,
    `g' = D g`; the solver works in them (`_damped_step`).
    """
    r = _residuals(problem, R, t, options)
    q, inv_z, x, y = r.q, r.inv_z, r.x, r.y
    qx, qy, qz = q[:, 0], q[:, 1], q[:, 2]
    K = problem.K
    fx, s, fy = K[:, 0, 0][:, None], K[:, 0, 1][:, None], K[:, 1, 1][:, None]
    # d (u, v) / d (x_d, y_d) = [[fx, s], [0, fy]]; d (x_d, y_d) / d (x, y) = J_dist;
    # d (x, y) / d p_cam = [[1/z, 0, -x/z], [0, 1/z, -y/z]].
    if r.distortion_jacobian is not None:
        j_xx, j_xy, j_yx, j_yy = r.distortion_jacobian
        a_xx, a_xy = fx * j_xx + s * j_yx, fx * j_xy + s * j_yy
        a_yx, a_yy = fy * j_yx, fy * j_yy
    else:
        a_xx, a_xy, a_yx, a_yy = fx, s, jnp.zeros_like(fy), fy
    rows = []
    for c0, c1 in ((a_xx, a_xy), (a_yx, a_yy)):
        bx, by = c0 * inv_z, c1 * inv_z
        bz = -(c0 * x + c1 * y) * inv_z
        rows.append((bx, by, bz, qy * bz - qz * by, qz * bx - qx * bz, qx * by - qy * bx))
    w = r.usable * r.rho_prime
    # The cost and the 27 distinct entries of H' and g' in one variadic reduction over the
    # points, into which XLA fuses the row computation: one pass, one kernel
    # (`_xla_cpu.sum_last_axis`).
    pairs = [(i, j) for i in range(6) for j in range(i, 6)]
    sums = _xla_cpu.sum_last_axis(
        [r.usable * r.rho]
        + [w * (rows[0][i] * rows[0][j] + rows[1][i] * rows[1][j]) for i, j in pairs]
        + [w * (rows[0][i] * r.ru + rows[1][i] * r.rv) for i in range(6)]
    )
    entries: list[list[jax.Array]] = [[sums[0]] * 6 for _ in range(6)]
    for (i, j), h in zip(pairs, sums[1 : 1 + len(pairs)], strict=True):
        entries[i][j] = entries[j][i] = h
    H = jnp.stack([jnp.stack(row, axis=-1) for row in entries], axis=-2)
    g = jnp.stack(sums[1 + len(pairs) :], axis=-1)
    return _Linearisation(cost=0.5 * sums[0], H=H, g=g)


def _rotate_back(R: jax.Array, x: jax.Array) -> jax.Array:
    """`D^T x` for (B, 6) tangent vectors `x = D y` with `D = diag(R, R)`."""
    R_t = transpose(R)
    return jnp.concatenate([matvec(R_t, x[:, :3]), matvec(R_t, x[:, 3:])], axis=-1)


def _collinear(problem: _Problem) -> jax.Array:
    """Whether the usable world points of each problem lie on a line (or coincide).

    Points on a line leave the rotation about that line unobservable. With `C` the points'
    covariance, `I2 = sum of its principal 2x2 minors >= l1 l2` and `tr(C)^2 >= l1^2`, so
    `I2 <= 1e-6 tr(C)^2` holds when the second principal spread is below 1/1000 of the first.
    """
    # A boolean: no derivative, so the sums can be variadic reductions (two passes, centred,
    # for accuracy far from the origin).
    w, X, Y, Z = jax.lax.stop_gradient((problem.weight, problem.X, problem.Y, problem.Z))
    count, *first = _xla_cpu.sum_last_axis([w, w * X, w * Y, w * Z])
    inv_count = 1 / jnp.maximum(count, 1)
    centred = [c - (m * inv_count)[:, None] for c, m in zip((X, Y, Z), first, strict=True)]
    pairs = [(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)]
    C00, C01, C02, C11, C12, C22 = _xla_cpu.sum_last_axis(
        [w * centred[i] * centred[j] for i, j in pairs]
    )
    trace = C00 + C11 + C22
    minors = C00 * C11 - C01 * C01 + C00 * C22 - C02 * C02 + C11 * C22 - C12 * C12
    return minors <= 1e-6 * trace * trace


# ----------------------------------------------------------------------------------------------
# The Levenberg-Marquardt loop


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class _State:
    """The state of refine's loop, one entry per problem (leading axis B).

    Attributes:
      R: (B, 3, 3) rotation of the best pose so far.
      t: (B, 3) its translation.
      cost: (B,) its cost (inf before the first evaluation).
      H: (B, 6, 6) its normal equations, rotated (`_linearise`).
      g: (B, 6) likewise.
      R_try: (B, 3, 3) rotation of the candidate evaluated next.
      t_try: (B, 3) its translation.
      step_try: (B,) `|delta|` of the step that led to the candidate (inf for the start).
      damping: (B,) the LM damping factor, relative to `diag(H)`.
      iteration: (B,) int32 iterations done.
      status: (B,) int32 `Status` code, `_RUNNING` while the problem runs.
      history: (B, max_iterations) the best cost after each iteration, NaN after the end.
    """

    R: jax.Array
    t: jax.Array
    cost: jax.Array
    H: jax.Array
    g: jax.Array
    R_try: jax.Array
    t_try: jax.Array
    step_try: jax.Array
    damping: jax.Array
    iteration: jax.Array
    status: jax.Array
    history: jax.Array


# `_State` as the loop carries it: the fields of each group in one array
# (`_xla_cpu.packed_while_loop`).
_PACKING = (
    ("R", "t"),
    ("R_try", "t_try"),
    ("H", "g"),
    ("cost", "step_try", "damping"),
    ("iteration", "status"),
    ("history",),
)


def _initial_state(R0: jax.Array, t0: jax.Array, options: _Options) -> _State:
    """The state before the first iteration: the start is the first candidate."""
    dtype, batch = R0.dtype, R0.shape[:1]
    return _State(
        R=R0,
        t=t0,
        cost=jnp.full(batch, jnp.inf, dtype),
        H=jnp.zeros(batch + (6, 6), dtype),
        g=jnp.zeros(batch + (6,), dtype),
        R_try=R0,
        t_try=t0,
        step_try=jnp.full(batch, jnp.inf, dtype),
        damping=jnp.full(batch, options.initial_damping, dtype),
        iteration=jnp.zeros(batch, jnp.int32),
        status=jnp.full(batch, _RUNNING, jnp.int32),
        history=jnp.full(batch + (options.max_iterations,), jnp.nan, dtype),
    )


def _where_problem(where: jax.Array, new: jax.Array, old: jax.Array) -> jax.Array:
    """`new` for the problems where `where` (B,) holds, else `old` ((B, ...) arrays)."""
    return jnp.where(where.reshape((-1,) + (1,) * (new.ndim - 1)), new, old)


@dataclasses.dataclass(frozen=True)
class _Accepted:
    """The best pose after `_accept` (per problem, leading axis B).

    Attributes:
      R, t, cost, H, g: the best pose, its cost and its rotated normal equations.
      damping: the damping for the next step.
      small_decrease: an accepted candidate decreased the cost by less than
        `cost_tolerance * cost`.
    """

    R: jax.Array
    t: jax.Array
    cost: jax.Array
    H: jax.Array
    g: jax.Array
    damping: jax.Array
    small_decrease: jax.Array


def _accept(state: _State, candidate: _Linearisation, options: _Options) -> _Accepted:
    """Accepts or rejects the candidate, and adapts the damping.

    The first candidate (the start) is accepted when its cost is finite; a later one when its
    cost is not above the best cost. The damping falls by 0.3 after an accepted step and
    grows by 4 after a rejected one.
    """
    first = state.iteration == 0
    accept = jnp.isfinite(candidate.cost) & (first | (candidate.cost <= state.cost))
    decrease = state.cost - candidate.cost
    small_decrease = accept & ~first & (decrease <= options.cost_tolerance * state.cost)
    damping = jnp.where(accept, state.damping * 0.3, state.damping * 4)
    return _Accepted(
        R=_where_problem(accept, state.R_try, state.R),
        t=_where_problem(accept, state.t_try, state.t),
        cost=_where_problem(accept, candidate.cost, state.cost),
        H=_where_problem(accept, candidate.H, state.H),
        g=_where_problem(accept, candidate.g, state.g),
        damping=jnp.where(first, state.damping, damping),
        small_decrease=small_decrease,
    )


@dataclasses.dataclass(frozen=True)
class _Step:
    """A proposed step from the best pose (`_damped_step`), per problem.

    Attributes:
      delta: (B, 6) the step `(v, omega)`.
      solved: (B,) whether the damped system was positive definite.
      predicted: (B,) the decrease of the cost that the damped Gauss-Newton model predicts.
    """

    delta: jax.Array
    solved: jax.Array
    predicted: jax.Array


def _damped_step(best: _Accepted) -> _Step:
    """The next step from the best pose: the damped normal equations solved.

    Solved in the rotated coordinates of H' and g' (`_linearise`):
    `(H' + damping diag(H')) delta' = -g'`, Marquardt's scaling floored so that unobservable
    directions stay damped, then `delta = D^T delta'` (`D = diag(R, R)` is orthogonal:
    `|delta| = |delta'|`). Rotating the 6-vector back instead of H' spares the 6x6 products.
    """
    H, g = best.H, best.g
    diagonal = _xla_cpu.diagonal(H)
    floor = eps(H.dtype) * jnp.max(diagonal, axis=-1, keepdims=True)
    scaling = best.damping[:, None] * jnp.maximum(diagonal, floor)
    delta_rotated, solved = _xla_cpu.cholesky_solve(_xla_cpu.add_to_diagonal(H, scaling), -g)
    # The decrease the damped Gauss-Newton model predicts for the step: with
    # (H' + S) d = -g', -(g'.d + d.H'.d / 2) = (d.S.d - g'.d) / 2.
    predicted = 0.5 * jnp.sum(delta_rotated * (scaling * delta_rotated - g), axis=-1)
    return _Step(delta=_rotate_back(best.R, delta_rotated), solved=solved, predicted=predicted)


@dataclasses.dataclass(frozen=True)
class _Stop:
    """The outcome of `_stopping_tests`, per problem.

    Attributes:
      iteration: (B,) int32 iterations done, this one included.
      step_size: (B,) `|delta|` of the proposed step.
      status: (B,) int32 `Status` code, `_RUNNING` to go on.
      take_step: (B,) the proposed step is taken without evaluating it (it is negligible).
    """

    iteration: jax.Array
    step_size: jax.Array
    status: jax.Array
    take_step: jax.Array


def _stopping_tests(state: _State, best: _Accepted, step: _Step, options: _Options) -> _Stop:
    """The stopping tests after an iteration, in order of precedence: a non-finite cost
    (INVALID_INPUT), a vanishing gradient, a negligible decrease (made or predicted), a
    negligible step (made or proposed) or a damping that no step overcomes, and the iteration
    limit."""
    dtype = best.cost.dtype
    iteration = state.iteration + 1
    # The step criterion applies to the step just evaluated and to the one just proposed.
    # A rejected step that small means no step of that size decreases the cost, so the
    # minimum is closer than that. A proposed step that small is not evaluated: near the
    # minimum Gauss-Newton converges quadratically, so the best pose is already within
    # that step of it. This saves one of the typically 4-5 passes over the points.
    step_size = jnp.sqrt(jnp.sum(step.delta * step.delta, axis=-1))
    tolerance = options.step_tolerance * (1 + jnp.sqrt(jnp.sum(best.t * best.t, axis=-1)))
    small_proposed = step.solved & (step_size <= tolerance)
    small_step = (state.step_try <= tolerance) | small_proposed
    # Likewise a proposed step whose predicted decrease is below the cost tolerance, for
    # least squares only: reweighted H is no model of a robust cost's curvature (with it,
    # the Cauchy cost stopped 3e-9 above the optimum, against 1e-9).
    small_predicted = step.solved & (step.predicted <= options.cost_tolerance * best.cost)
    small_predicted &= options.loss == "l2"
    gradient = jnp.abs(_rotate_back(best.R, best.g))
    small_gradient = jnp.max(gradient, axis=-1) <= options.gradient_tolerance * (1 + best.cost)
    # A damping this large means no step decreases the cost any more: a minimum.
    stuck = (best.damping > 1 / eps(dtype)) | ~step.solved
    status = _status(
        invalid=~jnp.isfinite(best.cost),
        small_gradient=small_gradient,
        small_decrease=best.small_decrease | small_predicted,
        small_step=small_step | stuck,
        at_limit=iteration >= options.max_iterations,
    )
    # A step too small to be worth evaluating is still taken: it can change the cost only
    # by about eps, and it makes the pose as accurate as the iteration after it would.
    take_step = (small_proposed & (status == Status.CONVERGED_STEP)) | (
        small_predicted & (status == Status.CONVERGED_COST)
    )
    return _Stop(iteration=iteration, step_size=step_size, status=status, take_step=take_step)


def _status(
    *,
    invalid: jax.Array,
    small_gradient: jax.Array,
    small_decrease: jax.Array,
    small_step: jax.Array,
    at_limit: jax.Array,
) -> jax.Array:
    """The int32 `Status` of Levenberg-Marquardt's stopping tests, in order of precedence
    (`_RUNNING` when none holds); shared by `refine` and `lsq.solve`."""
    return jnp.select(
        [invalid, small_gradient, small_decrease, small_step, at_limit],
        [
            jnp.int32(Status.INVALID_INPUT),
            jnp.int32(Status.CONVERGED_GRADIENT),
            jnp.int32(Status.CONVERGED_COST),
            jnp.int32(Status.CONVERGED_STEP),
            jnp.int32(Status.MAX_ITERATIONS),
        ],
        jnp.int32(_RUNNING),
    )


def _record_cost(history: jax.Array, iteration: jax.Array, cost: jax.Array) -> jax.Array:
    """`history` (B, max_iterations) with `cost` (B,) written at index `iteration` (B,)."""
    index = jnp.arange(history.shape[-1], dtype=iteration.dtype)
    return jnp.where(index[None, :] == iteration[:, None], cost[:, None], history)


def _iterate(state: _State, problem: _Problem, options: _Options) -> _State:
    """One LM iteration on every problem that is still running; the others stay as they are.

    Evaluates the candidate (cost, H and g in one pass over the points), accepts it if the
    cost did not increase, and proposes the next candidate from the best pose.
    """
    candidate = _linearise(problem, state.R_try, state.t_try, options)
    best = _accept(state, candidate, options)
    step = _damped_step(best)
    R_try, t_try = _xla_cpu.retract_rows(best.R, best.t, step.delta)
    stop = _stopping_tests(state, best, step, options)
    new = _State(
        R=_where_problem(stop.take_step, R_try, best.R),
        t=_where_problem(stop.take_step, t_try, best.t),
        cost=best.cost,
        H=best.H,
        g=best.g,
        R_try=R_try,
        t_try=t_try,
        step_try=stop.step_size,
        damping=best.damping,
        iteration=stop.iteration,
        status=stop.status,
        history=_record_cost(state.history, state.iteration, best.cost),
    )
    running = state.status == _RUNNING
    return jax.tree_util.tree_map(lambda a, b: _where_problem(running, a, b), new, state)


def _solve(problem: _Problem, R0: jax.Array, t0: jax.Array, options: _Options) -> _State:
    """Runs LM on a batch from the poses `[R0, t0]`; the final state (`status` set).

    The first candidate is the start, accepted unconditionally when finite.
    """
    return _xla_cpu.packed_while_loop(
        lambda state: jnp.any(state.status == _RUNNING),
        lambda state: _iterate(state, problem, options),
        _initial_state(R0, t0, options),
        _PACKING,
    )


# ----------------------------------------------------------------------------------------------
# refine


def refine(
    K: ArrayLike,
    T_cam_world: ArrayLike,
    points_world: ArrayLike,
    pixels: ArrayLike,
    *,
    mask: ArrayLike | None = None,
    distortion: ArrayLike | None = None,
    loss: str = "l2",
    loss_scale: ArrayLike = 1.0,
    max_iterations: int = 100,
    step_tolerance: float | None = None,
    cost_tolerance: float | None = None,
    gradient_tolerance: float | None = None,
    initial_damping: float = 1e-3,
    distortion_model: str = "opencv",
) -> RefineResult:
    """Refines camera poses by minimising the reprojection error (Levenberg-Marquardt on SE(3)).

    Minimises `1/2 sum_i m_i rho(|project(K, T p_i, distortion) - u_i|^2)` over
    `T = T_cam_world` with right perturbations `T @ exp(delta)`, from the given start. The
    counterpart of OpenCV's `solvePnPRefineLM`, batched: every leading axis is a separate
    problem, and each problem stops on its own criteria (its state is frozen once it stops).

    Gradients of `result.T_cam_world` with respect to `K`, `points_world`, `pixels`,
    `distortion` and `loss_scale` are exact, by implicit differentiation at the optimum; the
    starting pose gets zero gradient. Differentiate only usable (`ok`) results.

    `refine` jits itself. Called outside a trace on CPU, it compiles with
    `CPU_COMPILER_OPTIONS` (faster batched); inside a `jax.jit` of your own, pass them there:
    `jax.jit(f, compiler_options=jaxframes.pose.CPU_COMPILER_OPTIONS)`. For the latency of
    one small problem at a time on CPU, turn JAX's asynchronous dispatch off at the start of
    the program (`jax.config.update("jax_cpu_enable_async_dispatch", False)`): JAX otherwise
    runs each call on a worker thread and waits for it, which for one small problem takes
    longer than the refinement itself (benchmarks/NOTES.md, "refine").

    Args:
      K: (..., 3, 3) intrinsics, pixels.
      T_cam_world: (..., 4, 4) starting world-to-camera poses (rigid).
      points_world: (..., N, 3) world points, N >= 3.
      pixels: (..., N, 2) observed pixels of the points.
      mask: optional (..., N) booleans; false entries (padding, known outliers) are ignored,
        so ragged problems can be batched. Masked entries may hold any value, NaN included.
      distortion: optional (..., 4 | 5 | 8) OpenCV distortion coefficients.
      loss: "l2", "huber" or "cauchy" (robust losses by iterative reweighting).
      loss_scale: (...) the robust loss's scale `c` in pixels (inlier threshold).
      max_iterations: maximum LM iterations (accepted and rejected) per problem.
      step_tolerance: converged when `|delta| <= step_tolerance * (1 + |t|)`; default
        `sqrt(eps)` of the dtype (Gauss-Newton's quadratic convergence then leaves an excess
        cost of about eps relative).
      cost_tolerance: converged when an accepted step decreases the cost by less than
        `cost_tolerance * cost` (for loss "l2" also when the next step is predicted to);
        default `sqrt(eps)`.
      gradient_tolerance: converged when `max |g| <= gradient_tolerance * (1 + cost)`;
        default `eps`.
      initial_damping: the starting LM damping factor (relative to diag(H)).
      distortion_model: the lens model of `distortion`, a name in `camera.DISTORTION_MODELS`
        ("opencv", "fisheye" for Kannala-Brandt `(k1, k2, k3, k4)`, ...).

    Returns:
      A `RefineResult`. Problems with too few usable points, non-finite unmasked data, points
      behind the camera at the end, or a singular Hessian are reported by `status` and are
      never `ok`.

    Raises:
      ValueError: bad shapes (the mask's included), N < 3, unknown loss, bad max_iterations,
        batch axes that do not broadcast (at trace time).
      TypeError: a boolean, complex or non-numeric array argument, or a mask that is not
        boolean (at trace time).
    """
    values = (K, T_cam_world, points_world, pixels, mask, distortion, loss_scale)
    statics = (loss, max_iterations, step_tolerance, cost_tolerance, gradient_tolerance)
    statics += (initial_damping, distortion_model)
    key = _signature(values, statics)
    plan = _PLANS.get(key) if key is not None else None
    if plan is None:
        plan = _plan(*values, *statics)
        if key is not None:
            if len(_PLANS) >= 256:
                _PLANS.clear()
            _PLANS[key] = plan
    # Arrays and Python scalars only (a cached signature) are passed on as they are.
    inputs = values if key is not None else plan.inputs
    traced = any(isinstance(x, Tracer) for x in inputs)
    solve = _refine_cpu if not traced and jax.default_backend() == "cpu" else _refine
    return solve(plan.options, plan.batch, plan.dtype, *inputs)


@dataclasses.dataclass(frozen=True)
class _Plan:
    """`refine`'s checked arguments: its static options, the batch shape, the dtype, and the
    inputs `(K, T_cam_world, points_world, pixels, mask, distortion, loss_scale)` with
    `common_float_dtype`'s conversions (mask and distortion may be None)."""

    options: _Options
    batch: tuple[int, ...]
    dtype: np.dtype
    inputs: tuple


# `refine`'s checks by argument signature: they depend on shapes, dtypes and the static
# arguments only, and are a large part of a direct call on one problem (benchmarks/NOTES.md,
# "refine").
_PLANS: dict[tuple, _Plan] = {}


def _signature(values: tuple, statics: tuple) -> tuple | None:
    """A hashable key for `_PLANS`, or None where the arguments are not all arrays, Python
    numbers and hashable statics (lists and tracers are checked on every call)."""
    key: list = [jax.config.read("jax_enable_x64"), statics]
    for x in values:
        if x is None or type(x) in (int, float):
            key.append(type(x))
        elif isinstance(x, Tracer):
            return None
        elif isinstance(x, (jax.Array, np.ndarray)):
            key.append((x.shape, x.dtype))
        else:
            return None
    try:
        hash(tuple(key))
    except TypeError:
        return None
    return tuple(key)


def _plan(
    K,
    T_cam_world,
    points_world,
    pixels,
    mask,
    distortion,
    loss_scale,
    loss,
    max_iterations,
    step_tolerance,
    cost_tolerance,
    gradient_tolerance,
    initial_damping,
    distortion_model="opencv",
) -> _Plan:
    """`refine`'s argument checks, raising for bad input."""
    if loss not in LOSSES:
        raise ValueError(f"loss must be one of {LOSSES}, got {loss!r}")
    if (
        isinstance(max_iterations, bool)
        or not isinstance(max_iterations, int)
        or max_iterations < 1
    ):
        raise ValueError(f"max_iterations must be a positive int, got {max_iterations!r}")
    named = dict(K=K, T_cam_world=T_cam_world, points_world=points_world, pixels=pixels)
    named["loss_scale"] = loss_scale
    if distortion is not None:
        named["distortion"] = distortion
    dtype, converted = common_float_dtype(**named)
    arrays = dict(zip(named, converted, strict=True))
    K, T, P, uv = (arrays[k] for k in ("K", "T_cam_world", "points_world", "pixels"))
    check_trailing_shape(K, "K", (3, 3))
    check_trailing_shape(T, "T_cam_world", (4, 4))
    check_trailing_shape(P, "points_world", (3,))
    check_trailing_shape(uv, "pixels", (2,))
    if P.ndim < 2 or uv.ndim < 2 or P.shape[-2] != uv.shape[-2]:
        raise ValueError(
            "points_world (..., N, 3) and pixels (..., N, 2) must have the same N, got "
            f"{tuple(P.shape)} and {tuple(uv.shape)}"
        )
    n = P.shape[-2]
    if n < 3:
        raise ValueError(
            f"refine needs at least 3 points per problem, got N = {n} {tuple(P.shape)}"
        )
    if mask is not None:
        mask = check_mask(mask, n)
    dist = arrays.get("distortion")
    if dist is not None:
        _distortion_arg(
            dist if isinstance(dist, jax.Array) else jnp.asarray(dist), distortion_model
        )
    else:
        _model_arg(distortion_model)
    batch_parts = [K.shape[:-2], T.shape[:-2], P.shape[:-2], uv.shape[:-2]]
    if mask is not None:
        batch_parts.append(mask.shape[:-1])
    batch_parts.append(arrays["loss_scale"].shape)
    if dist is not None:
        batch_parts.append(dist.shape[:-1])
    try:
        batch = jnp.broadcast_shapes(*batch_parts)
    except ValueError as err:
        raise ValueError(
            "batch dimensions do not broadcast: "
            f"K {K.shape}, T_cam_world {T.shape}, points_world {P.shape}, pixels {uv.shape}"
            + (f", mask {mask.shape}" if mask is not None else "")
            + (f", distortion {dist.shape}" if dist is not None else "")
        ) from err

    # Gauss-Newton converges quadratically near the optimum, so stopping when the step or the
    # relative decrease is sqrt(eps) leaves an excess of about eps (relative) in the cost.
    options = _Options(
        loss=loss,
        max_iterations=max_iterations,
        step_tolerance=eps(dtype) ** 0.5 if step_tolerance is None else float(step_tolerance),
        cost_tolerance=eps(dtype) ** 0.5 if cost_tolerance is None else float(cost_tolerance),
        gradient_tolerance=eps(dtype) if gradient_tolerance is None else float(gradient_tolerance),
        initial_damping=float(initial_damping),
        distortion_model=distortion_model,
    )
    inputs = (K, T, P, uv, mask, dist, arrays["loss_scale"])
    return _Plan(options=options, batch=tuple(batch), dtype=dtype, inputs=inputs)


def _refine_batched(options, batch, dtype, K, T, P, uv, mask, dist, loss_scale) -> RefineResult:
    """`refine` after its checks: converted to `dtype`, the batch flattened to one axis,
    solved, and reshaped."""
    K, T, P, uv, loss_scale = (jnp.asarray(x, dtype) for x in (K, T, P, uv, loss_scale))
    dist = None if dist is None else jnp.asarray(dist, dtype)
    mask = jnp.ones(P.shape[-2:-1], dtype=bool) if mask is None else jnp.asarray(mask)
    size = 1
    for d in batch:
        size *= d

    def flat(x, core):
        trailing = x.shape[x.ndim - core :]
        return jnp.broadcast_to(x, batch + trailing).reshape((size,) + trailing)

    K, T, P, uv, mask = flat(K, 2), flat(T, 2), flat(P, 2), flat(uv, 2), flat(mask, 1)
    dist = None if dist is None else flat(dist, 1)
    loss_scale = flat(loss_scale, 0)
    solution = _pose_solution(options, K, T, P, uv, mask, dist, loss_scale)
    result = _finish(options, solution, K, P, uv, mask, dist, loss_scale)
    return jax.tree_util.tree_map(lambda x: x.reshape(batch + x.shape[1:]), result)


# Jitted here, not left to the caller: an eager call of a function containing a while loop
# compiles that loop anew on every call (benchmarks/NOTES.md, "direct calls"). Inside a
# caller's jit this is inlined.
_refine = jax.jit(_refine_batched, static_argnums=(0, 1, 2))
_refine_cpu = jax.jit(
    _refine_batched, static_argnums=(0, 1, 2), compiler_options=CPU_COMPILER_OPTIONS
)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class _Solution:
    """The outcome of `_pose_solution`, per flattened problem (leading axis B).

    Attributes:
      T_cam_world: (B, 4, 4) the refined poses (differentiable, implicitly).
      iterations: (B,) int32 iterations used.
      status: (B,) int32 `Status` codes of the loop.
      history: (B, max_iterations) the best cost after each iteration.
    """

    T_cam_world: jax.Array
    iterations: jax.Array
    status: jax.Array
    history: jax.Array


def _pose_solution_value(options, K, T0, P, uv, mask, dist, loss_scale) -> _Solution:
    """LM on flattened problems (`_pose_solution` without its VJP)."""
    return _pose_solution_fwd(options, K, T0, P, uv, mask, dist, loss_scale)[0]


# LM on flattened problems, with the implicit VJP for the refined pose (`_pose_solution_bwd`).
_pose_solution = jax.custom_vjp(_pose_solution_value, nondiff_argnums=(0,))


def _pose_solution_fwd(options, K, T0, P, uv, mask, dist, loss_scale):
    problem = _problem(K, P, uv, mask, dist, loss_scale)
    state = _solve(problem, T0[:, :3, :3], T0[:, :3, 3], options)
    T_star = _assemble(state.R, state.t)
    solution = _Solution(
        T_cam_world=T_star, iterations=state.iteration, status=state.status, history=state.history
    )
    return solution, (K, P, uv, mask, dist, loss_scale, T_star)


def _pose_solution_bwd(options, residuals, cotangents: _Solution):
    """Implicit function theorem at the optimum, per problem.

    With `G(delta, theta) = d C(T* exp(delta); theta) / d delta`, `G(0, theta) = 0` defines
    `T*(theta)`; so `d delta / d theta = -H^-1 dG/d theta` with `H = dG / d delta` the exact
    Hessian of the cost in the tangent space, and the VJP is `-(H^-1 ct_delta)^T dG/d theta`.
    """
    K, P, uv, mask, dist, loss_scale, T_star = residuals

    def one(ct, T_s, K_, P_, uv_, mask_, dist_, scale_):
        zero = jnp.zeros(6, dtype=T_s.dtype)

        def cost(delta, K_, P_, uv_, dist_, scale_):
            T = matmul(T_s, _se3.exp(delta))
            problem = _problem(
                K_[None],
                P_[None],
                uv_[None],
                mask_[None],
                None if dist_ is None else dist_[None],
                scale_[None],
            )
            terms = _cost_terms(problem, T[None, :3, :3], T[None, :3, 3], options)
            return 0.5 * jnp.sum(terms.rho)

        _, pull_delta = jax.vjp(lambda d: matmul(T_s, _se3.exp(d)), zero)
        (ct_delta,) = pull_delta(ct)
        H = jax.hessian(cost)(zero, K_, P_, uv_, dist_, scale_)
        w = jnp.linalg.solve(H, ct_delta)
        _, pull_theta = jax.vjp(
            lambda *theta: jax.grad(cost)(zero, *theta), K_, P_, uv_, dist_, scale_
        )
        return pull_theta(-w)

    dK, dP, duv, ddist, dscale = jax.vmap(one)(
        cotangents.T_cam_world, T_star, K, P, uv, mask, dist, loss_scale
    )
    return dK, jnp.zeros_like(T_star), dP, duv, None, ddist, dscale


_pose_solution.defvjp(_pose_solution_fwd, _pose_solution_bwd)


def _finish(options, solution: _Solution, K, P, uv, mask, dist, loss_scale) -> RefineResult:
    """Final cost, RMS and status checks, computed differentiably from the refined pose."""
    problem = _problem(K, P, uv, mask, dist, loss_scale)
    T_out = solution.T_cam_world
    terms = _cost_terms(problem, T_out[:, :3, :3], T_out[:, :3, 3], options)
    usable = problem.weight
    # Every sum over the points in one reduction (`_xla_cpu.sum_last_axis`): the cost, the
    # squared residuals, the usable points, the unmasked non-finite ones and those behind.
    behind_points = jnp.where(terms.in_front, 0, usable)
    cost, squared, count, bad_data, behind = _xla_cpu.sum_last_axis(
        [terms.rho, terms.squared, usable, mask.astype(usable.dtype) - usable, behind_points]
    )
    finite_pose = jnp.all(jnp.isfinite(T_out), axis=(-2, -1)) & jnp.all(
        jnp.isfinite(K), axis=(-2, -1)
    )
    status = jnp.select(
        [~finite_pose | (bad_data > 0), count < 3, _collinear(problem), behind > 0],
        [
            jnp.int32(Status.INVALID_INPUT),
            jnp.int32(Status.TOO_FEW_POINTS),
            jnp.int32(Status.DEGENERATE),
            jnp.int32(Status.POINTS_BEHIND),
        ],
        solution.status,
    )
    return RefineResult(
        T_cam_world=T_out,
        cost=0.5 * cost,
        rms=jnp.sqrt(squared / jnp.maximum(count, 1)),
        iterations=solution.iterations,
        cost_history=solution.history,
        ok=_ok(status),
        status=status,
    )
