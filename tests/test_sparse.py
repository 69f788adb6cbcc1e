"""The sparse Cholesky factorisation (`jaxframes._sparse`) against dense NumPy / JAX solves."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxframes import _sparse


def _problem(seed: int, n: int, extra: int, widths=(1, 3, 6)):
    """A random block pattern: a chain, `extra` random links, a three-variable group with a
    repeated variable, an isolated variable and a second component; dense A and its blocks."""
    rng = np.random.default_rng(seed)
    width = rng.choice(widths, size=n)
    half = n // 2  # variables [half, n - 1) form a second component; n - 1 is isolated
    links = [(i, i + 1) for i in range(half - 1)] + [(i, i + 1) for i in range(half, n - 2)]
    for _ in range(extra):
        lo, hi = (0, half) if rng.random() < 0.5 else (half, n - 1)
        links.append(tuple(rng.choice(np.arange(lo, hi), 2, replace=False)))
    links = np.array(links)
    groups, group_widths = [], []
    for a in np.unique(width):
        for b in np.unique(width):
            sel = (width[links[:, 0]] == a) & (width[links[:, 1]] == b)
            if sel.any():
                groups.append(links[sel])
                group_widths.append((int(a), int(b)))
    for a in np.unique(width):
        groups.append(np.flatnonzero(width == a)[:, None])
        group_widths.append((int(a),))
    # A factor reading variables 0, 2 and 0 again (its blocks at (0, 0) sum).
    groups.append(np.array([[0, 2, 0]]))
    group_widths.append((int(width[0]), int(width[2]), int(width[0])))
    start = np.concatenate([[0], np.cumsum(width)[:-1]])
    size = int(width.sum())
    A = np.zeros((size, size))
    blocks = []
    for g, w in zip(groups, group_widths, strict=True):
        D = sum(w)
        J = rng.normal(size=(len(g), D + 1, D))
        B = np.einsum("mrd,mre->mde", J, J)
        blocks.append(B)
        for k in range(len(g)):
            cols = np.concatenate([start[v] + np.arange(wi) for v, wi in zip(g[k], w, strict=True)])
            np.add.at(A, np.ix_(cols, cols), B[k])
    A += 0.5 * np.eye(size)
    return width, groups, group_widths, blocks, A


def _solve(pattern, blocks, rhs, shift):
    buffer = _sparse.assemble(pattern.shape, pattern.index, blocks)
    buffer = buffer.at[pattern.index["diagonal"]].add(shift)
    factor = _sparse.factorise(pattern.shape, pattern.index, buffer)
    return _sparse.solve(pattern.shape, pattern.index, factor, rhs)


@pytest.fixture(scope="module")
def problem():
    width, groups, group_widths, blocks, A = _problem(0, 120, 90)
    return _sparse.analyse(width, groups, group_widths), blocks, A


@pytest.mark.float64("compares with a float64 dense solve to 1e-12")
def test_solve_matches_dense(problem):
    pattern, blocks, A = problem
    rhs = np.random.default_rng(1).normal(size=A.shape[0])
    x = jax.jit(lambda b, r: _solve(pattern, b, r, 0.5))(blocks, rhs)
    np.testing.assert_allclose(x, np.linalg.solve(A, rhs), rtol=0, atol=1e-12 * np.abs(x).max())


@pytest.mark.float64("compares with a float64 dense solve to 1e-12")
def test_windows_of_the_common_width():
    """Widths 3 and 6: the Schur complements are added in windows of 3 entries."""
    width, groups, group_widths, blocks, A = _problem(6, 60, 40, widths=(3, 6))
    pattern = _sparse.analyse(width, groups, group_widths)
    assert pattern.shape.window == 3
    rhs = np.random.default_rng(7).normal(size=A.shape[0])
    x = jax.jit(lambda b, r: _solve(pattern, b, r, 0.5))(blocks, rhs)
    np.testing.assert_allclose(x, np.linalg.solve(A, rhs), rtol=0, atol=1e-12 * np.abs(x).max())


def test_float32_and_vmap(problem):
    """Batches of matrices with one pattern under vmap, float32 within its precision."""
    pattern, blocks, A = problem
    rng = np.random.default_rng(2)
    rhs = rng.normal(size=(3, A.shape[0])).astype(np.float32)
    shift = np.array([0.5, 1.0, 2.0], np.float32)
    blocks32 = [b.astype(np.float32) for b in blocks]
    x = jax.jit(jax.vmap(lambda r, s: _solve(pattern, blocks32, r, s)))(rhs, shift)
    assert x.dtype == jnp.float32
    base = A - 0.5 * np.eye(A.shape[0])
    for k in range(3):
        ref = np.linalg.solve(base + shift[k] * np.eye(A.shape[0]), rhs[k].astype(np.float64))
        np.testing.assert_allclose(x[k], ref, rtol=0, atol=1e-4 * np.abs(ref).max())


@pytest.mark.float64("compares with a float64 dense solve to 1e-9")
def test_gradient_equals_the_dense_solves():
    width, groups, group_widths, blocks, A = _problem(4, 24, 12)
    pattern = _sparse.analyse(width, groups, group_widths)
    base = A - 0.5 * np.eye(A.shape[0])
    rhs = np.random.default_rng(5).normal(size=A.shape[0])

    def loss(s, r):
        return jnp.sum(jnp.sin(_solve(pattern, blocks, r, s)))

    def dense_loss(s, r):
        return jnp.sum(jnp.sin(jnp.linalg.solve(base + s * jnp.eye(len(r), dtype=r.dtype), r)))

    got = jax.jit(jax.grad(loss, argnums=(0, 1)))(1.0, rhs)
    ref = jax.jit(jax.grad(dense_loss, argnums=(0, 1)))(1.0, rhs)
    for a, b in zip(got, ref, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9 * np.abs(b).max())


def test_analysis_of_a_grid():
    """On a 2D grid, nested dissection factors with far less fill than the natural (banded)
    order, every variable and unknown is placed once, and each front's updates land in its
    parent."""
    side = 24
    ids = np.arange(side * side).reshape(side, side)
    links = np.concatenate(
        [
            np.stack([ids[:, :-1].ravel(), ids[:, 1:].ravel()], 1),
            np.stack([ids[:-1].ravel(), ids[1:].ravel()], 1),
        ]
    )
    pattern = _sparse.analyse(np.full(side * side, 6), [links], [(6, 6)])
    assert sorted(pattern.order.tolist()) == list(range(side * side))
    # Each unknown has a place of its own in the solves' vector, in its batch's slice.
    position = pattern.index["position"].astype(np.int64)
    assert len(np.unique(position)) == 6 * side * side
    padded = sum(fronts * k for fronts, k, _, _ in pattern.shape.levels)
    assert position.min() >= 0 and position.max() < padded
    # The natural order's factor is a band of `side` variables: (side * 6)^2 per variable row.
    banded = side * side * 6 * (6 * side)
    assert pattern.factor_entries < 0.75 * banded
    buffer = pattern.shape.buffer
    for level in pattern.index["levels"]:
        update = level["update"].astype(np.int64)
        assert np.all((update <= buffer) & (update >= 0))


@pytest.mark.float64("compares with a float64 dense solve to 1e-12")
def test_a_chain_with_loop_closures_is_cut_between_its_numbers():
    """Odometry k -> k + 1 and loop closures k - 10 -> k at every fifth k: every level set of
    a breadth-first search spreads along the chain, while the cut between poses 49 and 50 is
    crossed by three edges, whose upper ends (50 and 55) separate the graph. Nested dissection
    down to pieces of 16 poses pads the fronts to several times the flops of larger pieces
    ordered by minimum degree, and the analysis keeps the cheapest order; the solve stays
    exact."""
    n = 100
    links = np.array([(k, k + 1) for k in range(n - 1)] + [(k - 10, k) for k in range(10, n, 5)])
    width = np.full(n, 6)
    neighbours = _sparse._neighbours(n, [links, np.array([[0]])])
    dissected = _sparse._nested_dissection(neighbours, 16)
    assert sorted(dissected[-2:].tolist()) == [50, 55]  # eliminated last: the separator
    plans = [
        _sparse._Fronts.of(neighbours, _sparse._nested_dissection(neighbours, leaf), width)
        for leaf in (16, 64, n)
    ]
    chosen = min(plans, key=lambda p: p.cost)
    pattern = _sparse.analyse(width, [links, np.array([[0]])], [(6, 6), (6,)])
    np.testing.assert_array_equal(pattern.order, chosen.order)
    assert chosen.flops < 0.5 * plans[0].flops
    rng = np.random.default_rng(8)
    J = rng.normal(size=(len(links), 7, 12))
    blocks = [np.einsum("mrd,mre->mde", J, J), np.eye(6)[None]]
    A = np.zeros((6 * n, 6 * n))
    for (i, j), B in zip(links, blocks[0], strict=True):
        cols = np.concatenate([6 * i + np.arange(6), 6 * j + np.arange(6)])
        A[np.ix_(cols, cols)] += B
    A[:6, :6] += np.eye(6)
    rhs = rng.normal(size=6 * n)
    x = jax.jit(lambda b, r: _solve(pattern, b, r, 0.5))(blocks, rhs)
    ref = np.linalg.solve(A + 0.5 * np.eye(6 * n), rhs)
    np.testing.assert_allclose(x, ref, rtol=0, atol=1e-12 * np.abs(ref).max())


def test_errors_in_a_singular_matrix_show_as_nan():
    """A matrix that is not positive definite gives a NaN solution, not a wrong finite one."""
    width, groups, group_widths, blocks, A = _problem(3, 30, 10)
    pattern = _sparse.analyse(width, groups, group_widths)
    rhs = np.ones(A.shape[0])
    x = jax.jit(lambda b: _solve(pattern, b, rhs, 0.0))([-b for b in blocks])
    assert not np.all(np.isfinite(x))
