"""Sparse nonlinear least squares on SE(3), SO(3) and Euclidean variables (public as `lsq`).

A problem is a set of named variable groups (`values["poses"]`: (n, 4, 4) frames, ...) and a
list of factor groups. A factor group holds many factors of one kind: one residual function
of a few variables (`residual(T_i, T_j, data) -> (r,)`), the rows of the variables each factor
reads, per-factor data, information matrices and a robust loss. Every factor of a group is
evaluated in one vectorised call, and its Jacobian is taken by forward-mode autodiff in the
tangent space of the right perturbation (`retract(T, d) = T @ exp(d)`, as everywhere in
jaxframes).

The cost is `1/2 sum_k rho(|r_k|^2_{Omega_k})` (GTSAM's and Ceres' convention, so final costs
compare directly), minimised by Levenberg-Marquardt. The damped normal equations are solved
without forming a dense (n x n) system: by sparse Cholesky factorisation (`_sparse`: nested
dissection, supernodes, multifrontal, batched by level), or by preconditioned conjugate
gradients (block-Jacobi preconditioner, matrix-free: products with the Jacobian's blocks,
gathered and scattered by variable row).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Mapping, Sequence
from typing import Any, cast

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from . import _camera, _frames, _planar, _se3, _so3, _sparse, _xla_cpu
from ._groups import GROUPS, KINDS
from ._jit import _is_tracer
from ._matrix import matmul, transpose
from ._pose import _RUNNING, LOSSES, _ok, _robust, _status
from ._xla_cpu import FastCompileJit, materialize

__all__ = [
    "FAST_COMPILE_OPTIONS",
    "Factor",
    "KINDS",
    "LINEAR_SOLVERS",
    "METHODS",
    "Result",
    "bal_reprojection",
    "between",
    "chain_odometry",
    "factor",
    "prior",
    "reprojection",
    "solve",
]

LINEAR_SOLVERS = ("auto", "cholesky", "pcg", "schur", "schur_pcg")
METHODS = ("lm", "dogleg")
# "auto" factorises while the fronts of the sparse Cholesky factorisation take at most this
# many entries.
_FRONT_LIMIT = 10**8
# "schur" holds the reduced system and the (reduced x eliminated) coupling densely: at most
# this many entries.
_SCHUR_LIMIT = 10**8

#: XLA options under which `solve` compiles when called outside a trace: XLA CPU's loop
#: emitters (`pose.FAST_COMPILE_OPTIONS`) and LLVM's second optimisation level instead of its
#: third, which compile a solve in about half the time of XLA's defaults and run it as fast
#: (benchmarks/NOTES.md, "compile time"). Inside your own `jax.jit`, pass them there:
#: `jax.jit(f, compiler_options=jaxframes.lsq.FAST_COMPILE_OPTIONS)`.
FAST_COMPILE_OPTIONS = {**_xla_cpu.FAST_COMPILE_OPTIONS, "xla_backend_optimization_level": 2}


@functools.partial(
    jax.tree_util.register_dataclass,
    data_fields=["indices", "data", "sqrt_information", "loss_scale"],
    meta_fields=["residual", "variables", "loss", "linearise"],
)
@dataclasses.dataclass(frozen=True)
class Factor:
    """A group of factors of one kind. Build it with `factor`, `between` or `prior`.

    Attributes:
      residual: `residual(x_1, ..., x_k, data) -> (r,)` for one factor: `x_a` one value of
        the a-th variable group ((4, 4), (3, 3) or (d,)), `data` the factor's slice of `data`.
      variables: the names of the k variable groups it reads, in argument order.
      indices: k (m,) int32 arrays, the rows of those groups that each factor reads.
      data: a pytree of (m, ...) arrays, the per-factor data.
      sqrt_information: (m, r, r) upper-triangular `U` with `U^T U = Omega` (the whitened
        residual is `U r`), or None for the identity.
      loss: "l2", "huber" or "cauchy" on the whitened squared norm.
      loss_scale: the robust loss's scale `c` (in whitened units).
      linearise: None (Jacobians by forward-mode autodiff) or `linearise(x_1, ..., x_k, data)
        -> (r, J)` for one factor, J (r, D) the analytic Jacobian in the tangent spaces of the
        right perturbations of its variables, side by side.
    """

    residual: Callable[..., jax.Array]
    variables: tuple[str, ...]
    indices: tuple[jax.Array | np.ndarray, ...]
    data: Any
    sqrt_information: jax.Array | None
    loss: str
    loss_scale: jax.Array
    linearise: Callable[..., tuple[jax.Array, jax.Array]] | None = None


@functools.partial(
    jax.tree_util.register_dataclass,
    data_fields=[
        "values",
        "cost",
        "iterations",
        "cost_history",
        "ok",
        "status",
        "gradient_norm",
        "linear_iterations",
    ],
    meta_fields=[],
)
@dataclasses.dataclass(frozen=True)
class Result:
    """The outcome of `solve`.

    Attributes:
      values: the optimised variables, `{name: array}` as given.
      cost: final cost `1/2 sum_k rho(|r_k|^2_{Omega_k})`.
      iterations: int32 iterations (accepted and rejected steps).
      cost_history: (max_iterations,) the cost after each iteration, NaN after the stop.
      ok: whether the result is usable: a `CONVERGED_*` status.
      status: int32 `pose.Status` code.
      gradient_norm: the largest entry of the final gradient (in the tangent space).
      linear_iterations: int32 conjugate-gradient iterations in all (0 for "cholesky" and
        "schur").
    """

    values: dict[str, jax.Array]
    cost: jax.Array
    iterations: jax.Array
    cost_history: jax.Array
    ok: jax.Array
    status: jax.Array
    gradient_norm: jax.Array
    linear_iterations: jax.Array


# ----------------------------------------------------------------------------------------------
# Building factors


def factor(
    residual: Callable[..., jax.Array],
    variables: Sequence[str],
    indices: Sequence[ArrayLike],
    data: Any = (),
    information: ArrayLike | None = None,
    *,
    loss: str = "l2",
    loss_scale: float = 1.0,
    linearise: Callable[..., tuple[jax.Array, jax.Array]] | None = None,
) -> Factor:
    """A group of m factors of one kind (see `Factor`), with its information matrices.

    Args:
      residual: `residual(x_1, ..., x_k, data) -> (r,)` for one factor.
      variables: the names of the k variable groups it reads.
      indices: k integer arrays (m,): the row of each group that factor reads.
      data: a pytree of (m, ...) arrays handed to `residual` one factor at a time.
      information: (m, r, r) symmetric positive-definite information matrices, or None
        for the identity.
      loss: "l2", "huber" or "cauchy".
      loss_scale: the robust loss's scale, in whitened units.
      linearise: an analytic `(r, J)` of one factor (see `Factor`), or None for autodiff.

    Returns:
      The `Factor`.

    Raises:
      ValueError: for mismatched counts or shapes, an unknown loss, or an information
        matrix that is not positive definite (naming the first bad factor).
    """
    variables = tuple(variables)
    if len(indices) != len(variables):
        raise ValueError(
            f"indices must have one array per variable ({len(variables)}), got {len(indices)}"
        )
    if loss not in LOSSES:
        raise ValueError(f"loss must be one of {LOSSES}, got {loss!r}")
    # Concrete indices stay NumPy (so that `solve` can analyse them inside a user's jit).
    rows = tuple(jnp.asarray(i) if _is_tracer(i) else np.asarray(i) for i in indices)
    for name, i in zip(variables, rows, strict=True):
        if i.ndim != 1 or not jnp.issubdtype(i.dtype, jnp.integer):
            raise ValueError(
                f"indices for {name!r} must be a 1-d integer array, got {i.dtype}{i.shape}"
            )
    m = rows[0].shape[0]
    if any(i.shape[0] != m for i in rows):
        raise ValueError(f"indices must have the same length, got {[i.shape[0] for i in rows]}")
    for leaf in jax.tree_util.tree_leaves(data):
        if jnp.ndim(leaf) == 0 or jnp.shape(leaf)[0] != m:
            raise ValueError(
                f"every data array must have a leading axis of {m}, got {jnp.shape(leaf)}"
            )
    dtype = jnp.result_type(*[x for x in jax.tree_util.tree_leaves(data)] or [float])
    if information is None:
        sqrt_information = None
    else:
        omega = jnp.asarray(information)
        dtype = jnp.result_type(dtype, omega.dtype)
        if omega.ndim != 3 or omega.shape[0] != m or omega.shape[1] != omega.shape[2]:
            raise ValueError(f"information must have shape ({m}, r, r), got {omega.shape}")
        if _concrete(omega):
            host = np.asarray(omega, np.float64)
            symmetric = np.all(
                np.abs(host - np.swapaxes(host, 1, 2))
                <= 1e-9 * np.abs(host).max(axis=(1, 2), keepdims=True),
                axis=(1, 2),
            )
            definite = np.all(np.linalg.eigvalsh(host) > 0, axis=1)
            bad = ~(symmetric & definite)
            if bad.any():
                k = int(np.argmax(bad))
                raise ValueError(f"information[{k}] is not symmetric positive definite")
        sqrt_information = jnp.swapaxes(jnp.linalg.cholesky(omega), -1, -2)
    return Factor(
        residual=residual,
        variables=variables,
        indices=tuple(i.astype(np.int32) for i in rows),
        data=data,
        sqrt_information=sqrt_information,
        loss=loss,
        loss_scale=jnp.asarray(loss_scale, dtype),
        linearise=linearise,
    )


def _concrete(x: Any) -> bool:
    return not _is_tracer(x)


def _between_residual(T_i: jax.Array, T_j: jax.Array, Z: jax.Array) -> jax.Array:
    # log(Z^-1 T_i^-1 T_j), GTSAM's BetweenFactor<Pose3>, in (v, omega) order.
    return _se3.local(Z, _frames.compose(_frames.invert_rigid(T_i), T_j))


def _between_linearise(T_i: jax.Array, T_j: jax.Array, Z: jax.Array):
    """`(e, [J_i, J_j])` of the between residual: with `E = Z^-1 T_i^-1 T_j`, moving `T_j` by
    `exp(d)` moves E by `exp(d)`, and moving `T_i` moves it by `exp(-Ad(T_j^-1 T_i) d)`, so
    `J_j = Jr^-1(e)` and `J_i = -Jr^-1(e) Ad(T_j^-1 T_i)` (Barfoot 2017, sec. 7.1.8).

    By blocks: `Jr^-1(e) = [[A, B], [0, A]]` and, with `T_i^-1 T_j = (R, t)`,
    `Ad(T_j^-1 T_i) = [[R^T, -R^T hat(t)], [0, R^T]]`, so
    `J_i = -[[A R^T, B R^T - A R^T hat(t)], [0, A R^T]]`. The relative pose, the residual and
    the blocks are each written out once: XLA CPU otherwise re-evaluates them in every entry
    that reads them (benchmarks/NOTES.md, "least squares")."""
    T_ij = materialize(_frames.compose(_frames.invert_rigid(T_i), T_j))
    e = materialize(_se3.local(Z, T_ij))
    A, B = materialize(_se3._left_jacobian_inverse_blocks(-e))
    R_t = transpose(T_ij[..., :3, :3])
    AR = matmul(A, R_t)
    upper = matmul(B, R_t) - matmul(AR, _so3.hat(T_ij[..., :3, 3]))
    return e, jnp.concatenate([-_se3._blocks(AR, upper), _se3._blocks(A, B)], axis=-1)


def _prior_residual(T: jax.Array, Z: jax.Array) -> jax.Array:
    return _se3.local(Z, T)


def _prior_linearise(T: jax.Array, Z: jax.Array):
    """`(e, Jr^-1(e))` of the prior residual `e = log(Z^-1 T)`."""
    e = _prior_residual(T, Z)
    return e, _se3.right_jacobian_inverse(e)


def _se2_between_residual(T_i: jax.Array, T_j: jax.Array, Z: jax.Array) -> jax.Array:
    # log(Z^-1 T_i^-1 T_j), GTSAM's BetweenFactor<Pose2>, in (v_x, v_y, theta) order.
    return _planar.se2_local(Z, matmul(_planar.se2_invert(T_i), T_j))


def _se2_prior_residual(T: jax.Array, Z: jax.Array) -> jax.Array:
    return _planar.se2_local(Z, T)


# The kind of variable each ready factor's residual reads (checked by `solve`).
_RESIDUAL_KINDS = {
    _between_residual: "se3",
    _prior_residual: "se3",
    _se2_between_residual: "se2",
    _se2_prior_residual: "se2",
}


def between(
    variable: str,
    i: ArrayLike,
    j: ArrayLike,
    measurements: ArrayLike,
    information: ArrayLike | None = None,
    *,
    loss: str = "l2",
    loss_scale: float = 1.0,
) -> Factor:
    """Between factors: residual `log(Z^-1 T_i^-1 T_j)` (GTSAM's `BetweenFactor<Pose3>`, or
    `<Pose2>` for planar measurements).

    Args:
      variable: the name of the SE(3) variable group, or of an SE(2) one (declared with
        `solve(..., kinds={variable: "se2"})`) for (m, 3, 3) measurements.
      i, j: (m,) rows of the two poses of each factor.
      measurements: (m, 4, 4) measured `T_i_j` (pose j in frame i), or (m, 3, 3) planar ones.
      information: (m, 6, 6) information matrices in `(v, omega)` order ((m, 3, 3) in
        `(v_x, v_y, theta)` order for planar ones), or None.
      loss, loss_scale: as in `factor`.

    Returns:
      The `Factor`.
    """
    return _pose_factor(
        (_between_residual, _between_linearise),
        _se2_between_residual,
        (i, j),
        variable,
        measurements,
        information,
        loss,
        loss_scale,
    )


def prior(
    variable: str,
    i: ArrayLike,
    measurements: ArrayLike,
    information: ArrayLike | None = None,
    *,
    loss: str = "l2",
    loss_scale: float = 1.0,
) -> Factor:
    """Prior factors: residual `log(Z^-1 T_i)` (GTSAM's `PriorFactor<Pose3>`, or `<Pose2>` for
    planar measurements).

    Args:
      variable: the name of the SE(3) variable group, or of an SE(2) one for (m, 3, 3)
        measurements (see `between`).
      i: (m,) rows of the poses.
      measurements: (m, 4, 4) the prior poses, or (m, 3, 3) planar ones.
      information: (m, 6, 6) information matrices in `(v, omega)` order ((m, 3, 3) in
        `(v_x, v_y, theta)` order for planar ones), or None.
      loss, loss_scale: as in `factor`.

    Returns:
      The `Factor`.
    """
    return _pose_factor(
        (_prior_residual, _prior_linearise),
        _se2_prior_residual,
        (i,),
        variable,
        measurements,
        information,
        loss,
        loss_scale,
    )


def _pose_factor(spatial, planar, indices, variable, measurements, information, loss, scale):
    """A factor group of measured poses on one pose group: `spatial` (residual, linearise)
    for (m, 4, 4) measurements, the `planar` residual (autodiff) for (m, 3, 3) ones."""
    Z = jnp.asarray(measurements)
    if Z.ndim != 3 or Z.shape[1:] not in ((4, 4), (3, 3)):
        raise ValueError(f"measurements must have shape (m, 4, 4) or (m, 3, 3), got {Z.shape}")
    residual, linearise = spatial if Z.shape[1:] == (4, 4) else (planar, None)
    return factor(
        residual,
        (variable,) * len(indices),
        indices,
        Z,
        information,
        loss=loss,
        loss_scale=scale,
        linearise=linearise,
    )


def _reprojection_residual(T: jax.Array, X: jax.Array, data, model: str = "opencv") -> jax.Array:
    uv, K, distortion = data
    return _camera._project(K, T[:3, :3] @ X + T[:3, 3], distortion, model) - uv


def _reprojection_linearise(T: jax.Array, X: jax.Array, data, model: str = "opencv"):
    """`(r, [J_T, J_X])` of the reprojection residual. With `P = R X + t`, moving `T` by
    `exp(d)`, `d = (v, omega)`, moves P by `R (v + omega x X)` and X by `e` moves it by
    `R e`; the pixels move by `K_xy D (dxy/dP) dP`, D the distortion's Jacobian."""
    uv, K, distortion = data
    R = T[:3, :3]
    P = R @ X + T[:3, 3]
    valid = _camera._in_front(P)
    z = jnp.where(valid, P[2], 1.0)
    xy = P[:2] / z
    if distortion is None:
        distorted, D = xy, jnp.eye(2, dtype=P.dtype)
    else:
        distorted, jacobian = _camera._distort_with_jacobian(xy, distortion, model)
        D = jnp.concatenate(jacobian).reshape(2, 2)
    r = cast(
        jax.Array, jnp.where(valid, _camera._pixels_from_normalized(K, distorted) - uv, jnp.nan)
    )
    zero = jnp.zeros((), P.dtype)
    d_xy = jnp.stack(
        [
            jnp.stack([1 / z, zero, -xy[0] / z]),
            jnp.stack([zero, 1 / z, -xy[1] / z]),
        ]
    )
    J_X = K[:2, :2] @ D @ d_xy @ R
    return r, jnp.concatenate([J_X, -J_X @ _so3.hat(X), J_X], axis=-1)


# Per lens model, the residual and its linearisation: one function object each, so that a
# factor's static fields (and the compiled solve) are the same for every call.
_REPROJECTION = {
    model: (
        functools.partial(_reprojection_residual, model=model),
        functools.partial(_reprojection_linearise, model=model),
    )
    for model in _camera.DISTORTION_MODELS
}


def reprojection(
    poses: str,
    points: str,
    pose_rows: ArrayLike,
    point_rows: ArrayLike,
    observations: ArrayLike,
    K: ArrayLike,
    distortion: ArrayLike | None = None,
    information: ArrayLike | None = None,
    *,
    loss: str = "l2",
    loss_scale: float = 1.0,
    distortion_model: str = "opencv",
) -> Factor:
    """Reprojection factors of calibrated cameras: residual `project(K, T X) - uv` in pixels.

    `T` is the camera's world -> camera frame (an SE(3) variable), `X` a world point (a
    Euclidean 3-vector variable), `project` the pinhole with OpenCV's distortion
    (`camera.project`). A point behind its camera has no image: its residual is NaN, so a
    step that moves it there is rejected.

    Args:
      poses: the name of the SE(3) variable group of the cameras (world -> camera).
      points: the name of the (n, 3) Euclidean variable group of the points.
      pose_rows, point_rows: (m,) the camera and the point of each observation.
      observations: (m, 2) measured pixels.
      K: (3, 3) or (m, 3, 3) intrinsic matrices (held fixed).
      distortion: None, or (k,) / (m, k) coefficients of `distortion_model` (OpenCV's, k in
        (4, 5, 8), by default).
      information: (m, 2, 2) information matrices in 1 / pixels^2, or None.
      loss, loss_scale: as in `factor` (the scale in whitened pixels).
      distortion_model: the lens model, a name in `camera.DISTORTION_MODELS`.

    Returns:
      The `Factor`.
    """
    uv = jnp.asarray(observations)
    if uv.ndim != 2 or uv.shape[1] != 2:
        raise ValueError(f"observations must have shape (m, 2), got {uv.shape}")
    m = uv.shape[0]
    K = jnp.asarray(K, uv.dtype)
    if K.shape not in ((3, 3), (m, 3, 3)):
        raise ValueError(f"K must have shape (3, 3) or ({m}, 3, 3), got {K.shape}")
    K = jnp.broadcast_to(K, (m, 3, 3))
    _camera._model_arg(distortion_model)
    if distortion is not None:
        distortion = jnp.asarray(distortion, uv.dtype)
        sizes = _camera.DISTORTION_MODELS[distortion_model]
        if distortion.shape[-1:] not in [(k,) for k in sizes] or distortion.shape[:-1] not in (
            (),
            (m,),
        ):
            raise ValueError(
                f"distortion must have shape (k,) or ({m}, k), k in {sizes} for the "
                f"{distortion_model!r} model, got {distortion.shape}"
            )
        distortion = jnp.broadcast_to(distortion, (m, distortion.shape[-1]))
    residual, linearise = _REPROJECTION[distortion_model]
    return factor(
        residual,
        (poses, points),
        (pose_rows, point_rows),
        (uv, K, distortion),
        information,
        loss=loss,
        loss_scale=loss_scale,
        linearise=linearise,
    )


def _bal_residual(camera: jax.Array, X: jax.Array, uv: jax.Array) -> jax.Array:
    # BAL (Agarwal et al. 2010, grail.cs.washington.edu/projects/bal): P = R(w) X + t,
    # p = -P_xy / P_z, u = f (1 + k1 |p|^2 + k2 |p|^4) p.
    w, t, f, k1, k2 = camera[:3], camera[3:6], camera[6], camera[7], camera[8]
    P = _so3.exp(w) @ X + t
    p = -P[:2] / P[2]
    r2 = jnp.dot(p, p)
    return f * (1 + r2 * (k1 + k2 * r2)) * p - uv


def bal_reprojection(
    cameras: str,
    points: str,
    camera_rows: ArrayLike,
    point_rows: ArrayLike,
    observations: ArrayLike,
    *,
    loss: str = "l2",
    loss_scale: float = 1.0,
) -> Factor:
    """Reprojection factors of BAL's camera (the "Bundle Adjustment in the Large" files).

    A camera is a Euclidean 9-vector `(w, t, f, k1, k2)`: `P = exp(w) X + t` (w a rotation
    vector), `p = -(P_x, P_y) / P_z` (BAL's cameras look down -z), and the predicted
    observation `f (1 + k1 |p|^2 + k2 |p|^4) p`, with the image centre at the origin. The
    camera's nine entries are all refined, each moved additively (as BAL's reference solver,
    Ceres, does).

    Args:
      cameras: the name of the (n, 9) Euclidean variable group of the cameras.
      points: the name of the (n, 3) Euclidean variable group of the points.
      camera_rows, point_rows: (m,) the camera and the point of each observation.
      observations: (m, 2) measured image coordinates.
      loss, loss_scale: as in `factor`.

    Returns:
      The `Factor`.
    """
    uv = jnp.asarray(observations)
    if uv.ndim != 2 or uv.shape[1] != 2:
        raise ValueError(f"observations must have shape (m, 2), got {uv.shape}")
    return factor(
        _bal_residual,
        (cameras, points),
        (camera_rows, point_rows),
        uv,
        loss=loss,
        loss_scale=loss_scale,
    )


def chain_odometry(edges: ArrayLike, measurements: ArrayLike, count: int) -> np.ndarray:
    """Initial poses by chaining the odometry edges `k -> k + 1` from `T_0 = I` (host NumPy,
    float64): `T_{k+1} = T_k Z_{k,k+1}`, the first such edge of each k.

    Args:
      edges: (m, 2) rows `(i, j)` of the between factors.
      measurements: (m, 4, 4) their measured `T_i_j`.
      count: the number of poses n.

    Returns:
      (n, 4, 4) float64 poses.

    Raises:
      ValueError: if some pose k + 1 has no edge `k -> k + 1`.
    """
    edges = np.asarray(edges)
    Z = np.asarray(measurements, np.float64)
    first = {}
    for k, (a, b) in enumerate(edges.tolist()):
        if b == a + 1 and a not in first:
            first[a] = k
    missing = [k for k in range(count - 1) if k not in first]
    if missing:
        raise ValueError(f"no odometry edge {missing[0]} -> {missing[0] + 1} to chain")
    T = np.empty((count, 4, 4))
    T[0] = np.eye(4)
    for k in range(count - 1):
        T[k + 1] = T[k] @ Z[first[k]]
    return T


# ----------------------------------------------------------------------------------------------
# The problem's layout


@dataclasses.dataclass(frozen=True)
class _Layout:
    """Where each variable group's tangent lives in the stacked step vector (static)."""

    names: tuple[str, ...]
    kinds: tuple[str, ...]
    counts: tuple[int, ...]
    dims: tuple[int, ...]

    def shape(self, name: str) -> tuple[int, int]:
        """`(count, dim)` of group `name`: its variables and their tangent dimension."""
        k = self.names.index(name)
        return self.counts[k], self.dims[k]

    def offset(self, name: str) -> int:
        k = self.names.index(name)
        return sum(c * d for c, d in zip(self.counts[:k], self.dims[:k], strict=True))

    @property
    def size(self) -> int:
        return sum(c * d for c, d in zip(self.counts, self.dims, strict=True))

    def split(self, x: jax.Array) -> dict[str, jax.Array]:
        parts, start = {}, 0
        for name, c, d in zip(self.names, self.counts, self.dims, strict=True):
            parts[name] = x[start : start + c * d].reshape(c, d)
            start += c * d
        return parts


def _kind_of(name: str, value: jax.Array, declared: str | None) -> str:
    """The declared kind of group `name` (its shape checked), or the one its shape implies."""
    if declared is not None:
        if declared not in KINDS:
            raise ValueError(
                f"kinds[{name!r}]: unknown kind {declared!r}; expected one of {tuple(KINDS)}"
            )
        expected = (None, None) if declared == "euclidean" else GROUPS[declared].shape
        if value.ndim != (2 if declared == "euclidean" else 3) or (
            declared != "euclidean" and value.shape[1:] != expected
        ):
            shape = "(n, d)" if declared == "euclidean" else f"(n, {expected[0]}, {expected[1]})"
            raise ValueError(
                f"values[{name!r}] of kind {declared!r} must have shape {shape}, got {value.shape}"
            )
        return declared
    if value.ndim == 3 and value.shape[1:] == (4, 4):
        return "se3"
    if value.ndim == 3 and value.shape[1:] == (3, 3):
        return "so3"
    if value.ndim == 2:
        return "euclidean"
    raise ValueError(
        f"values[{name!r}] must have shape (n, 4, 4) (SE(3)), (n, 3, 3) (SO(3)) or (n, d) "
        f"(Euclidean), or its kind be given in kinds=, got {value.shape}"
    )


def _layout(values: Mapping[str, jax.Array], kinds: tuple[tuple[str, str], ...] = ()) -> _Layout:
    names = tuple(sorted(values))
    declared = dict(kinds)
    kinds_ = tuple(_kind_of(n, values[n], declared.get(n)) for n in names)
    dims = tuple(KINDS[k] or values[n].shape[1] for n, k in zip(names, kinds_, strict=True))
    return _Layout(names, kinds_, tuple(values[n].shape[0] for n in names), dims)


def _retract(kind: str, x: jax.Array, d: jax.Array) -> jax.Array:
    return x + d if kind == "euclidean" else GROUPS[kind].retract(x, d)


# ----------------------------------------------------------------------------------------------
# Linearisation


@dataclasses.dataclass(frozen=True)
class _Block:
    """One factor group linearised: whitened, reweighted Jacobians and residuals.

    Attributes:
      J: (m, r, D) Jacobians, D the summed tangent dimensions of the factor's variables.
      r: (m, r) residuals.
      columns: (m, D) their positions in the stacked step vector.
      rows: per variable argument, the (m,) rows of its group.
      names: per variable argument, its group (static).
    """

    J: jax.Array
    r: jax.Array
    columns: jax.Array
    rows: tuple[jax.Array | np.ndarray, ...]
    names: tuple[str, ...]


jax.tree_util.register_dataclass(
    _Block, data_fields=["J", "r", "columns", "rows"], meta_fields=["names"]
)


def _columns(f: Factor, layout: _Layout) -> jax.Array:
    parts = []
    for name, i in zip(f.variables, f.indices, strict=True):
        d = layout.dims[layout.names.index(name)]
        parts.append(layout.offset(name) + i[:, None] * d + jnp.arange(d, dtype=jnp.int32)[None, :])
    return jnp.concatenate(parts, axis=1)


def _linearise_group(f: Factor, layout: _Layout, values, free) -> tuple[_Block, jax.Array]:
    """The group's `_Block` (reweighted for the robust loss, fixed columns zeroed) and cost."""
    args = [values[n][i] for n, i in zip(f.variables, f.indices, strict=True)]
    dims = [layout.dims[layout.names.index(n)] for n in f.variables]

    def autodiff(*a):
        def at(deltas):
            xs = [
                _retract(layout.kinds[layout.names.index(n)], x, d)
                for n, x, d in zip(f.variables, a[:-1], deltas, strict=True)
            ]
            r = f.residual(*xs, a[-1])
            return r, r

        zeros = [jnp.zeros((d,), a[0].dtype) for d in dims]
        J, r = jax.jacfwd(at, has_aux=True)(zeros)
        return r, jnp.concatenate(J, axis=-1)

    r, J = jax.vmap(f.linearise or autodiff)(*args, f.data)
    U = f.sqrt_information
    if U is not None:
        r, J = jnp.einsum("mij,mj->mi", U, r), jnp.einsum("mij,mjd->mid", U, J)
    s = jnp.sum(r * r, axis=-1)
    rho, weight = _robust(s, f.loss, f.loss_scale)
    root = jnp.sqrt(weight)
    columns = _columns(f, layout)
    J = J * root[:, None, None] * free[columns][:, None, :]
    block = _Block(J=J, r=r * root[:, None], columns=columns, rows=f.indices, names=f.variables)
    return block, 0.5 * jnp.sum(rho)


def _gradient(blocks: Sequence[_Block], size: int, dtype) -> jax.Array:
    g = jnp.zeros((size,), dtype)
    for b in blocks:
        g = g.at[b.columns].add(jnp.einsum("mrd,mr->md", b.J, b.r))
    return g


def _normal_product(blocks: Sequence[_Block], x: jax.Array) -> jax.Array:
    """`J^T J x` without forming `J^T J`."""
    out = jnp.zeros_like(x)
    for b in blocks:
        u = jnp.einsum("mrd,md->mr", b.J, x[b.columns])
        out = out.at[b.columns].add(jnp.einsum("mrd,mr->md", b.J, u))
    return out


def _model_decrease(blocks: Sequence[_Block], g: jax.Array, x: jax.Array) -> jax.Array:
    """`-(g.x + |J x|^2 / 2)`: the decrease of the Gauss-Newton model for the step x."""
    quadratic = sum(jnp.sum(jnp.einsum("mrd,md->mr", b.J, x[b.columns]) ** 2) for b in blocks)
    return -(jnp.dot(g, x) + 0.5 * quadratic)


# ----------------------------------------------------------------------------------------------
# Linear solvers


def _diagonal_blocks(blocks: Sequence[_Block], layout: _Layout, dtype) -> dict[str, jax.Array]:
    """The (n_g, d_g, d_g) diagonal blocks of `J^T J`, per variable group."""
    out = {
        name: jnp.zeros((c, d, d), dtype)
        for name, c, d in zip(layout.names, layout.counts, layout.dims, strict=True)
    }
    for b in blocks:
        start = 0
        for name, rows in zip(b.names, b.rows, strict=True):
            d = layout.dims[layout.names.index(name)]
            J = b.J[:, :, start : start + d]
            out[name] = out[name].at[rows].add(jnp.einsum("mrd,mre->mde", J, J))
            start += d
    return out


def _scaling(diagonal: jax.Array, damping: jax.Array) -> jax.Array:
    """Marquardt's `damping diag(J^T J)`, floored so that unobserved directions stay damped."""
    floor = jnp.finfo(diagonal.dtype).eps * jnp.maximum(jnp.max(diagonal), 1.0)
    return damping * jnp.maximum(diagonal, floor)


def _solve_cholesky(blocks, g, damping, free, index, shape: _sparse.Shape):
    """The damped system by sparse (supernodal, multifrontal) Cholesky factorisation."""
    buffer = _sparse.assemble(shape, index, [jnp.einsum("mrd,mre->mde", b.J, b.J) for b in blocks])
    diagonal = buffer[index["diagonal"]]
    buffer = buffer.at[index["diagonal"]].add(_scaling(diagonal, damping) + (1 - free))
    x = _sparse.solve(shape, index, _sparse.factorise(shape, index, buffer), -g)
    return x, jnp.all(jnp.isfinite(x)), jnp.int32(0)


def _pattern(layout: _Layout, factors: Sequence[Factor]) -> _sparse.Pattern:
    """The sparsity pattern of the normal equations, analysed on the host: one block per
    variable, coupled by the factors that read them together."""
    number = {n: sum(layout.counts[:k]) for k, n in enumerate(layout.names)}
    widths = np.concatenate(
        [np.full(c, d) for c, d in zip(layout.counts, layout.dims, strict=True)]
    )
    groups = [
        np.stack(
            [number[n] + np.asarray(i) for n, i in zip(f.variables, f.indices, strict=True)], axis=1
        )
        for f in factors
    ]
    group_widths = [[layout.dims[layout.names.index(n)] for n in f.variables] for f in factors]
    return _sparse.analyse(widths, groups, group_widths)


def _schur_parts(layout: _Layout, eliminate: str, slots, block, dtype):
    """`(A, W, V)` of a system given per factor group `k`: `slots[k]` its variables'
    `(group, rows)` and `block(k, a, b)` the (m, d_a, d_b) blocks between its variables a and
    b. V (points, d, d) holds the blocks of group `eliminate`, W (reduced, points, d) its
    coupling to the other unknowns, A (reduced, reduced) the rest. Sums are scattered per pair
    of variables, one index per factor and variable (XLA CPU's scatter costs per index)."""
    count, d = layout.shape(eliminate)
    kept = [n for n in layout.names if n != eliminate]
    size = {n: layout.shape(n) for n in layout.names}
    A_pairs: dict[tuple[str, str], jax.Array] = {}
    W_groups: dict[str, jax.Array] = {}
    V = jnp.zeros((count, d, d), dtype)
    for f, variables in enumerate(slots):
        for a, (n_a, rows_a) in enumerate(variables):
            for b, (n_b, rows_b) in enumerate(variables):
                if n_a == eliminate:  # (point, other) is the transpose of W's block
                    if n_b == eliminate:
                        V = V.at[rows_a].add(block(f, a, b))
                elif n_b == eliminate:
                    W = W_groups.get(n_a, jnp.zeros((size[n_a][0], count, size[n_a][1], d), dtype))
                    W_groups[n_a] = W.at[rows_a, rows_b].add(block(f, a, b))
                else:
                    shape = (size[n_a][0], size[n_b][0], size[n_a][1], size[n_b][1])
                    A = A_pairs.get((n_a, n_b), jnp.zeros(shape, dtype))
                    A_pairs[(n_a, n_b)] = A.at[rows_a, rows_b].add(block(f, a, b))

    def dense(n_a, n_b):
        (c_a, d_a), (c_b, d_b) = size[n_a], size[n_b]
        pair = A_pairs.get((n_a, n_b), jnp.zeros((c_a, c_b, d_a, d_b), dtype))
        return pair.transpose(0, 2, 1, 3).reshape(c_a * d_a, c_b * d_b)

    def coupling(n):
        c_n, d_n = size[n]
        W = W_groups.get(n, jnp.zeros((c_n, count, d_n, d), dtype))
        return W.transpose(0, 2, 1, 3).reshape(c_n * d_n, count, d)

    A = jnp.block([[dense(n_a, n_b) for n_b in kept] for n_a in kept])
    W = jnp.concatenate([coupling(n) for n in kept])
    return A, W, V


def _schur_solve(layout: _Layout, eliminate: str, A, W, V, shift, g):
    """x of `(H + diag(shift)) x = -g`, H given by `_schur_parts`' `(A, W, V)`:
    `(A - W V^-1 W^T) x_c = -g_c + W V^-1 g_p` factorised densely (Cholesky), then
    `x_p = V^-1 (-g_p - W^T x_c)`."""
    start = layout.offset(eliminate)
    count, d, _ = V.shape
    stop = start + count * d
    V = V + jax.vmap(jnp.diag)(shift[start:stop].reshape(count, d))
    A = A + jnp.diag(jnp.concatenate([shift[:start], shift[stop:]]))
    g_p = g[start:stop].reshape(count, d)
    g_c = jnp.concatenate([g[:start], g[stop:]])
    V_inv = jnp.linalg.inv(V)
    Y = jnp.einsum("cpe,pef->cpf", W, V_inv)  # W V^-1
    S = A - Y.reshape(A.shape[0], -1) @ W.reshape(A.shape[0], -1).T
    L = jnp.linalg.cholesky(S)
    x_c = jax.scipy.linalg.cho_solve((L, True), jnp.einsum("cpf,pf->c", Y, g_p) - g_c)
    x_p = jnp.einsum("pef,pf->pe", V_inv, -g_p - jnp.einsum("cpe,c->pe", W, x_c))
    return jnp.concatenate([x_c[:start], x_p.reshape(-1), x_c[start:]])


def _slices(layout: _Layout, names: Sequence[str]) -> list[slice]:
    """The columns of each variable of a factor in its stacked tangent vector."""
    offsets = np.cumsum([0] + [layout.dims[layout.names.index(n)] for n in names])
    return [slice(int(offsets[a]), int(offsets[a + 1])) for a in range(len(names))]


def _solve_schur(blocks, layout: _Layout, g, damping, free, eliminate: str):
    """The damped system with the variables of group `eliminate` (the points of a bundle
    adjustment: no factor reads two of them) eliminated first (Brown 1958; Triggs et al. 2000,
    sec. 6.1): per point `V_p` (d x d), the coupling `W` of the other unknowns with it, and
    the rest `A`, from the Jacobians' products."""
    columns = [_slices(layout, b.names) for b in blocks]

    def block(k, a, b):
        J = blocks[k].J
        return jnp.einsum("mrd,mre->mde", J[:, :, columns[k][a]], J[:, :, columns[k][b]])

    slots = [list(zip(b.names, b.rows, strict=True)) for b in blocks]
    A, W, V = _schur_parts(layout, eliminate, slots, block, g.dtype)
    shift = _scaling(_diagonal(blocks, layout.size, g.dtype), damping) + (1 - free)
    x = _schur_solve(layout, eliminate, A, W, V, shift, g)
    return x, jnp.all(jnp.isfinite(x)), jnp.int32(0)


def _block_jacobi(blocks, layout: _Layout, g, damping, free):
    """`(scaling, inverses)`: the damping `scaling` (size,) of the damped system
    `J^T J + diag(scaling)`, and per variable group the (n, d, d) inverses of its damped
    diagonal blocks."""
    diagonal_blocks = _diagonal_blocks(blocks, layout, g.dtype)
    diagonal = jnp.concatenate(
        [jnp.diagonal(diagonal_blocks[n], axis1=1, axis2=2).reshape(-1) for n in layout.names]
    )
    scaling = _scaling(diagonal, damping) + (1 - free)
    damped = layout.split(scaling)
    inverses = {
        name: jnp.linalg.inv(diagonal_blocks[name] + jax.vmap(jnp.diag)(damped[name]))
        for name in layout.names
    }
    return scaling, inverses


def _apply_blocks(inverses: Sequence[jax.Array], x: jax.Array) -> jax.Array:
    """The block-diagonal matrix of the (n, d, d) `inverses`, in order, times x."""
    out, start = [], 0
    for M in inverses:
        n, d, _ = M.shape
        out.append(jnp.einsum("nde,ne->nd", M, x[start : start + n * d].reshape(n, d)).ravel())
        start += n * d
    return jnp.concatenate(out)


def _conjugate_gradients(product, precondition, b, tolerance, max_iterations):
    """`(x, iterations)`: preconditioned conjugate gradients for `product(x) = b`, stopped at a
    residual of `tolerance |b|`."""
    b_norm = jnp.sqrt(jnp.dot(b, b))
    z = precondition(b)
    init = (jnp.zeros_like(b), b, z, z, jnp.dot(b, z), jnp.int32(0))

    def cond(c):
        _, r, _, _, _, k = c
        return (k < max_iterations) & (jnp.sqrt(jnp.dot(r, r)) > tolerance * b_norm)

    def body(c):
        x, r, z, p, rz, k = c
        Ap = product(p)
        alpha = rz / jnp.dot(p, Ap)
        x = x + alpha * p
        r = r - alpha * Ap
        z = precondition(r)
        rz_new = jnp.dot(r, z)
        p = z + (rz_new / rz) * p
        return x, r, z, p, rz_new, k + 1

    x, _, _, _, _, k = jax.lax.while_loop(cond, body, init)
    return x, k


def _solve_pcg(blocks, layout, g, damping, free, tolerance, max_iterations):
    """The damped system by conjugate gradients, matrix-free, with a block-Jacobi
    preconditioner (the inverse of each variable's damped diagonal block)."""
    scaling, inverses = _block_jacobi(blocks, layout, g, damping, free)
    x, k = _conjugate_gradients(
        lambda x: _normal_product(blocks, x) + scaling * x,
        lambda r: _apply_blocks([inverses[n] for n in layout.names], r),
        -g,
        tolerance,
        max_iterations,
    )
    return x, jnp.all(jnp.isfinite(x)), k


def _solve_schur_pcg(blocks, layout, g, damping, free, eliminate, tolerance, max_iterations):
    """The damped system with group `eliminate` eliminated, the reduced system solved by
    conjugate gradients without forming it (the implicit Schur complement; Agarwal et al.
    2010, "Bundle adjustment in the large", sec. 4): with H the damped system,
    `S x = (H [x, 0])_c - (H [0, V^-1 (H [x, 0])_p])_c`, two products with `J^T J` per
    iteration, preconditioned by the inverses of the kept variables' damped diagonal blocks."""
    scaling, inverses = _block_jacobi(blocks, layout, g, damping, free)
    start = layout.offset(eliminate)
    count, d = layout.shape(eliminate)
    stop = start + count * d

    def H(x):
        return _normal_product(blocks, x) + scaling * x

    def full(x_c, x_p):
        return jnp.concatenate([x_c[:start], x_p, x_c[start:]])

    def parts(x):
        return jnp.concatenate([x[:start], x[stop:]]), x[start:stop]

    def V_inv(y):
        return _apply_blocks([inverses[eliminate]], y)

    zero_c, zero_p = (
        jnp.zeros((layout.size - (stop - start),), g.dtype),
        jnp.zeros_like(g[start:stop]),
    )

    def product(x_c):
        y_c, y_p = parts(H(full(x_c, zero_p)))
        return y_c - parts(H(full(zero_c, V_inv(y_p))))[0]

    g_c, g_p = parts(g)
    kept = [inverses[n] for n in layout.names if n != eliminate]
    b = parts(H(full(zero_c, V_inv(g_p))))[0] - g_c
    x_c, k = _conjugate_gradients(
        product, lambda r: _apply_blocks(kept, r), b, tolerance, max_iterations
    )
    x_p = V_inv(-g_p - parts(H(full(x_c, zero_p)))[1])
    x = full(x_c, x_p)
    return x, jnp.all(jnp.isfinite(x)), k


# ----------------------------------------------------------------------------------------------
# The nonlinear iteration: Levenberg-Marquardt or Powell's dogleg


@dataclasses.dataclass(frozen=True)
class _Options:
    method: str
    linear_solver: str
    max_iterations: int
    step_tolerance: float
    cost_tolerance: float
    gradient_tolerance: float
    initial_damping: float
    linear_tolerance: float
    max_linear_iterations: int
    pattern: _sparse.Shape | None
    adjoint: _sparse.Shape | None
    eliminate: str | None
    kinds: tuple[tuple[str, str], ...] = ()  # the declared kinds, (name, kind) pairs


@dataclasses.dataclass(frozen=True)
class _State:
    """The state between iterations.

    Attributes:
      values, blocks, cost, g: the best variables, their linearisation, cost and gradient.
      trial: the candidate variables the next iteration evaluates.
      predicted: the decrease of the cost that the model predicts for the candidate.
      step_size: `|step|` from the best variables to the candidate.
      damping: LM: the Marquardt damping that produced the candidate.
      growth: LM: the factor of the damping's next increase (Nielsen's nu: 2 after an
        accepted step, doubled by each rejected one).
      radius: dogleg: the trust region's radius, in the norm `|D step|`, `D^2 = diag(J^T J)`.
      scaled_step: dogleg: `|D step|` of the candidate's step.
      newton: dogleg: the Gauss-Newton step from the best variables (kept while steps from
        them are rejected, so that a rejection costs no factorisation).
      iteration, status, history, linear_iterations: as in `Result`.
    """

    values: dict[str, jax.Array]
    blocks: tuple[_Block, ...]
    cost: jax.Array
    g: jax.Array
    trial: dict[str, jax.Array]
    predicted: jax.Array
    step_size: jax.Array
    damping: jax.Array
    growth: jax.Array
    radius: jax.Array
    scaled_step: jax.Array
    newton: jax.Array
    iteration: jax.Array
    status: jax.Array
    history: jax.Array
    linear_iterations: jax.Array


jax.tree_util.register_dataclass(
    _State,
    data_fields=[f.name for f in dataclasses.fields(_State)],
    meta_fields=[],
)


@functools.partial(jax.jit, static_argnums=1)
def _linearise(factors, layout, values, free):
    """The factors' Jacobian blocks, the cost and the gradient at `values`. A jit, so that
    `_solve`'s two uses (the loop state's shapes, the loop body) trace it once: JAX caches the
    trace, and XLA inlines it."""
    blocks, cost = [], 0.0
    for f in factors:
        block, c = _linearise_group(f, layout, values, free)
        blocks.append(block)
        cost = cost + c
    dtype = blocks[0].J.dtype
    return tuple(blocks), jnp.asarray(cost, dtype), _gradient(blocks, layout.size, dtype)


def _move(layout: _Layout, values, x: jax.Array):
    steps = layout.split(x)
    return {
        name: jax.vmap(functools.partial(_retract, kind))(values[name], steps[name])
        for name, kind in zip(layout.names, layout.kinds, strict=True)
    }


def _where(condition: jax.Array, a, b):
    return jax.tree_util.tree_map(lambda x, y: jnp.where(condition, x, y), a, b)


def _damped_step(blocks, layout, g, damping, free, index, options: _Options):
    """`(x, solved, cg_iterations)`: `(J^T J + damping diag(J^T J)) x = -g`."""
    if options.eliminate is not None:  # "schur" or "schur_pcg"
        if options.linear_solver == "schur":
            return _solve_schur(blocks, layout, g, damping, free, options.eliminate)
        return _solve_schur_pcg(
            blocks,
            layout,
            g,
            damping,
            free,
            options.eliminate,
            options.linear_tolerance,
            options.max_linear_iterations,
        )
    if options.pattern is not None:
        return _solve_cholesky(blocks, g, damping, free, index, options.pattern)
    return _solve_pcg(
        blocks,
        layout,
        g,
        damping,
        free,
        options.linear_tolerance,
        options.max_linear_iterations,
    )


def _lm_step(state: _State, accept, gain, blocks, g, layout, free, index, options):
    """Levenberg-Marquardt: the damping adapted by the gain ratio (Nielsen 1999), then the
    damped step from the best variables."""
    first = state.iteration == 0
    damping = jnp.where(
        first,
        state.damping,
        jnp.where(
            accept,
            state.damping * jnp.maximum(1 / 3, 1 - (2 * gain - 1) ** 3),
            state.damping * state.growth,
        ),
    )
    growth = jnp.where(accept, 2.0, 2 * state.growth).astype(state.growth.dtype)
    x, solved, k = _damped_step(blocks, layout, g, damping, free, index, options)
    stuck = damping > 1 / jnp.finfo(g.dtype).eps
    return x, solved, k, {"damping": damping, "growth": growth}, stuck


def _dogleg_step(state: _State, accept, gain, blocks, g, layout, free, index, options):
    """Powell's dogleg in the norm `|D x|`, `D^2 = diag(J^T J)` (Nocedal and Wright 2006,
    alg. 4.1 and sec. 4.1; the scaling as in Ceres' Jacobi scaling): the radius shrinks to a
    quarter of the step after a poor gain (below 1/4) and grows to twice it after a good one
    (above 3/4); the first radius is infinite (the Gauss-Newton step). The Gauss-Newton step
    is solved only after an accepted step."""
    first = state.iteration == 0
    radius = jnp.where(
        first,
        jnp.inf,
        jnp.where(
            gain < 0.25,
            0.25 * state.scaled_step,
            jnp.where(gain > 0.75, jnp.maximum(state.radius, 2 * state.scaled_step), state.radius),
        ),
    )
    # Regularised by a Marquardt damping of sqrt(eps) so that a problem without a prior
    # (a singular J^T J along its gauge freedom) still factorises.
    regularise = jnp.asarray(jnp.finfo(g.dtype).eps ** 0.5, g.dtype)
    newton, solved, k = jax.lax.cond(
        accept,
        lambda: _damped_step(blocks, layout, g, regularise, free, index, options),
        lambda: (state.newton, jnp.array(True), jnp.int32(0)),
    )
    d2 = _scaling(_diagonal(blocks, g.shape[0], g.dtype), jnp.asarray(1, g.dtype)) + (1 - free)
    q = g / d2  # D^-2 g
    gq = jnp.dot(g, q)  # |D^-1 g|^2
    curvature = sum(jnp.sum(jnp.einsum("mrd,md->mr", b.J, q[b.columns]) ** 2) for b in blocks)
    t = gq / jnp.where(curvature > 0, curvature, 1.0)
    cauchy = -t * q  # the model's minimum along the scaled steepest descent
    cauchy_norm = t * jnp.sqrt(gq)
    newton_norm = jnp.sqrt(jnp.dot(d2 * newton, newton))
    # Between the two: |D (cauchy + tau (newton - cauchy))| = radius.
    v = newton - cauchy
    uv, vv = jnp.dot(d2 * cauchy, v), jnp.dot(d2 * v, v)
    room = jnp.maximum(jnp.where(jnp.isfinite(radius), radius, 0.0) ** 2 - cauchy_norm**2, 0.0)
    tau = (-uv + jnp.sqrt(uv**2 + vv * room)) / jnp.where(vv > 0, vv, 1.0)
    along = -(radius / jnp.where(gq > 0, jnp.sqrt(gq), 1.0)) * q
    x = jnp.where(
        newton_norm <= radius,
        newton,
        jnp.where(cauchy_norm >= radius, along, cauchy + tau * v),
    )
    scaled_step = jnp.sqrt(jnp.dot(d2 * x, x))
    memory = {"radius": radius, "scaled_step": scaled_step, "newton": newton}
    return x, solved, k, memory, jnp.array(False)


def _diagonal(blocks: Sequence[_Block], size: int, dtype) -> jax.Array:
    """The diagonal of `J^T J`."""
    out = jnp.zeros((size,), dtype)
    for b in blocks:
        out = out.at[b.columns].add(jnp.sum(b.J * b.J, axis=1))
    return out


def _iterate(state: _State, factors, layout: _Layout, free, index, options: _Options) -> _State:
    """One iteration: the candidate linearised (its cost, Jacobians and gradient in one pass),
    accepted if its cost is lower (the first, the start, if finite), the next step (LM's or
    the dogleg's) from the best variables, and the stopping tests."""
    blocks, cost, g = _linearise(factors, layout, state.trial, free)
    first = state.iteration == 0
    decrease = state.cost - cost
    accept = jnp.isfinite(cost) & (first | (decrease > 0))
    gain = decrease / jnp.where(state.predicted > 0, state.predicted, 1.0)
    values = _where(accept, state.trial, state.values)
    blocks = _where(accept, blocks, state.blocks)
    best_cost = cast(jax.Array, jnp.where(accept, cost, state.cost))
    g = cast(jax.Array, jnp.where(accept, g, state.g))
    step = _lm_step if options.method == "lm" else _dogleg_step
    x, solved, k, memory, stuck = step(state, accept, gain, blocks, g, layout, free, index, options)
    iteration = state.iteration + 1
    step_size = jnp.sqrt(jnp.dot(x, x))
    scale = jnp.sqrt(sum(jnp.sum(v * v) for v in values.values()))
    step_tolerance = options.step_tolerance * (1 + scale)
    small_gradient = jnp.max(jnp.abs(g)) <= options.gradient_tolerance * (1 + best_cost)
    small_decrease = accept & ~first & (decrease <= options.cost_tolerance * state.cost)
    # A rejected step this small, or a proposed one: the minimum is closer than that.
    small_step = (~first & (state.step_size <= step_tolerance)) | (
        solved & (step_size <= step_tolerance)
    )
    status = _status(
        invalid=~jnp.isfinite(best_cost),
        small_gradient=small_gradient,
        small_decrease=small_decrease,
        small_step=small_step | stuck | ~solved,
        at_limit=iteration >= options.max_iterations,
    )
    return dataclasses.replace(
        state,
        values=values,
        blocks=blocks,
        cost=best_cost,
        g=g,
        trial=_move(layout, values, x),
        predicted=_model_decrease(blocks, g, x),
        step_size=step_size,
        iteration=iteration,
        status=status,
        history=state.history.at[state.iteration].set(best_cost),
        linear_iterations=state.linear_iterations + k,
        **memory,
    )


@functools.partial(FastCompileJit, options=FAST_COMPILE_OPTIONS, static_argnames=("options",))
def _solve(values, factors, fixed, index, options: _Options) -> Result:
    layout = _layout(values, options.kinds)
    free = _free(layout, fixed, values)
    dtype = free.dtype
    # Shapes of the linearisation, for the loop state (the first iteration evaluates the start).
    shapes = jax.eval_shape(lambda v: _linearise(factors, layout, v, free), values)
    blocks, _, g = jax.tree_util.tree_map(lambda a: jnp.zeros(a.shape, a.dtype), shapes)
    zero = jnp.zeros((), dtype)
    state = _State(
        values=dict(values),
        blocks=blocks,
        cost=jnp.asarray(jnp.inf, dtype),
        g=g,
        trial=dict(values),
        predicted=zero,
        step_size=jnp.asarray(jnp.inf, dtype),
        damping=jnp.asarray(options.initial_damping, dtype),
        growth=jnp.asarray(2, dtype),
        radius=jnp.asarray(jnp.inf, dtype),
        scaled_step=zero,
        newton=jnp.zeros_like(g),
        iteration=jnp.int32(0),
        status=jnp.int32(_RUNNING),
        history=jnp.full((options.max_iterations,), jnp.nan, dtype),
        linear_iterations=jnp.int32(0),
    )
    state = jax.lax.while_loop(
        lambda s: s.status == _RUNNING,
        lambda s: _iterate(s, factors, layout, free, index, options),
        state,
    )
    return Result(
        values=state.values,
        cost=state.cost,
        iterations=state.iteration,
        cost_history=state.history,
        ok=_ok(state.status),
        status=state.status,
        gradient_norm=jnp.max(jnp.abs(state.g)),
        linear_iterations=state.linear_iterations,
    )


# ----------------------------------------------------------------------------------------------
# Gradients of the optimum


def _group_cost(f: Factor, values) -> jax.Array:
    """`sum_k rho(|U_k r_k|^2) / 2` of one factor group, from its residual function."""
    args = [values[n][i] for n, i in zip(f.variables, f.indices, strict=True)]
    r = jax.vmap(f.residual)(*args, f.data)
    if f.sqrt_information is not None:
        r = jnp.einsum("mij,mj->mi", f.sqrt_information, r)
    return 0.5 * jnp.sum(_robust(jnp.sum(r * r, axis=-1), f.loss, f.loss_scale)[0])


def _hessian_blocks(f: Factor, layout: _Layout, values, free) -> jax.Array:
    """(m, D, D) the exact Hessian of each factor's cost `rho(|U r|^2) / 2` in the tangent
    spaces of its variables, rows and columns of fixed variables zeroed."""
    args = [values[n][i] for n, i in zip(f.variables, f.indices, strict=True)]
    kinds = [layout.kinds[layout.names.index(n)] for n in f.variables]
    dims = [layout.dims[layout.names.index(n)] for n in f.variables]
    cuts = np.cumsum(dims)[:-1].tolist()
    U = f.sqrt_information

    def one(xs, data, U_k):
        def cost(delta):
            moved = [
                _retract(kind, x, d)
                for kind, x, d in zip(kinds, xs, jnp.split(delta, cuts), strict=True)
            ]
            r = f.residual(*moved, data)
            r = r if U_k is None else U_k @ r
            return 0.5 * _robust(jnp.sum(r * r), f.loss, f.loss_scale)[0]

        # Forward over forward: compiles faster than jax.hessian's forward over reverse.
        return jax.jacfwd(jax.jacfwd(cost))(jnp.zeros((sum(dims),), xs[0].dtype))

    H = jax.vmap(one)(args, f.data, U)
    mask = free[_columns(f, layout)]
    return H * mask[:, :, None] * mask[:, None, :]


def _implicit_value(optimum, factors, fixed, index, options: _Options):
    """The optimum, as a function of the factors by implicit differentiation: at a minimum the
    tangent gradient `g(x, theta)` vanishes, so `dx = -H^-1 (dg/dtheta) dtheta` with H the
    exact Hessian in the tangent spaces (its blocks by autodiff, factorised by the sparse
    Cholesky, or with `eliminate=` by the dense Schur complement), and a cotangent `b` of the
    optimum gives `-d(lambda . g)/dtheta`, `H lambda = b` (the adjoint method; the start does
    not move a minimum)."""
    return optimum


def _implicit_fwd(optimum, factors, fixed, index, options):
    return optimum, (optimum, factors, fixed, index)


def _implicit_bwd(options: _Options, saved, cotangent):
    optimum, factors, fixed, index = saved
    layout = _layout(optimum, options.kinds)
    free = _free(layout, fixed, optimum)
    zero = jnp.zeros((layout.size,), free.dtype)
    _, pull = jax.vjp(lambda d: _move(layout, optimum, d), zero)
    (b,) = pull(cotangent)
    if options.eliminate is not None:
        # The exact Hessian has the Gauss-Newton one's structure: the same elimination.
        if not _schur_fits(layout, options.eliminate):
            raise ValueError(
                "gradients of a solve with eliminate= factorise the reduced system of the "
                f"exact Hessian densely, which exceeds {_SCHUR_LIMIT:.0e} entries here"
            )
        blocks = [_hessian_blocks(f, layout, optimum, free) for f in factors]
        columns = [_slices(layout, f.variables) for f in factors]
        A, W, V = _schur_parts(
            layout,
            options.eliminate,
            [list(zip(f.variables, f.indices, strict=True)) for f in factors],
            lambda k, a, c: blocks[k][:, columns[k][a], columns[k][c]],
            b.dtype,
        )
        lam = _schur_solve(layout, options.eliminate, A, W, V, 1 - free, -(b * free))
    else:
        shape = options.adjoint
        if shape is None:
            raise ValueError(
                "gradients of lsq.solve factorise the Hessian with the sparse Cholesky, whose "
                "pattern comes from the factors' indices: they must be concrete, not traced"
            )
        blocks = [_hessian_blocks(f, layout, optimum, free) for f in factors]
        buffer = _sparse.assemble(shape, index, blocks)
        buffer = buffer.at[index["diagonal"]].add(1 - free, mode="promise_in_bounds")
        lam = _sparse.solve(shape, index, _sparse.factorise(shape, index, buffer), b * free)

    def pairing(fs):
        # lambda . g = the cost's derivative along lambda: one forward-mode pass of the cost.
        def along(t):
            moved = _move(layout, optimum, t * lam)
            return sum(_group_cost(f, moved) for f in fs)

        return -jax.jvp(along, (jnp.zeros((), lam.dtype),), (jnp.ones((), lam.dtype),))[1]

    return None, jax.grad(pairing, allow_int=True)(factors), None, None


_implicit = jax.custom_vjp(_implicit_value, nondiff_argnums=(4,))
_implicit.defvjp(_implicit_fwd, _implicit_bwd)


def _schur_sizes(layout: _Layout, eliminate: str) -> tuple[int, int]:
    """`(reduced, eliminated)` unknowns when group `eliminate` is eliminated."""
    count, d = layout.shape(eliminate)
    return layout.size - count * d, count * d


def _schur_fits(layout: _Layout, eliminate: str) -> bool:
    """Whether the dense reduced system and its coupling take at most `_SCHUR_LIMIT` entries."""
    reduced, eliminated = _schur_sizes(layout, eliminate)
    return reduced * (reduced + eliminated) <= _SCHUR_LIMIT


def _check_eliminate(
    eliminate: str | None, linear_solver: str, layout: _Layout, factors: Sequence[Factor]
) -> str:
    """The Schur solver for `eliminate` ("schur" or "schur_pcg"; "auto" takes "schur" while
    its dense systems fit), or ValueError unless the group can be eliminated."""
    if eliminate not in layout.names:
        raise ValueError(
            f"linear_solver={linear_solver!r} needs eliminate= one of {list(layout.names)}, got "
            f"{eliminate!r}"
        )
    for k, f in enumerate(factors):
        if f.variables.count(eliminate) > 1:
            raise ValueError(
                f"factors[{k}] reads {f.variables.count(eliminate)} variables of "
                f"{eliminate!r}: the Schur complement eliminates only a group whose variables "
                "no factor reads together"
            )
    reduced, eliminated = _schur_sizes(layout, eliminate)
    fits = _schur_fits(layout, eliminate)
    if linear_solver == "schur" and not fits:
        raise ValueError(
            f"linear_solver='schur' holds the reduced system ({reduced} unknowns) and its "
            f"coupling to the {eliminated} eliminated ones densely: {reduced} x "
            f"{reduced + eliminated} entries exceed {_SCHUR_LIMIT:.0e}; use 'schur_pcg'"
        )
    if linear_solver == "auto":
        return "schur" if fits else "schur_pcg"
    return linear_solver


def _check_read(factors: Sequence[Factor], fixed: Mapping[str, jax.Array]) -> None:
    """Raises ValueError for a free variable that no factor reads (it has no optimum), where
    the indices and the fixed masks are concrete."""
    if not all(_concrete(i) for f in factors for i in f.indices):
        return
    for name, m in fixed.items():
        if not _concrete(m):
            continue
        read = np.zeros(m.shape, bool)
        for f in factors:
            for group, i in zip(f.variables, f.indices, strict=True):
                if group == name:
                    read[np.asarray(i)] = True
        unread = ~read & ~np.asarray(m)
        if unread.any():
            raise ValueError(
                f"values[{name!r}][{int(np.argmax(unread))}] is read by no factor and not fixed "
                f"({int(unread.sum())} such rows): it has no optimum; fix it or drop it"
            )


def _components(count: int, pairs: np.ndarray) -> np.ndarray:
    """(count,) the smallest member of each node's connected component under the edges
    `pairs` (E, 2): hooking each edge's larger root under its smaller, then pointer jumping,
    until no edge joins two roots (a few rounds for the graphs of pose graphs and bundle
    adjustment)."""
    parent = np.arange(count)
    while True:
        a, b = parent[pairs[:, 0]], parent[pairs[:, 1]]
        joined = a != b
        if not joined.any():
            return parent
        np.minimum.at(parent, np.maximum(a, b)[joined], np.minimum(a, b)[joined])
        while True:
            jumped = parent[parent]
            if np.array_equal(jumped, parent):
                break
            parent = jumped


def _check_anchored(
    factors: Sequence[Factor], fixed: Mapping[str, jax.Array], layout: _Layout
) -> None:
    """Raises ValueError where the factors split the free variables into unconnected parts and
    one of them has neither a prior (a factor reading one free variable) nor a factor reading a
    fixed variable: its placement relative to the other parts is not determined. One
    connected part without either keeps the start's gauge (the damping holds it) and passes."""
    if not all(_concrete(i) for f in factors for i in f.indices) or not all(
        _concrete(m) for m in fixed.values()
    ):
        return
    first = dict(zip(layout.names, np.cumsum([0, *layout.counts[:-1]]).tolist(), strict=True))
    free = np.concatenate([~np.asarray(fixed[n]) for n in layout.names])
    pairs, anchors = [], []
    for f in factors:
        rows = np.stack(
            [
                first[g] + np.asarray(i, np.int64)
                for g, i in zip(f.variables, f.indices, strict=True)
            ],
            axis=-1,
        )
        read = free[rows]
        # A factor ties its free variables together (a star from the first free one); one that
        # reads a single free variable, or a fixed one besides, anchors them.
        hub = rows[np.arange(len(rows)), np.argmax(read, axis=-1)]
        for a in range(rows.shape[1]):
            pairs.append(np.stack([hub, rows[:, a]], -1)[read[:, a]])
        anchors.append(hub[read.any(-1) & ((read.sum(-1) == 1) | ~read.all(-1))])
    root = _components(len(free), np.concatenate(pairs))
    parts = np.unique(root[free])
    if len(parts) < 2:
        return
    loose = np.setdiff1d(parts, root[np.concatenate(anchors)])
    if loose.size:
        k = int(loose[0])
        name = next(n for n in reversed(layout.names) if first[n] <= k)
        raise ValueError(
            f"the factors split the free variables into {len(parts)} unconnected parts, and "
            f"{loose.size} of them (one holds values[{name!r}][{k - first[name]}]) have neither a "
            "prior nor a factor reading a fixed variable: their placement relative to the rest "
            "is not determined; add a prior or fix a variable in each part"
        )


def _free(layout: _Layout, fixed, values) -> jax.Array:
    """(size,) one for each free unknown, zero for the fixed ones."""
    return jnp.concatenate(
        [
            jnp.repeat(~fixed[n], d).astype(values[n].dtype)
            for n, d in zip(layout.names, layout.dims, strict=True)
        ]
    )


def solve(
    values: Mapping[str, ArrayLike],
    factors: Sequence[Factor],
    *,
    fixed: Mapping[str, ArrayLike] | None = None,
    kinds: Mapping[str, str] | None = None,
    method: str = "lm",
    linear_solver: str = "auto",
    eliminate: str | None = None,
    max_iterations: int = 100,
    step_tolerance: float = 1e-10,
    cost_tolerance: float = 1e-12,
    gradient_tolerance: float = 1e-10,
    initial_damping: float = 1e-4,
    linear_tolerance: float = 1e-10,
    max_linear_iterations: int = 1000,
) -> Result:
    """Minimises `1/2 sum_k rho(|r_k|^2_{Omega_k})` over the variables (Levenberg-Marquardt or
    Powell's dogleg).

    Args:
      values: `{name: array}` initial variables: (n, 4, 4) rigid frames (SE(3), moved by
        `T @ exp(d)`), (n, 3, 3) rotations (SO(3), `R @ exp(d)`) or (n, d) vectors, unless
        `kinds` says otherwise.
      factors: factor groups (`factor`, `between`, `prior`) reading these variables.
      fixed: `{name: (n,) bool}` variables held constant (default none).
      kinds: `{name: kind}` for groups whose shape does not say their kind: "se2" (n, 3, 3)
        planar frames, "so2" (n, 2, 2), "sim3" (n, 4, 4) similarities, or any of "se3", "so3",
        "euclidean" (`KINDS`); each moves by its right retraction `x @ exp(d)`.
      method: "lm" (Levenberg-Marquardt: Marquardt's damping `damping diag(J^T J)`, adapted
        by the gain ratio; every iteration solves a damped system) or "dogleg" (Powell's
        dogleg trust region in the norm `|diag(J^T J)^(1/2) step|`, starting from the
        Gauss-Newton step; a rejected step costs no new factorisation).
      linear_solver: "cholesky" (sparse supernodal Cholesky factorisation of the damped
        system after a fill-reducing ordering of the variables, nested dissection or, on
        small problems where it gives cheaper fronts, minimum degree, analysed on the host
        once per call; exact), "pcg" (conjugate gradients with a block-Jacobi preconditioner,
        matrix-free) or "auto" (cholesky while its fronts take at most 1e8 entries and the
        factors' indices are concrete, pcg otherwise), or, with the variables of group
        `eliminate` eliminated first (bundle adjustment's points), "schur" (the reduced
        system formed and factorised densely; at most 1e8 entries in it and its coupling to
        them) or "schur_pcg" (the reduced system solved by conjugate gradients without
        forming it; memory linear in the observations, iterations bounded by
        `max_linear_iterations`). Gradients of the optimum solve their adjoint system with
        the sparse Cholesky, or with `eliminate=` by the dense Schur complement of the exact
        Hessian.
      eliminate: for "schur" / "schur_pcg", the variable group to eliminate (no factor may
        read two of its variables); "auto" with `eliminate` given is "schur" while it fits
        its limit, "schur_pcg" beyond.
      max_iterations: the most iterations (accepted and rejected steps).
      step_tolerance: stop when `|step| <= step_tolerance (1 + |x|)`.
      cost_tolerance: stop when an accepted step decreases the cost by at most
        `cost_tolerance * cost`.
      gradient_tolerance: stop when the largest gradient entry is at most
        `gradient_tolerance (1 + cost)`.
      initial_damping: the first Marquardt damping.
      linear_tolerance: conjugate gradients ("pcg", "schur_pcg") stop at a residual of
        `linear_tolerance` times their right-hand side's norm.
      max_linear_iterations: the most conjugate-gradient iterations per step.

    Returns:
      A `Result` (status codes of `pose.Status`). `jax.grad` through `Result.values` is
      implicit differentiation at the optimum (the exact Hessian in the tangent spaces,
      factorised by the sparse Cholesky; the factors' indices must be concrete): gradients
      with respect to the factors' measurements, data, information matrices and loss scales,
      zero with respect to the start. They assume the solve converged to a minimum (`ok`).

    Raises:
      ValueError: for a factor reading an unknown variable group or rows out of range, a free
        variable no factor reads, free variables split into unconnected parts of which one
        has neither a prior nor a factor reading a fixed variable (a single connected part
        without either keeps the start's gauge), bad shapes, or an unknown linear solver.
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if linear_solver not in LINEAR_SOLVERS:
        raise ValueError(f"linear_solver must be one of {LINEAR_SOLVERS}, got {linear_solver!r}")
    if not factors:
        raise ValueError("factors must not be empty")
    arrays = {name: jnp.asarray(v) for name, v in values.items()}
    for name in kinds or {}:
        if name not in arrays:
            raise ValueError(f"kinds names {name!r}, which is not among values {sorted(arrays)}")
    declared = tuple(sorted((kinds or {}).items()))
    layout = _layout(arrays, declared)
    for f in factors:
        for name, i in zip(f.variables, f.indices, strict=True):
            if name not in arrays:
                raise ValueError(
                    f"a factor reads {name!r}, which is not among values {sorted(arrays)}"
                )
            n = arrays[name].shape[0]
            if _concrete(i) and i.size and (int(np.min(i)) < 0 or int(np.max(i)) >= n):
                raise ValueError(f"a factor reads rows of {name!r} outside [0, {n})")
    mask = {}
    for name, v in arrays.items():
        m = (
            jnp.zeros((v.shape[0],), bool)
            if not fixed or name not in fixed
            else jnp.asarray(fixed[name])
        )
        if m.shape != (v.shape[0],) or m.dtype != bool:
            raise ValueError(
                f"fixed[{name!r}] must be a ({v.shape[0]},) bool array, got {m.dtype}{m.shape}"
            )
        mask[name] = m
    for f in factors:
        expected = _RESIDUAL_KINDS.get(f.residual)
        for name in f.variables:
            kind = layout.kinds[layout.names.index(name)]
            if expected is not None and kind != expected:
                hint = f"; declare it with kinds={{{name!r}: 'se2'}}" if expected == "se2" else ""
                raise ValueError(
                    f"a {expected.upper()} between or prior factor reads {name!r}, whose kind is "
                    f"{kind!r}{hint}"
                )
    _check_read(factors, mask)
    _check_anchored(factors, mask, layout)
    schur = ("schur", "schur_pcg")
    if eliminate is not None and linear_solver not in ("auto", *schur):
        raise ValueError(
            f"eliminate= is for linear_solver='schur' or 'schur_pcg', not {linear_solver!r}"
        )
    if eliminate is not None or linear_solver in schur:
        linear_solver = _check_eliminate(eliminate, linear_solver, layout, factors)
    concrete = all(_concrete(i) for f in factors for i in f.indices)
    if linear_solver == "cholesky" and not concrete:
        raise ValueError(
            "linear_solver='cholesky' analyses the sparsity from the factors' indices, which must "
            "be concrete (NumPy arrays, or constants inside your jit), not traced"
        )
    # The pattern serves the cholesky solver and the gradients (which factorise the Hessian);
    # the Schur solvers need neither (their gradients eliminate as their steps do).
    try:
        pattern = _pattern(layout, factors) if concrete and linear_solver not in schur else None
    except OverflowError:
        if linear_solver == "cholesky":
            raise
        pattern = None  # too large to factorise: "auto" takes pcg (and gradients are refused)
    if linear_solver == "auto":
        fits = pattern is not None and pattern.shape.buffer <= _FRONT_LIMIT
        linear_solver = "cholesky" if fits else "pcg"
    options = _Options(
        method=method,
        linear_solver=linear_solver,
        max_iterations=max_iterations,
        step_tolerance=step_tolerance,
        cost_tolerance=cost_tolerance,
        gradient_tolerance=gradient_tolerance,
        initial_damping=initial_damping,
        linear_tolerance=linear_tolerance,
        max_linear_iterations=max_linear_iterations,
        pattern=pattern.shape if pattern is not None and linear_solver == "cholesky" else None,
        adjoint=None if pattern is None else pattern.shape,
        eliminate=eliminate,
        kinds=declared,
    )
    index = None if pattern is None else pattern.index
    factors = tuple(factors)
    result = _solve(
        jax.lax.stop_gradient(arrays), jax.lax.stop_gradient(factors), mask, index, options
    )
    return dataclasses.replace(
        result, values=_implicit(result.values, factors, mask, index, options)
    )
