"""Camera pose refinement: batched Levenberg-Marquardt on SE(3), with implicit gradients.

`refine` minimises the (robust) reprojection cost

    C(T) = 1/2 sum_i m_i rho(|project(K, T p_i) - u_i|^2)

over world-to-camera poses `T = T_cam_world`, with right perturbations `T <- T @ exp(delta)`,
`delta = (v, omega)`. The Jacobian is analytic and the Gauss-Newton normal equations are
accumulated entry by entry from coordinate arrays of shape (batch, N), which XLA fuses into a
single pass over the points; the 6x6 damped system is solved by LAPACK's Cholesky
factorisation. Robust losses are handled by iteratively reweighted least squares: the weights
`rho'(s_i)` make `g = sum_i m_i rho'(s_i) J_i^T r_i` the exact gradient of `C`.

Gradients of the refined pose with respect to the points, pixels, intrinsics and distortion are
obtained by implicit differentiation of the optimality condition `grad C(T*) = 0`
(`custom_vjp`, exact Hessian of `C` in the tangent space), not by unrolling the iterations.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from . import _se3, _so3
from ._camera import _distort_with_jacobian, _distortion_arg
from ._frames import _assemble
from ._matrix import matmul, matvec, transpose
from ._numerics import eps
from ._validation import check_trailing_shape, common_float_dtype

__all__ = ["Status", "RefineResult", "refine", "LOSSES", "CPU_COMPILER_OPTIONS"]

LOSSES = ("l2", "huber", "cauchy")


class Status(enum.IntEnum):
    """Why `refine` stopped, per problem (`RefineResult.status`)."""

    #: The step became negligible: `|delta| <= step_tolerance * (1 + |t|)` (a proposed step
    #: that small is taken without evaluating it; a rejected one that small ends the search).
    CONVERGED_STEP = 1
    #: The relative decrease of the cost fell below `cost_tolerance`, or (least squares) the
    #: decrease the Gauss-Newton model predicts for the next step did; that step is taken
    #: without evaluating it.
    CONVERGED_COST = 2
    #: The gradient vanished: `max |g| <= gradient_tolerance * (1 + cost)`.
    CONVERGED_GRADIENT = 3
    #: `max_iterations` were used without meeting a convergence criterion.
    MAX_ITERATIONS = 4
    #: Fewer than 3 usable points (masked in, finite, in front of the camera).
    TOO_FEW_POINTS = 5
    #: Non-finite input (pose, intrinsics, or an unmasked point or pixel).
    INVALID_INPUT = 6
    #: At the end some unmasked point lies behind the camera: the pose cannot be right.
    POINTS_BEHIND = 7
    #: The usable world points are collinear (second principal spread below 1/1000 of the
    #: first): the rotation about their line is not determined by the data.
    DEGENERATE = 8


_CONVERGED = (Status.CONVERGED_STEP, Status.CONVERGED_COST, Status.CONVERGED_GRADIENT)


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
      converged: (...) bool, true for the CONVERGED_* statuses.
      status: (...) int32 `Status` codes.
    """

    T_cam_world: jax.Array
    cost: jax.Array
    rms: jax.Array
    iterations: jax.Array
    cost_history: jax.Array
    converged: jax.Array
    status: jax.Array


class _Options(NamedTuple):
    loss: str
    max_iterations: int
    step_tolerance: float
    cost_tolerance: float
    gradient_tolerance: float
    initial_damping: float


class _Problem(NamedTuple):
    """The data of a batch of problems, the points' coordinates as (B, N) rows of one array.

    One array, written by one kernel. XLA CPU's runtime hands kernels to its thread pool once
    more than 8 are ready at a time, which for one problem on two cores cost 100-200 us per
    call; six separate arrays are six kernels ready at once.
    """

    K: jax.Array  # (B, 3, 3)
    data: jax.Array  # (6, B, N): world X, Y, Z, observed u, v, mask as 0/1
    distortion: jax.Array | None  # (B, k)
    loss_scale: jax.Array  # (B,)

    X = property(lambda self: self.data[0])
    Y = property(lambda self: self.data[1])
    Z = property(lambda self: self.data[2])
    u = property(lambda self: self.data[3])
    v = property(lambda self: self.data[4])
    weight = property(lambda self: self.data[5])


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


def _evaluate(problem: _Problem, R: jax.Array, t: jax.Array, options: _Options, with_normal: bool):
    """Cost and (optionally) normal equations of a batch of poses.

    The Jacobian of the residual of point i with respect to the right perturbation
    `delta = (v, omega)` of `T = [R, t]` is `[b^T R, (q x b)^T R]` per residual row, with
    `q = R p_i` and `b` the row of the projection Jacobian in camera coordinates
    (d r / d p_cam). The normal equations are accumulated in the rotated coordinates
    `[b, q x b]`, that is for `delta' = D delta` with `D = diag(R, R)`: `H' = D H D^T`,
    `g' = D g`; the solver works in them (see `_solve`).

    Returns:
      with `with_normal`: cost (B,), in_front (B, N), H' (B, 6, 6) and g' (B, 6); without: the
      (B, N) terms `m_i rho_i` of twice the cost, in_front (B, N), and the (B, N) terms
      `m_i |r_i|^2`, for the caller to sum with its other sums.
    """
    X, Y, Z = problem.X, problem.Y, problem.Z
    q = R[:, :, 0:1] * X[:, None] + R[:, :, 1:2] * Y[:, None] + R[:, :, 2:3] * Z[:, None]
    qx, qy, qz = q[:, 0], q[:, 1], q[:, 2]
    px, py, pz = qx + t[:, 0:1], qy + t[:, 1:2], qz + t[:, 2:3]
    dtype = X.dtype
    in_front = pz > eps(dtype) ** 0.5 * jnp.sqrt(px * px + py * py + pz * pz)
    inv_z = 1 / jnp.where(in_front, pz, 1.0)
    x, y = px * inv_z, py * inv_z
    K = problem.K
    fx, s, cx = K[:, 0, 0][:, None], K[:, 0, 1][:, None], K[:, 0, 2][:, None]
    fy, cy = K[:, 1, 1][:, None], K[:, 1, 2][:, None]
    if problem.distortion is not None:
        xy = jnp.stack([x, y], axis=-1)
        xy_d, (j_xx, j_xy, j_yy) = _distort_with_jacobian(xy, problem.distortion[:, None, :])
        xd, yd = xy_d[..., 0], xy_d[..., 1]
        j_xx, j_xy, j_yy = j_xx[..., 0], j_xy[..., 0], j_yy[..., 0]
    else:
        xd, yd = x, y
    ru = jnp.where(in_front, fx * xd + s * yd + cx - problem.u, 0.0)
    rv = jnp.where(in_front, fy * yd + cy - problem.v, 0.0)
    squared = ru * ru + rv * rv
    rho, weight = _robust(squared, options.loss, problem.loss_scale[:, None])
    usable = jnp.where(in_front, problem.weight, 0.0)
    if not with_normal:
        return usable * rho, in_front, usable * squared
    # d (u, v) / d (x_d, y_d) = [[fx, s], [0, fy]]; d (x_d, y_d) / d (x, y) = J_dist;
    # d (x, y) / d p_cam = [[1/z, 0, -x/z], [0, 1/z, -y/z]].
    if problem.distortion is not None:
        a_xx, a_xy = fx * j_xx + s * j_xy, fx * j_xy + s * j_yy
        a_yx, a_yy = fy * j_xy, fy * j_yy
    else:
        a_xx, a_xy, a_yx, a_yy = fx, s, jnp.zeros_like(fy), fy
    rows = []
    for c0, c1 in ((a_xx, a_xy), (a_yx, a_yy)):
        bx, by = c0 * inv_z, c1 * inv_z
        bz = -(c0 * x + c1 * y) * inv_z
        rows.append((bx, by, bz, qy * bz - qz * by, qz * bx - qx * bz, qx * by - qy * bx))
    w = usable * weight
    # The cost and the 27 distinct entries of H' and g' in one variadic reduction over the
    # points, into which XLA fuses the row computation: one pass, one kernel. Measured on XLA
    # CPU (float32, 200 points): 9.5 us per evaluation for one problem and 1.9 ms for 1000,
    # against 15 us and 2.8 ms for 28 separate sums (each a kernel of its own, recomputing the
    # rows), and 12.8 ms (1000 x 100) for one batched dot J'^T W J'.
    pairs = [(i, j) for i in range(6) for j in range(i, 6)]
    sums = _sum_points(
        [usable * rho]
        + [w * (rows[0][i] * rows[0][j] + rows[1][i] * rows[1][j]) for i, j in pairs]
        + [w * (rows[0][i] * ru + rows[1][i] * rv) for i in range(6)]
    )
    cost = 0.5 * sums[0]
    H = [[None] * 6 for _ in range(6)]
    for (i, j), h in zip(pairs, sums[1 : 1 + len(pairs)], strict=True):
        H[i][j] = H[j][i] = h
    g = list(sums[1 + len(pairs) :])
    H = jnp.stack([jnp.stack(h, axis=-1) for h in H], axis=-2)
    g = jnp.stack(g, axis=-1)
    return cost, in_front, H, g


def _rotate_back(R: jax.Array, x: jax.Array) -> jax.Array:
    """`D^T x` for (B, 6) tangent vectors `x = D y` with `D = diag(R, R)`."""
    R_t = transpose(R)
    return jnp.concatenate([matvec(R_t, x[:, :3]), matvec(R_t, x[:, 3:])], axis=-1)


@jax.custom_jvp
def _sum_points(terms: list[jax.Array]) -> tuple[jax.Array, ...]:
    """Sums of (B, N) arrays over their last axis, as one variadic reduction: one kernel, into
    which XLA fuses the terms' computation."""
    zeros = tuple(jnp.zeros((), t.dtype) for t in terms)
    return jax.lax.reduce(
        tuple(terms), zeros, lambda a, b: tuple(x + y for x, y in zip(a, b, strict=True)), (1,)
    )


@_sum_points.defjvp
def _sum_points_jvp(primals, tangents):
    # A variadic reduction with a custom body has no transpose rule; the tangents' plain sums
    # do, so reverse mode works too.
    ((terms,), (tangent_terms,)) = primals, tangents
    return _sum_points(terms), tuple(jnp.sum(t, axis=-1) for t in tangent_terms)


def _cholesky_solve(A: jax.Array, b: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Solves `A x = b` for (B, n, n) symmetric positive definite `A`; `(x, ok)`.

    LAPACK's Cholesky factorisation and two triangular solves. Measured on XLA CPU for (1000, 6, 6),
    float32, against a factorisation unrolled into element-wise operations: 0.1 s compile
    against 0.56 s, 14 us against 10-50 us for one system, 400 us against 64-94 us for 1000.
    A matrix that is not positive definite gives NaN, reported as `ok = False`.
    """
    # The factor's upper triangle is left as it was (`cholesky_p` without `lax.linalg`'s
    # masking, a table that is a kernel of its own): the triangular solves never read it.
    L = jax.lax.linalg.cholesky_p.bind(A)
    solve = functools.partial(jax.lax.linalg.triangular_solve, left_side=True, lower=True)
    x = solve(L, solve(L, b[..., None]), transpose_a=True)[..., 0]
    return x, jnp.all(jnp.isfinite(x), axis=-1)


def _collinear(problem: _Problem) -> jax.Array:
    """Whether the usable world points of each problem lie on a line (or coincide).

    Points on a line leave the rotation about that line unobservable. With `C` the points'
    covariance, `I2 = sum of its principal 2x2 minors >= l1 l2` and `tr(C)^2 >= l1^2`, so
    `I2 <= 1e-6 tr(C)^2` holds when the second principal spread is below 1/1000 of the first.
    """
    # A boolean: no derivative, so the sums can be variadic reductions (two passes, centred,
    # for accuracy far from the origin).
    w, X, Y, Z = jax.lax.stop_gradient((problem.weight, problem.X, problem.Y, problem.Z))
    count, *first = _sum_points([w, w * X, w * Y, w * Z])
    inv_count = 1 / jnp.maximum(count, 1)
    centred = [c - (m * inv_count)[:, None] for c, m in zip((X, Y, Z), first, strict=True)]
    pairs = [(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)]
    C00, C01, C02, C11, C12, C22 = _sum_points([w * centred[i] * centred[j] for i, j in pairs])
    C = [[C00, C01, C02], [C01, C11, C12], [C02, C12, C22]]
    trace = C[0][0] + C[1][1] + C[2][2]
    minors = (
        C[0][0] * C[1][1]
        - C[0][1] * C[0][1]
        + C[0][0] * C[2][2]
        - C[0][2] * C[0][2]
        + C[1][1] * C[2][2]
        - C[1][2] * C[1][2]
    )
    return minors <= 1e-6 * trace * trace


class _State(NamedTuple):
    R: jax.Array  # the best pose so far
    t: jax.Array
    cost: jax.Array
    H: jax.Array  # normal equations at the best pose, rotated (`_evaluate`)
    g: jax.Array
    R_try: jax.Array  # the candidate evaluated next
    t_try: jax.Array
    step_try: jax.Array  # |delta| of the step that led to the candidate
    damping: jax.Array
    iteration: jax.Array
    status: jax.Array  # 0 while running
    history: jax.Array  # (B, max_iterations) best cost after each iteration


def _solve(problem: _Problem, R0: jax.Array, t0: jax.Array, options: _Options):
    """Runs LM on a batch; returns the final rotation, translation, iterations and status.

    Each iteration evaluates one candidate (cost, H and g in one pass over the points),
    accepts it if the cost did not increase, and proposes the next candidate from the best
    pose. The first candidate is the start, accepted unconditionally when finite.
    """
    dtype = R0.dtype
    batch = R0.shape[:1]
    state = _State(
        R0,
        t0,
        jnp.full(batch, jnp.inf, dtype),
        jnp.zeros(batch + (6, 6), dtype),
        jnp.zeros(batch + (6,), dtype),
        R0,
        t0,
        jnp.full(batch, jnp.inf, dtype),
        jnp.full(batch, options.initial_damping, dtype),
        jnp.zeros(batch, jnp.int32),
        jnp.zeros(batch, jnp.int32),
        jnp.full(batch + (options.max_iterations,), jnp.nan, dtype),
    )

    def running(carry):
        return jnp.any(_unpack(carry).status == 0)

    def step(state):
        active = state.status == 0
        cost_try, _, H_try, g_try = _evaluate(problem, state.R_try, state.t_try, options, True)
        first = state.iteration == 0
        accept = jnp.isfinite(cost_try) & (first | (cost_try <= state.cost))
        decrease = state.cost - cost_try
        small_decrease = accept & ~first & (decrease <= options.cost_tolerance * state.cost)

        def pick(new, old, where):
            shape = (-1,) + (1,) * (new.ndim - 1)
            return jnp.where(where.reshape(shape), new, old)

        R, t = pick(state.R_try, state.R, accept), pick(state.t_try, state.t, accept)
        cost, H, g = (
            pick(a, b, accept)
            for a, b in ((cost_try, state.cost), (H_try, state.H), (g_try, state.g))
        )
        damping = jnp.where(accept, state.damping * 0.3, state.damping * 4)
        damping = jnp.where(first, state.damping, damping)

        # The next candidate, from the best pose, solved in the rotated coordinates of H' and
        # g' (`_evaluate`): (H' + damping diag(H')) delta' = -g', Marquardt's scaling floored
        # so that unobservable directions stay damped, then delta = D^T delta' (D = diag(R, R)
        # is orthogonal: |delta| = |delta'|). Rotating the 6-vector back instead of H' spares
        # the 6x6 products (kernels that dominate a single problem's latency).
        # The diagonal read and written through the flattened matrix, whose diagonal entries
        # are every 7th: `jnp.diagonal` and an identity matrix are tables XLA CPU hoists out
        # of the loop as kernels of their own (see `_Problem`).
        diagonal = H.reshape(-1, 36)[:, ::7]
        floor = eps(dtype) * jnp.max(diagonal, axis=-1, keepdims=True)
        scaling = damping[:, None] * jnp.maximum(diagonal, floor)
        on_diagonal = jnp.concatenate([scaling[:, :, None], jnp.zeros_like(H)], axis=-1)
        damped = H + on_diagonal.reshape(-1, 42)[:, :36].reshape(H.shape)
        delta_rotated, solved = _cholesky_solve(damped, -g)
        # The decrease the damped Gauss-Newton model predicts for the step: with
        # (H' + S) d = -g', -(g'.d + d.H'.d / 2) = (d.S.d - g'.d) / 2.
        predicted = 0.5 * jnp.sum(delta_rotated * (scaling * delta_rotated - g), axis=-1)
        delta = _rotate_back(R, delta_rotated)
        R_try, t_try = _retract(R, t, delta)

        iteration = state.iteration + 1
        # The step criterion applies to the step just evaluated and to the one just proposed.
        # A rejected step that small means no step of that size decreases the cost, so the
        # minimum is closer than that. A proposed step that small is not evaluated: near the
        # minimum Gauss-Newton converges quadratically, so the best pose is already within
        # that step of it. This saves one of the typically 4-5 passes over the points.
        step_try = jnp.sqrt(jnp.sum(delta * delta, axis=-1))
        tolerance = options.step_tolerance * (1 + jnp.sqrt(jnp.sum(t * t, axis=-1)))
        small_proposed = solved & (step_try <= tolerance)
        small_step = (state.step_try <= tolerance) | small_proposed
        # Likewise a proposed step whose predicted decrease is below the cost tolerance, for
        # least squares only: reweighted H is no model of a robust cost's curvature (with it,
        # the Cauchy cost stopped 3e-9 above the optimum, against 1e-9).
        small_predicted = solved & (predicted <= options.cost_tolerance * cost)
        small_predicted &= options.loss == "l2"
        gradient = jnp.abs(_rotate_back(R, g))
        small_gradient = jnp.max(gradient, axis=-1) <= options.gradient_tolerance * (1 + cost)
        # A damping this large means no step decreases the cost any more: a minimum.
        stuck = (damping > 1 / eps(dtype)) | ~solved
        status = jnp.select(
            [
                ~jnp.isfinite(cost),
                small_gradient,
                small_decrease | small_predicted,
                small_step | stuck,
                iteration >= options.max_iterations,
            ],
            [
                jnp.int32(Status.INVALID_INPUT),
                jnp.int32(Status.CONVERGED_GRADIENT),
                jnp.int32(Status.CONVERGED_COST),
                jnp.int32(Status.CONVERGED_STEP),
                jnp.int32(Status.MAX_ITERATIONS),
            ],
            jnp.int32(0),
        )
        # A step too small to be worth evaluating is still taken: it can change the cost only
        # by about eps, and it makes the pose as accurate as the iteration after it would.
        blind = (small_proposed & (status == Status.CONVERGED_STEP)) | (
            small_predicted & (status == Status.CONVERGED_COST)
        )
        R, t = pick(R_try, R, blind), pick(t_try, t, blind)
        history = jnp.where(
            jnp.arange(options.max_iterations, dtype=state.iteration.dtype)[None, :]
            == state.iteration[:, None],
            cost[:, None],
            state.history,
        )
        new = _State(R, t, cost, H, g, R_try, t_try, step_try, damping, iteration, status, history)
        return jax.tree_util.tree_map(lambda a, b: pick(a, b, active), new, state)

    state = _unpack(jax.lax.while_loop(running, lambda c: _pack(step(_unpack(c))), _pack(state)))
    return state.R, state.t, state.iteration, state.status, state.history


def _retract(R: jax.Array, t: jax.Array, delta: jax.Array) -> tuple[jax.Array, jax.Array]:
    """`[R, t] @ se3.exp(delta)` for (B, 3, 3) `R`, (B, 3) `t`, (B, 6) `delta = (v, omega)`.

    Row by row, without forming `exp(omega)`: row i of `R exp(omega)` is `exp(-omega) R_i`
    (Rodrigues applied to a vector); the translation is `R V v + t` with `V` the left
    Jacobian. The matrix would take an identity table, a kernel of its own on XLA CPU.
    """
    v, omega = delta[:, :3], delta[:, 3:]
    a, b, c = _so3._coefficients(omega, "abc")
    diagonal = 1 - b * _so3._squared_angle(omega)
    rows = _so3._combine_apply(-omega[:, None, :], diagonal[:, None], a[:, None], b[:, None], R)
    return rows, matvec(R, _so3._combine_apply(omega, a, b, c, v)) + t


def _pack(state: _State) -> tuple[jax.Array, ...]:
    """The loop's carry: `_State` in six arrays. On XLA CPU each loop-carried array is a
    kernel to initialise and often one to copy in every iteration, ready all at once (see
    `_Problem`)."""
    return (
        jnp.concatenate([state.R, state.t[:, :, None]], axis=-1),
        jnp.concatenate([state.R_try, state.t_try[:, :, None]], axis=-1),
        jnp.concatenate([state.H, state.g[:, :, None]], axis=-1),
        jnp.stack([state.cost, state.step_try, state.damping], axis=-1),
        jnp.stack([state.iteration, state.status], axis=-1),
        state.history,
    )


def _unpack(carry: tuple[jax.Array, ...]) -> _State:
    pose, pose_try, normal, scalars, counters, history = carry
    return _State(
        pose[:, :, :3],
        pose[:, :, 3],
        scalars[:, 0],
        normal[:, :, :6],
        normal[:, :, 6],
        pose_try[:, :, :3],
        pose_try[:, :, 3],
        scalars[:, 1],
        scalars[:, 2],
        counters[:, 0],
        counters[:, 1],
        history,
    )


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
) -> RefineResult:
    """Refines camera poses by minimising the reprojection error (Levenberg-Marquardt on SE(3)).

    Minimises `1/2 sum_i m_i rho(|project(K, T p_i, distortion) - u_i|^2)` over
    `T = T_cam_world` with right perturbations `T @ exp(delta)`, from the given start. The
    counterpart of OpenCV's `solvePnPRefineLM`, batched: every leading axis is a separate
    problem, and each problem stops on its own criteria (its state is frozen once it stops).

    Gradients of `result.T_cam_world` with respect to `K`, `points_world`, `pixels`,
    `distortion` and `loss_scale` are exact, by implicit differentiation at the optimum; the
    starting pose gets zero gradient. Differentiate only converged results.

    `refine` jits itself. Called outside a trace on CPU, it compiles with
    `CPU_COMPILER_OPTIONS` (about 2x faster batched); inside a `jax.jit` of your own, pass
    them there: `jax.jit(f, compiler_options=jaxframes.pose.CPU_COMPILER_OPTIONS)`. For the
    latency of one small problem at a time on CPU, turn JAX's asynchronous dispatch off at
    the start of the program (`jax.config.update("jax_cpu_enable_async_dispatch", False)`):
    JAX otherwise runs each call on a worker thread and waits for it (about 130 us on two
    cores, for a refinement that itself takes about 60 us).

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

    Returns:
      A `RefineResult`. Problems with too few usable points, non-finite unmasked data, points
      behind the camera at the end, or a singular Hessian are reported by `status` and are
      never `converged`.

    Raises:
      ValueError, TypeError: bad shapes, N < 3, unknown loss, bad dtypes (at trace time).
    """
    values = (K, T_cam_world, points_world, pixels, mask, distortion, loss_scale)
    statics = (loss, max_iterations, step_tolerance, cost_tolerance, gradient_tolerance)
    statics += (initial_damping,)
    key = _signature(values, statics)
    plan = _PLANS.get(key) if key is not None else None
    if plan is None:
        plan = _plan(*values, *statics)
        if key is not None:
            if len(_PLANS) >= 256:
                _PLANS.clear()
            _PLANS[key] = plan
    options, batch, dtype, inputs = plan
    if key is not None:  # arrays and Python scalars only: passed on as they are
        inputs = values
    traced = any(isinstance(x, jax.core.Tracer) for x in inputs)
    solve = _refine_cpu if not traced and jax.default_backend() == "cpu" else _refine
    return solve(options, batch, dtype, *inputs)


# `refine`'s checks by argument signature: they depend on shapes, dtypes and the static
# arguments only, and took 57 of the 157 us of a direct call on one problem (one core).
_PLANS: dict = {}


def _signature(values: tuple, statics: tuple) -> tuple | None:
    """A hashable key for `_PLANS`, or None where the arguments are not all arrays, Python
    numbers and hashable statics (lists and tracers are checked on every call)."""
    key = [jax.config.jax_enable_x64, statics]
    for x in values:
        if x is None or type(x) in (int, float):
            key.append(type(x))
        elif isinstance(x, jax.core.Tracer):
            return None
        elif isinstance(x, (jax.Array, np.ndarray)):
            key.append((x.shape, x.dtype))
        else:
            return None
    key = tuple(key)
    try:
        hash(key)
    except TypeError:
        return None
    return key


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
):
    """`refine`'s argument checks: `(options, batch, dtype, inputs)`, raising for bad input."""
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
        mask = mask if isinstance(mask, jax.Array) else np.asarray(mask)
        if mask.dtype != jnp.bool_:
            raise TypeError(f"mask must be boolean, got dtype {mask.dtype} with shape {mask.shape}")
        if mask.shape[-1:] != (n,):
            raise ValueError(f"mask must have shape (..., {n}), got {tuple(mask.shape)}")
    dist = arrays.get("distortion")
    if dist is not None:
        _distortion_arg(dist)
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
        loss,
        max_iterations,
        eps(dtype) ** 0.5 if step_tolerance is None else float(step_tolerance),
        eps(dtype) ** 0.5 if cost_tolerance is None else float(cost_tolerance),
        eps(dtype) if gradient_tolerance is None else float(gradient_tolerance),
        float(initial_damping),
    )
    return options, batch, dtype, (K, T, P, uv, mask, dist, arrays["loss_scale"])


#: XLA options under which `refine` compiles when it is called outside a trace on CPU: LLVM
#: may reassociate floating-point sums (and contract products into fused multiply-adds), so
#: that it vectorises the sums over the points; NaN and infinity are honoured as always. XLA
#: CPU otherwise evaluates a floating-point reduction one element at a time. Measured (1000
#: problems of 50-200 points, float32, one process): 11.7-14.0 ms against 27.1-30.0 ms for the
#: batched refinement, the same poses to 2.4e-6. Inside your own `jax.jit`, pass them there:
#: `jax.jit(f, compiler_options=jaxframes.pose.CPU_COMPILER_OPTIONS)` (they then apply to all
#: of `f`).
CPU_COMPILER_OPTIONS = {
    "xla_cpu_enable_fast_math": True,
    "xla_cpu_fast_math_honor_nans": True,
    "xla_cpu_fast_math_honor_infs": True,
    "xla_cpu_fast_math_honor_division": True,
    "xla_cpu_fast_math_honor_functions": True,
}


def _refine_batched(options, batch, dtype, K, T, P, uv, mask, dist, loss_scale):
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

    dist = None if dist is None else flat(dist, 1)
    inputs = (flat(K, 2), flat(T, 2), flat(P, 2), flat(uv, 2), flat(mask, 1), dist)
    inputs += (flat(loss_scale, 0),)
    T_out, iterations, status, history = _pose_solution(options, *inputs)
    result = _finish(options, inputs, T_out, iterations, status, history)
    return jax.tree_util.tree_map(lambda x: x.reshape(batch + x.shape[1:]), result)


# Jitted here, not left to the caller: an eager call of a function containing a while loop
# compiles that loop anew on every call (measured: about 2 s per eager `refine` call, against
# 0.2 ms for the jitted call). Inside a caller's jit this is inlined.
_refine = jax.jit(_refine_batched, static_argnums=(0, 1, 2))
_refine_cpu = jax.jit(
    _refine_batched, static_argnums=(0, 1, 2), compiler_options=CPU_COMPILER_OPTIONS
)


def _problem(K, P, uv, mask, dist, loss_scale) -> _Problem:
    coordinates = [P[..., 0], P[..., 1], P[..., 2], uv[..., 0], uv[..., 1]]
    # Element-wise (a reduction over the 3 or 2 coordinates would be kernels of their own).
    use = functools.reduce(jnp.logical_and, [jnp.isfinite(c) for c in coordinates], mask)
    data = jnp.stack([jnp.where(use, c, 0.0) for c in coordinates] + [use.astype(P.dtype)])
    # Materialised as one array and read as such: XLA would otherwise split it into its rows
    # in the loop, or recompute it from the interleaved inputs in each later pass.
    return _Problem(K, jax.lax.optimization_barrier(data), dist, loss_scale)


@functools.partial(jax.custom_vjp, nondiff_argnums=(0,))
def _pose_solution(options, K, T0, P, uv, mask, dist, loss_scale):
    """LM on flattened problems: `(T*, iterations, status, history)`, implicit VJP for T*."""
    return _pose_solution_fwd(options, K, T0, P, uv, mask, dist, loss_scale)[0]


def _pose_solution_fwd(options, K, T0, P, uv, mask, dist, loss_scale):
    problem = _problem(K, P, uv, mask, dist, loss_scale)
    R, t, iterations, status, history = _solve(problem, T0[:, :3, :3], T0[:, :3, 3], options)
    T_star = _assemble(R, t)
    return (T_star, iterations, status, history), (K, P, uv, mask, dist, loss_scale, T_star)


def _pose_solution_bwd(options, residuals, cotangents):
    """Implicit function theorem at the optimum, per problem.

    With `G(delta, theta) = d C(T* exp(delta); theta) / d delta`, `G(0, theta) = 0` defines
    `T*(theta)`; so `d delta / d theta = -H^-1 dG/d theta` with `H = dG / d delta` the exact
    Hessian of the cost in the tangent space, and the VJP is `-(H^-1 ct_delta)^T dG/d theta`.
    """
    K, P, uv, mask, dist, loss_scale, T_star = residuals
    ct_T = cotangents[0]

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
            rho = _evaluate(problem, T[None, :3, :3], T[None, :3, 3], options, False)[0]
            return 0.5 * jnp.sum(rho)

        _, pull_delta = jax.vjp(lambda d: matmul(T_s, _se3.exp(d)), zero)
        (ct_delta,) = pull_delta(ct)
        H = jax.hessian(cost)(zero, K_, P_, uv_, dist_, scale_)
        w = jnp.linalg.solve(H, ct_delta)
        _, pull_theta = jax.vjp(
            lambda *theta: jax.grad(cost)(zero, *theta), K_, P_, uv_, dist_, scale_
        )
        return pull_theta(-w)

    dK, dP, duv, ddist, dscale = jax.vmap(one)(ct_T, T_star, K, P, uv, mask, dist, loss_scale)
    return dK, jnp.zeros_like(T_star), dP, duv, None, ddist, dscale


_pose_solution.defvjp(_pose_solution_fwd, _pose_solution_bwd)


def _finish(options, inputs, T_out, iterations, status, history):
    """Final cost, RMS and status checks, computed differentiably from the refined pose."""
    K, _, P, uv, mask, dist, loss_scale = inputs
    problem = _problem(K, P, uv, mask, dist, loss_scale)
    R, t = T_out[:, :3, :3], T_out[:, :3, 3]
    rho, in_front, squared = _evaluate(problem, R, t, options, with_normal=False)
    usable = problem.weight
    # Every sum over the points in one reduction (each is a kernel of its own otherwise, two
    # on XLA CPU, and a single problem's latency is mostly the kernels' count): the cost,
    # the squared residuals, the usable points, the unmasked non-finite ones and those behind.
    behind_points = jnp.where(in_front, 0, usable)
    terms = [rho, squared, usable, mask.astype(usable.dtype) - usable, behind_points]
    cost, squared, count, bad_data, behind = _sum_points(terms)
    cost = 0.5 * cost
    rms = jnp.sqrt(squared / jnp.maximum(count, 1))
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
        status,
    )
    converged = functools.reduce(jnp.logical_or, [status == s for s in _CONVERGED])
    return RefineResult(T_out, cost, rms, iterations, history, converged, status)
