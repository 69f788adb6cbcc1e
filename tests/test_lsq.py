"""`jaxframes.lsq`: factors, their Jacobians and the Levenberg-Marquardt solver, against GTSAM's
optimiser on its own data files, SciPy's `least_squares` and exact synthetic solutions."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _samples import rigid_frames
from scipy.optimize import least_squares, minimize
from scipy.spatial.transform import Rotation

import jaxframes as jf
from jaxframes import lsq

SOLVERS = ("cholesky", "pcg")


def _graph(rng, n=12, extra=10, noise=0.05):
    """A random pose graph: a chain plus loop closures, measurements from true poses moved by
    noise; returns (true poses, edges, measurements, information)."""
    T = np.asarray(rigid_frames(rng, n))
    edges = [(k, k + 1) for k in range(n - 1)]
    while len(edges) < n - 1 + extra:
        a, b = sorted(rng.choice(n, 2, replace=False).tolist())
        if b != a + 1:
            edges.append((a, b))
    edges = np.array(edges)
    Z = np.linalg.inv(T[edges[:, 0]]) @ T[edges[:, 1]]
    if noise:
        Z = Z @ np.asarray(jf.se3.exp(jnp.asarray(noise * rng.normal(size=(len(edges), 6)))))
    A = rng.normal(size=(len(edges), 6, 6))
    information = np.einsum("mij,mkj->mik", A, A) + 6 * np.eye(6)
    return T, edges, Z, information


def _skew(w):
    return np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])


def _exp_numpy(xi):
    """SE(3) exp of a twist (v, omega): SciPy's rotation and `t = Jl(omega) v` in NumPy."""
    w, v = xi[3:], xi[:3]
    t2 = w @ w
    W = _skew(w)
    if t2 < 1e-12:
        Jl = np.eye(3) + W / 2 + W @ W / 6
    else:
        t = np.sqrt(t2)
        Jl = np.eye(3) + (1 - np.cos(t)) / t2 * W + (t - np.sin(t)) / (t2 * t) * W @ W
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(w).as_matrix()
    T[:3, 3] = Jl @ v
    return T


def _log_numpy(T):
    """SE(3) log (v, omega): SciPy's rotation vector and `v = Jl(omega)^-1 t` in NumPy."""
    w = Rotation.from_matrix(T[:3, :3]).as_rotvec()
    t2 = w @ w
    W = _skew(w)
    if t2 < 1e-12:
        c = 1 / 12
    else:
        t = np.sqrt(t2)
        c = 1 / t2 - (1 + np.cos(t)) / (2 * t * np.sin(t))
    return np.concatenate([(np.eye(3) - W / 2 + c * W @ W) @ T[:3, 3], w])


# ----------------------------------------------------------------------------------------------
# Factors


def _central_differences(residual, poses, h=1e-6):
    """(r, 6 k) Jacobian of `residual(*poses)` in the right perturbations of the poses, by
    central differences in float64 NumPy (SciPy's rotations)."""
    columns = []
    for a in range(len(poses)):
        for k in range(6):
            d = np.zeros(6)
            d[k] = h
            plus = [P @ _exp_numpy(d) if b == a else P for b, P in enumerate(poses)]
            minus = [P @ _exp_numpy(-d) if b == a else P for b, P in enumerate(poses)]
            columns.append((residual(*plus) - residual(*minus)) / (2 * h))
    return np.stack(columns, axis=-1)


@pytest.mark.parametrize("dtype", (np.float32, np.float64))
def test_between_and_prior_jacobians_equal_finite_differences(dtype):
    """The analytic residuals and Jacobians of the between and prior factors against NumPy
    (SciPy's rotation vectors) and central differences, at generic poses and at relative
    rotations of 0 and near pi and a huge relative translation."""
    from jaxframes import _lsq

    rng = np.random.default_rng(0)
    T_i = np.asarray(rigid_frames(rng, 4))
    E = np.stack([np.eye(4)] * 4)
    E[1, :3, :3] = Rotation.from_rotvec([0.0, np.pi - 1e-3, 0.0]).as_matrix()
    E[2, :3, 3] = [1e3, -2e3, 5e2]
    E[3] = _exp_numpy(np.array([0.3, -0.2, 0.1, 0.5, -0.4, 0.9]))
    T_j = np.stack([T_i[k] @ _exp_numpy(rng.normal(size=6)) for k in range(4)])
    Z = np.linalg.inv(T_i) @ T_j @ np.linalg.inv(E)  # so that Z^-1 T_i^-1 T_j = E

    def between(A, B, Z_):
        return _log_numpy(np.linalg.inv(Z_) @ np.linalg.inv(A) @ B)

    def prior(A, Z_):
        return _log_numpy(np.linalg.inv(Z_) @ A)

    args = [jnp.asarray(x, dtype) for x in (T_i, T_j, Z)]
    r, J = jax.jit(jax.vmap(_lsq._between_linearise))(*args)
    e_p, J_p = jax.jit(jax.vmap(_lsq._prior_linearise))(args[0], args[2])
    assert J.dtype == dtype and J_p.dtype == dtype
    tol = 2e-3 if dtype == np.float32 else 1e-7
    for k in range(4):
        scale = 1 + np.abs(E[k, :3, 3]).max()
        np.testing.assert_allclose(r[k], between(T_i[k], T_j[k], Z[k]), atol=tol * scale)
        expected = _central_differences(lambda A, B: between(A, B, Z[k]), [T_i[k], T_j[k]])
        np.testing.assert_allclose(J[k], expected, atol=tol * scale)
        np.testing.assert_allclose(e_p[k], prior(T_i[k], Z[k]), atol=tol * scale)
        expected = _central_differences(lambda A: prior(A, Z[k]), [T_i[k]])
        np.testing.assert_allclose(J_p[k], expected, atol=tol * scale)


def test_factor_rejects_bad_input():
    eye = np.stack([np.eye(4)] * 3)
    with pytest.raises(ValueError, match="one array per variable"):
        lsq.factor(lambda a, b, d: a[0, :3] - b[0, :3], ("p", "p"), (np.arange(3),))
    with pytest.raises(ValueError, match="1-d integer array"):
        lsq.between("p", np.zeros(3), np.arange(3), eye)
    with pytest.raises(ValueError, match="the same length"):
        lsq.between("p", np.arange(2), np.arange(3), eye)
    with pytest.raises(ValueError, match=r"measurements must have shape \(m, 4, 4\)"):
        lsq.between("p", np.arange(3), np.arange(3), eye[:, :3])
    with pytest.raises(ValueError, match="leading axis of 3"):
        lsq.between("p", np.arange(3), np.arange(3), eye[:2])
    bad = np.stack([np.eye(6)] * 3)
    bad[1, 2, 2] = -1.0
    with pytest.raises(ValueError, match=r"information\[1\] is not symmetric positive definite"):
        lsq.between("p", np.arange(3), np.arange(3), eye, bad)
    with pytest.raises(ValueError, match=r"information must have shape \(3, r, r\)"):
        lsq.between("p", np.arange(3), np.arange(3), eye, np.eye(6))
    with pytest.raises(ValueError, match="loss must be one of"):
        lsq.between("p", np.arange(3), np.arange(3), eye, loss="tukey")


def test_solve_rejects_bad_input():
    rng = np.random.default_rng(1)
    T, edges, Z, info = _graph(rng, n=4, extra=1)
    f = lsq.between("poses", edges[:, 0], edges[:, 1], Z, info)
    with pytest.raises(ValueError, match="'poses', which is not among values"):
        lsq.solve({"frames": T}, [f])
    with pytest.raises(ValueError, match=r"outside \[0, 3\)"):
        lsq.solve({"poses": T[:3]}, [f])
    with pytest.raises(ValueError, match=r"must have shape \(n, 4, 4\)"):
        lsq.solve({"poses": T[:, :3]}, [f])
    with pytest.raises(ValueError, match=r"fixed\['poses'\] must be a \(4,\) bool array"):
        lsq.solve({"poses": T}, [f], fixed={"poses": np.zeros(4)})
    with pytest.raises(ValueError, match="linear_solver must be one of"):
        lsq.solve({"poses": T}, [f], linear_solver="qr")
    with pytest.raises(ValueError, match="method must be one of"):
        lsq.solve({"poses": T}, [f], method="gauss-newton")
    with pytest.raises(ValueError, match="factors must not be empty"):
        lsq.solve({"poses": T}, [])
    # A pose no edge reaches (a vertex without edges) has no optimum unless it is fixed.
    alone = np.concatenate([T, T[:1]])
    with pytest.raises(ValueError, match=r"values\['poses'\]\[4\] is read by no factor"):
        lsq.solve({"poses": alone}, [f])
    with pytest.raises(ValueError, match=r"values\['points'\]\[0\] is read by no factor"):
        lsq.solve({"poses": T, "points": np.zeros((2, 3))}, [f])


def test_solve_rejects_disconnected_graph_without_anchor():
    """Two graphs in one problem with nothing tying them together: where one has neither a
    prior nor a fixed pose, its placement relative to the other is not determined."""
    rng = np.random.default_rng(11)
    T, edges, Z, info = _graph(rng, n=5, extra=2)
    both = np.concatenate([T, T])
    twice = np.concatenate([edges, edges + 5])
    f = lsq.between(
        "poses", twice[:, 0], twice[:, 1], np.concatenate([Z, Z]), np.concatenate([info, info])
    )
    prior_0 = lsq.prior("poses", np.array([0]), T[:1], np.eye(6)[None])
    match = r"2 unconnected parts, and 1 of them \(one holds values\['poses'\]\[5\]\)"
    with pytest.raises(ValueError, match=r"2 unconnected parts, and 2 of them"):
        lsq.solve({"poses": both}, [f])
    with pytest.raises(ValueError, match=match):
        lsq.solve({"poses": both}, [f, prior_0])
    fixed = np.zeros(10, bool)
    fixed[0] = True
    with pytest.raises(ValueError, match=match):
        lsq.solve({"poses": both}, [f], fixed={"poses": fixed})
    # Anchored in each part (a prior in one, a fixed pose in the other): both solved as apart.
    fixed[5] = True
    result = lsq.solve({"poses": both}, [f, prior_0], fixed={"poses": fixed})
    alone = lsq.solve(
        {"poses": T},
        [lsq.between("poses", edges[:, 0], edges[:, 1], Z, info)],
        fixed={"poses": fixed[:5]},
    )
    assert bool(result.ok) and bool(alone.ok)
    np.testing.assert_allclose(result.values["poses"][5:], alone.values["poses"], atol=1e-9)
    # One connected graph without a prior keeps its gauge where it starts (not an error).
    assert bool(
        lsq.solve({"poses": T}, [lsq.between("poses", edges[:, 0], edges[:, 1], Z, info)]).ok
    )


def test_chain_odometry():
    rng = np.random.default_rng(2)
    T, edges, Z, _ = _graph(rng, n=6, extra=3, noise=0.0)
    chained = lsq.chain_odometry(edges, Z, 6)
    assert chained.dtype == np.float64
    np.testing.assert_allclose(chained, np.linalg.inv(T[0]) @ T, atol=1e-12)
    with pytest.raises(ValueError, match="no odometry edge 2 -> 3"):
        lsq.chain_odometry(edges[edges[:, 0] != 2], Z[edges[:, 0] != 2], 6)


# ----------------------------------------------------------------------------------------------
# Solving


@pytest.mark.parametrize("method, solver", [("lm", "pcg"), ("dogleg", "cholesky")])
def test_noise_free_graph_is_solved_exactly(method, solver):
    """Consistent measurements: the optimum is the truth (pose 0 fixed), cost 0."""
    rng = np.random.default_rng(3)
    T, edges, Z, info = _graph(rng, noise=0.0)
    start = T @ np.asarray(jf.se3.exp(jnp.asarray(0.2 * rng.normal(size=(len(T), 6)))))
    start[0] = T[0]
    fixed = np.zeros(len(T), bool)
    fixed[0] = True
    result = lsq.solve(
        {"poses": start},
        [lsq.between("poses", edges[:, 0], edges[:, 1], Z, info)],
        fixed={"poses": fixed},
        method=method,
        linear_solver=solver,
    )
    assert bool(result.ok), int(result.status)
    np.testing.assert_allclose(result.values["poses"], T, atol=1e-9)
    np.testing.assert_array_equal(result.values["poses"][0], T[0])  # fixed: bit for bit
    assert float(result.cost) < 1e-18


def _robust_numpy(s, loss, c):
    if loss == "l2":
        return s
    if loss == "huber":
        return np.where(s <= c * c, s, 2 * c * np.sqrt(s) - c * c)
    return c * c * np.log1p(s / (c * c))


@pytest.mark.parametrize("loss", ("l2", "huber", "cauchy"))
def test_optimum_equals_scipy(loss):
    """A noisy graph with an outlier edge, pose 0 fixed, the poses parametrised as `P exp(d)`
    in NumPy and SciPy. Least squares: the same optimum as SciPy's `least_squares` (trust
    region reflective) from the same start. Robust losses (applied to each factor's whitened
    squared norm, which `least_squares` cannot express: it applies its loss per residual
    entry): SciPy's BFGS on the NumPy cost, started at our optimum, finds nothing lower and
    does not move away (a local minimum by an independent method)."""
    rng = np.random.default_rng(4)
    T, edges, Z, info = _graph(rng, n=6, extra=4, noise=0.1)
    Z[3] = Z[3] @ _exp_numpy(np.array([2.0, -1.0, 0.5, 0.8, 0.2, -0.4]))  # an outlier
    U = np.swapaxes(np.linalg.cholesky(info), -1, -2)
    c = 1.5
    fixed = np.zeros(len(T), bool)
    fixed[0] = True
    factors = [lsq.between("poses", edges[:, 0], edges[:, 1], Z, info, loss=loss, loss_scale=c)]

    def poses(base, x):
        d = np.concatenate([np.zeros(6), x]).reshape(-1, 6)
        return np.stack([base[k] @ _exp_numpy(d[k]) for k in range(len(base))])

    def residuals(base, x):
        P = poses(base, x)
        E = np.linalg.inv(Z) @ np.linalg.inv(P[edges[:, 0]]) @ P[edges[:, 1]]
        return np.stack([U[k] @ _log_numpy(E[k]) for k in range(len(E))])

    x0 = np.zeros(6 * (len(T) - 1))
    for solver in {"l2": SOLVERS, "huber": ("pcg",), "cauchy": ("cholesky",)}[loss]:
        result = lsq.solve({"poses": T}, factors, fixed={"poses": fixed}, linear_solver=solver)
        assert bool(result.ok), (solver, int(result.status))
        ours = np.asarray(result.values["poses"])
        if loss == "l2":
            reference = least_squares(
                lambda x: residuals(T, x).ravel(), x0, xtol=1e-15, ftol=1e-15, gtol=1e-12
            )
            np.testing.assert_allclose(float(result.cost), reference.cost, rtol=1e-9)
            np.testing.assert_allclose(ours, poses(T, reference.x), atol=1e-7)
            continue

        def cost(x):
            return 0.5 * np.sum(_robust_numpy(np.sum(residuals(ours, x) ** 2, axis=-1), loss, c))

        np.testing.assert_allclose(float(result.cost), cost(x0), rtol=1e-12)
        assert float(result.cost) < 0.5 * cost(-x0 - 0.05)  # a real decrease from nearby
        again = minimize(cost, x0, method="BFGS", options={"gtol": 1e-10})
        assert again.fun >= float(result.cost) * (1 - 1e-10)
        assert np.max(np.abs(again.x)) < 1e-5


def test_user_factor_on_euclidean_and_se3_variables():
    """A user-written factor by autodiff: one pose and landmarks observed as 3D points in the
    body frame, against SciPy's `least_squares` on the same problem."""
    rng = np.random.default_rng(5)
    T_true = np.asarray(rigid_frames(rng, 1))
    X = rng.normal(size=(30, 3)) * 3
    observed = (np.linalg.inv(T_true[0]) @ np.c_[X, np.ones(30)].T).T[:, :3]
    observed += 0.01 * rng.normal(size=observed.shape)
    anchors = X[:4] + 0.001 * rng.normal(size=(4, 3))

    def seen(T, p, z):
        return jf.apply(jf.invert_rigid(T), p) - z

    def anchored(p, a):
        return p - a

    factors = [
        lsq.factor(seen, ("pose", "points"), (np.zeros(30, int), np.arange(30)), observed),
        lsq.factor(
            anchored, ("points",), (np.arange(4),), anchors, np.tile(100 * np.eye(3), (4, 1, 1))
        ),
    ]
    start = {"pose": np.eye(4)[None], "points": X + 0.3 * rng.normal(size=X.shape)}
    result = lsq.solve(start, factors)
    assert bool(result.ok), int(result.status)

    def residuals(x):
        P = np.eye(4) @ _exp_numpy(x[:6])
        p = x[6:].reshape(-1, 3)
        r1 = (np.linalg.inv(P) @ np.c_[p, np.ones(30)].T).T[:, :3] - observed
        return np.concatenate([r1.ravel(), 10 * (p[:4] - anchors).ravel()])

    reference = least_squares(
        residuals,
        np.concatenate([np.zeros(6), start["points"].ravel()]),
        xtol=1e-15,
        ftol=1e-15,
        gtol=1e-15,
    )
    np.testing.assert_allclose(float(result.cost), reference.cost, rtol=1e-9)
    np.testing.assert_allclose(result.values["points"], reference.x[6:].reshape(-1, 3), atol=1e-7)


def test_status_for_iteration_limit_and_bad_values():
    # The structure of the noise-free test's graph: the same compiled solve.
    T, edges, Z, info = _graph(np.random.default_rng(3))
    f = lsq.between("poses", edges[:, 0], edges[:, 1], Z, info)
    fixed = {"poses": np.arange(len(T)) == 0}
    short = lsq.solve({"poses": T}, [f], fixed=fixed, max_iterations=1)
    assert int(short.status) == int(jf.pose.Status.MAX_ITERATIONS) and not bool(short.ok)
    assert np.isfinite(short.cost_history[0])
    Z_nan = Z.copy()
    Z_nan[1, 0, 3] = np.nan
    bad = lsq.solve(
        {"poses": T}, [lsq.between("poses", edges[:, 0], edges[:, 1], Z_nan, info)], fixed=fixed
    )
    assert int(bad.status) == int(jf.pose.Status.INVALID_INPUT) and not bool(bad.ok)


def test_batch_of_graphs_under_vmap():
    """Problems of one structure in one vmapped call: each stops at its own iteration (its
    history ends there while the others go on) and reaches the cost of the problem solved
    alone to 1e-12. The batched and unbatched programs round differently, and a step is
    accepted only if the cost decreases, so near the optimum round-off decides whether a step
    is taken: iteration counts are not compared, and the poses only to 1e-6 (this graph's
    cost is flat to round-off within about 1e-7 of its minimum)."""
    rng = np.random.default_rng(3)
    T, edges, Z, info = _graph(rng)  # the noise-free test's structure
    noise = jf.se3.exp(jnp.asarray(0.05 * rng.normal(size=(4, len(edges), 6))))
    Z_batch = np.asarray(Z[None] @ np.asarray(noise))
    fixed = {"poses": np.arange(len(T)) == 0}

    def run(Z_):
        f = lsq.between("poses", edges[:, 0], edges[:, 1], Z_, info)
        return lsq.solve({"poses": T}, [f], fixed=fixed, method="dogleg", linear_solver="cholesky")

    together = jax.vmap(run)(Z_batch)
    assert together.values["poses"].shape == (4, *T.shape)
    iterations = np.asarray(together.iterations)
    assert len(set(iterations.tolist())) > 1  # some problems stop while others go on
    for k in range(4):
        history = np.asarray(together.cost_history[k])
        assert np.all(np.isfinite(history[: iterations[k]]))
        assert np.all(np.isnan(history[iterations[k] :]))
        alone = run(Z_batch[k])
        assert bool(alone.ok) and bool(together.ok[k])
        np.testing.assert_allclose(
            together.values["poses"][k], alone.values["poses"], rtol=0, atol=1e-6
        )
        np.testing.assert_allclose(together.cost[k], alone.cost, rtol=1e-12)


def test_jit_and_float32():
    """Inside a user's jit; float32 poses give float32 results near the float64 optimum."""
    T, edges, Z, info = _graph(np.random.default_rng(3))
    fixed = {"poses": np.arange(len(T)) == 0}

    def run(T_, Z_):
        f = lsq.between("poses", edges[:, 0], edges[:, 1], Z_, info.astype(T_.dtype))
        return lsq.solve({"poses": T_}, [f], fixed=fixed)

    r64 = jax.jit(run)(jnp.asarray(T), jnp.asarray(Z))
    r32 = run(jnp.asarray(T, jnp.float32), jnp.asarray(Z, jnp.float32))
    assert r32.values["poses"].dtype == jnp.float32 and bool(r32.ok)
    np.testing.assert_allclose(float(r32.cost), float(r64.cost), rtol=1e-3)
    np.testing.assert_allclose(r32.values["poses"], r64.values["poses"], atol=2e-3)


# ----------------------------------------------------------------------------------------------
# Against GTSAM


def _gtsam_problem(gtsam, name):
    """GTSAM's own reading of one of its data files, as jaxframes inputs: poses (vertex or
    chained odometry), edges as rows, measurements and information in (v, omega) order, and
    GTSAM's graph with a prior on the first pose."""
    graph, initial = gtsam.readG2o(gtsam.findExampleDataFile(name), True)
    edges, Z, info = [], [], []
    swap = np.zeros((6, 6))
    swap[:3, 3:] = swap[3:, :3] = np.eye(3)
    for k in range(graph.size()):
        f = graph.at(k)
        a, b = f.keys()
        edges.append((a, b))
        Z.append(f.measured().matrix())
        R = f.noiseModel().R()
        info.append(swap @ (R.T @ R) @ swap)
    edges, Z, info = np.array(edges), np.array(Z), np.array(info)
    keys = sorted(initial.keys())
    if keys:
        index = {k: i for i, k in enumerate(keys)}
        T0 = np.array([initial.atPose3(k).matrix() for k in keys])
        rows = np.vectorize(index.get)(edges)
    else:
        keys, rows = list(range(edges.max() + 1)), edges
        T0 = lsq.chain_odometry(rows, Z, len(keys))
        for k in keys:
            initial.insert(k, gtsam.Pose3(T0[k]))
    prior_info = 1e4 * np.eye(6)
    graph.add(
        gtsam.PriorFactorPose3(
            keys[0], gtsam.Pose3(T0[0]), gtsam.noiseModel.Gaussian.Information(prior_info)
        )
    )
    factors = [
        lsq.between("poses", rows[:, 0], rows[:, 1], Z, info),
        lsq.prior("poses", np.array([0]), T0[:1], prior_info[None]),
    ]
    return graph, initial, keys, T0, factors


@pytest.mark.parametrize(
    "name, method, solver",
    [
        ("pose3example.txt", "lm", "cholesky"),
        ("pose3example-grid.txt", "dogleg", "cholesky"),
    ],
)
def test_pose_graph_optimum_equals_gtsam(name, method, solver):
    """GTSAM's data files: the poses jaxframes returns, evaluated by GTSAM's own `graph.error`,
    within 1e-9 relative of GTSAM's Levenberg-Marquardt optimum, and our cost equals it."""
    gtsam = pytest.importorskip("gtsam")
    graph, initial, keys, T0, factors = _gtsam_problem(gtsam, name)
    params = gtsam.LevenbergMarquardtParams()
    params.setRelativeErrorTol(1e-14)
    params.setAbsoluteErrorTol(1e-14)
    params.setMaxIterations(500)
    best = graph.error(gtsam.LevenbergMarquardtOptimizer(graph, initial, params).optimize())
    result = lsq.solve({"poses": T0}, factors, method=method, linear_solver=solver)
    assert bool(result.ok), int(result.status)
    ours = gtsam.Values()
    for k, T in zip(keys, np.asarray(result.values["poses"]), strict=True):
        ours.insert(k, gtsam.Pose3(T))
    assert graph.error(ours) == pytest.approx(best, rel=1e-9)
    assert float(result.cost) == pytest.approx(graph.error(ours), rel=1e-12)


@pytest.mark.parametrize("name", ["w100.graph", "pose2example.txt"])
def test_planar_pose_graph_optimum_equals_gtsam(name):
    """SE(2) variables (`kinds={"poses": "se2"}`) and planar between factors on GTSAM's 2D
    files, read by `io`: GTSAM's `graph.error` of our poses within 1e-9 relative of its
    Levenberg-Marquardt optimum, and our cost equals it."""
    gtsam = pytest.importorskip("gtsam")
    path = gtsam.findExampleDataFile(name)
    if name.endswith(".graph"):
        g = jf.io.read_toro2d(path)
        graph, initial = gtsam.load2D(path, noiseFormat=gtsam.NoiseFormat.NoiseFormatTORO)
    else:
        g = jf.io.read_g2o(path)
        graph, initial = gtsam.readG2o(path, False)
    prior_info = 1e6 * np.eye(3)
    key = int(g.ids[0])
    graph.add(
        gtsam.PriorFactorPose2(
            key, initial.atPose2(key), gtsam.noiseModel.Gaussian.Information(prior_info)
        )
    )
    params = gtsam.LevenbergMarquardtParams()
    params.setRelativeErrorTol(1e-14)
    params.setAbsoluteErrorTol(1e-14)
    params.setMaxIterations(500)
    best = graph.error(gtsam.LevenbergMarquardtOptimizer(graph, initial, params).optimize())
    factors = [
        lsq.between("poses", g.edges[:, 0], g.edges[:, 1], g.measurements, g.information),
        lsq.prior("poses", np.array([0]), g.poses[:1], prior_info[None]),
    ]
    result = lsq.solve({"poses": g.poses}, factors, kinds={"poses": "se2"})
    assert bool(result.ok), int(result.status)
    ours = gtsam.Values()
    for k, T in zip(g.ids, np.asarray(result.values["poses"]), strict=True):
        ours.insert(int(k), gtsam.Pose2(T[0, 2], T[1, 2], np.arctan2(T[1, 0], T[0, 0])))
    assert graph.error(ours) == pytest.approx(best, rel=1e-9)
    assert float(result.cost) == pytest.approx(graph.error(ours), rel=1e-12)


def test_sim3_variables_with_a_user_factor_equal_umeyama():
    """A Sim(3) variable (`kinds={"S": "sim3"}`) fitted to point pairs by a user factor lands
    on the closed-form similarity of `pose.align(..., with_scale=True)`."""
    rng = np.random.default_rng(11)
    src = rng.normal(size=(40, 3))
    S_true = np.asarray(jf.sim3.exp(np.array([1.0, -2.0, 0.5, 0.4, -0.3, 0.8, np.log(2.5)])))
    dst = np.asarray(jf.apply(S_true, src)) + 0.01 * rng.normal(size=src.shape)

    def residual(S, pair):
        return jf.apply(S, pair[:3]) - pair[3:]

    f = lsq.factor(residual, ("S",), (np.zeros(40, np.int64),), np.hstack([src, dst]))
    result = lsq.solve({"S": np.eye(4)[None]}, [f], kinds={"S": "sim3"})
    assert bool(result.ok), int(result.status)
    expected, _ = jf.pose.align(src, dst, with_scale=True)
    np.testing.assert_allclose(np.asarray(result.values["S"][0]), np.asarray(expected), atol=1e-9)


def test_declared_kinds_are_checked():
    rng = np.random.default_rng(12)
    poses = np.asarray(jf.se2.exp(rng.normal(size=(3, 3))))
    Z = np.linalg.inv(poses[:-1]) @ poses[1:]
    factors = [
        lsq.between("poses", np.arange(2), np.arange(1, 3), Z),
        lsq.prior("poses", np.array([0]), poses[:1]),
    ]
    # (n, 3, 3) reads as SO(3) unless declared: the planar factors refuse it.
    with pytest.raises(
        ValueError,
        match=r"SE2 between or prior factor reads 'poses', whose kind "
        r"is 'so3'; declare it with kinds=\{'poses': 'se2'\}",
    ):
        lsq.solve({"poses": poses}, factors)
    with pytest.raises(ValueError, match="unknown kind 'se4'"):
        lsq.solve({"poses": poses}, factors, kinds={"poses": "se4"})
    with pytest.raises(
        ValueError,
        match=r"values\['poses'\] of kind 'sim3' must have shape "
        r"\(n, 4, 4\), got \(3, 3, 3\)",
    ):
        lsq.solve({"poses": poses}, factors, kinds={"poses": "sim3"})
    with pytest.raises(ValueError, match="kinds names 'other'"):
        lsq.solve({"poses": poses}, factors, kinds={"other": "se2"})
    with pytest.raises(
        ValueError, match=r"measurements must have shape \(m, 4, 4\) or \(m, 3, 3\)"
    ):
        lsq.between("poses", np.arange(2), np.arange(1, 3), np.zeros((2, 2, 2)))
    result = lsq.solve({"poses": poses}, factors, kinds={"poses": "se2"})
    np.testing.assert_allclose(np.asarray(result.values["poses"]), poses, atol=1e-12)
