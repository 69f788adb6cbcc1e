"""Each XLA CPU formulation of `jaxframes._xla_cpu` against its plain `jnp` twin, and the
kernel count of `pose.refine`'s single-problem program.

The twins are those named in the helpers' docstrings. Values are compared bit for bit where the
formulation computes the same operations (selects, reshapes, slices), and to rounding where XLA
orders the additions differently (a variadic reduction, LAPACK against another factorisation);
gradients likewise, in float32 and float64. The kernel count notices when a JAX or XLA upgrade
undoes the work of these formulations.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _samples import assert_close, rigid_frames
from scipy.linalg import expm

import jaxframes as jf
from jaxframes import _frames, _pose, _xla_cpu
from jaxframes._matrix import eye_like

DTYPES = (np.float32, np.float64)


def _rounding(dtype) -> float:
    return 64 * float(np.finfo(dtype).eps)


def _grads_equal(f, g, args, exact=True, rtol=0.0):
    """`jax.grad` of the scalar functions f and g at args (a tuple), compared, each jitted as
    it runs in use (and faster than op by op)."""
    ours = jax.jit(jax.grad(f, argnums=tuple(range(len(args)))))(*args)
    theirs = jax.jit(jax.grad(g, argnums=tuple(range(len(args)))))(*args)
    for a, b in zip(jax.tree_util.tree_leaves(ours), jax.tree_util.tree_leaves(theirs)):
        if exact:
            np.testing.assert_array_equal(a, b)
        else:
            scale = float(np.max(np.abs(b))) + 1.0
            np.testing.assert_allclose(a, b, rtol=0, atol=rtol * scale)


# ----------------------------------------------------------------------------------------------
# Stacks by select


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("batch", [(), (5,), (2, 3)])
@pytest.mark.parametrize("count", [1, 2, 4, 12])
def test_stack_by_select_equals_jnp_stack(dtype, batch, count):
    rng = np.random.default_rng(count)
    entries = [jnp.asarray(rng.normal(size=batch), dtype) for _ in range(count)]
    entries[0] = entries[0].at[...].set(np.nan)  # NaN stays in its own position
    stack = jax.jit(_xla_cpu.stack_by_select)(entries)
    np.testing.assert_array_equal(stack, jnp.stack(entries, axis=-1))
    assert stack.dtype == dtype
    weights = jnp.asarray(rng.normal(size=batch + (count,)), dtype)

    def loss(stack, xs):
        return jnp.sum(jnp.nan_to_num(stack(xs)) * weights)

    _grads_equal(
        lambda xs: loss(_xla_cpu.stack_by_select, xs),
        lambda xs: loss(lambda v: jnp.stack(v, axis=-1), xs),
        (entries,),
    )


@pytest.mark.parametrize("dtype", DTYPES)
def test_stack_then_divide_equals_divide_then_stack(dtype):
    rng = np.random.default_rng(1)
    numerators = [jnp.asarray(rng.normal(size=(7, 3)), dtype) for _ in range(4)]
    denominators = [jnp.asarray(rng.normal(size=(7, 3)), dtype) for _ in range(4)]
    denominators[2] = denominators[2].at[0, 0].set(0.0)  # inf and NaN where they belong
    numerators[2] = numerators[2].at[0, 1].set(0.0)
    denominators[2] = denominators[2].at[0, 1].set(0.0)
    ours = jax.jit(_xla_cpu.stack_then_divide)(numerators, denominators)
    np.testing.assert_array_equal(ours, _frames._divide_then_stack(numerators, denominators))
    weights = jnp.asarray(rng.normal(size=(7, 3, 4)), dtype)
    _grads_equal(
        lambda n, d: jnp.sum(jnp.nan_to_num(_xla_cpu.stack_then_divide(n, d)) * weights),
        lambda n, d: jnp.sum(jnp.nan_to_num(_frames._divide_then_stack(n, d)) * weights),
        ([x + 0 for x in numerators[:2]] * 2, [x + 2 for x in denominators[:2]] * 2),
    )


# ----------------------------------------------------------------------------------------------
# The optimisation barrier and the element-wise and


@pytest.mark.parametrize("dtype", DTYPES)
def test_materialize_is_the_identity(dtype):
    rng = np.random.default_rng(2)
    x = jnp.asarray(rng.normal(size=(6, 4, 5)), dtype)
    tree = {"a": x, "b": (x[0], x[1] * 2)}
    out = jax.jit(_xla_cpu.materialize)(tree)
    for a, b in zip(jax.tree_util.tree_leaves(out), jax.tree_util.tree_leaves(tree)):
        np.testing.assert_array_equal(a, b)
    weights = jnp.asarray(rng.normal(size=(6, 4, 5)), dtype)
    _grads_equal(
        lambda y: jnp.sum(jnp.sin(_xla_cpu.materialize(y * y)) * weights),
        lambda y: jnp.sum(jnp.sin(y * y) * weights),
        (x,),
    )


@pytest.mark.parametrize("dtype", DTYPES)
def test_fast_compile_jit_equals_jax_jit(dtype):
    # The installed XLA knows the option (a release that drops it leaves the plain jit).
    for options in (_xla_cpu.FAST_COMPILE_OPTIONS, jf.lsq.FAST_COMPILE_OPTIONS):
        assert _xla_cpu._known_options(tuple(sorted(options.items()))) == options

    def f(x, power):
        return jnp.sum(jnp.sin(x) ** power, axis=-1), jnp.cumsum(x * x, axis=0)

    x = jnp.asarray(np.random.default_rng(3).normal(size=(50, 7)), dtype)
    fast = _xla_cpu.FastCompileJit(f, static_argnums=1)
    plain = jax.jit(f, static_argnums=1)
    rtol = 1e-12 if dtype == np.float64 else 1e-5
    for a, b in zip(fast(x, 3), plain(x, 3), strict=True):
        assert a.dtype == b.dtype
        np.testing.assert_allclose(a, b, rtol=rtol)
    assert fast.__name__ == "f"
    # `lower` is the jit's under the options (the default ones, or those given).
    for options in (_xla_cpu.FAST_COMPILE_OPTIONS, jf.lsq.FAST_COMPILE_OPTIONS):
        given = _xla_cpu.FastCompileJit(f, options=options, static_argnums=1)
        explicit = jax.jit(f, static_argnums=1, compiler_options=options).lower(x, 3)
        assert given.lower(x, 3).compile().as_text() == explicit.compile().as_text()
    assert fast.options == _xla_cpu.FAST_COMPILE_OPTIONS
    # Inside a trace it is the plain jit (JAX refuses options on a nested one).
    for a, b in zip(jax.jit(fast, static_argnums=1)(x, 3), plain(x, 3), strict=True):
        np.testing.assert_allclose(a, b, rtol=rtol)
    np.testing.assert_allclose(
        jax.grad(lambda y: fast(y, 2)[0].sum())(x), 2 * jnp.sin(x) * jnp.cos(x), rtol=rtol
    )


def test_all_of_equals_jnp_all():
    rng = np.random.default_rng(3)
    for count in (1, 2, 6):
        conditions = [jnp.asarray(rng.uniform(size=(4, 9)) < 0.8) for _ in range(count)]
        np.testing.assert_array_equal(
            jax.jit(_xla_cpu.all_of)(conditions), jnp.all(jnp.stack(conditions), axis=0)
        )


# ----------------------------------------------------------------------------------------------
# One variadic reduction


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("shape", [(1, 200), (64, 120), (3, 2, 17)])
def test_sum_last_axis_equals_jnp_sum(dtype, shape):
    rng = np.random.default_rng(4)
    terms = [jnp.asarray(rng.normal(size=shape), dtype) for _ in range(5)]
    ours = jax.jit(_xla_cpu.sum_last_axis)(terms)
    theirs = tuple(jnp.sum(t, axis=-1) for t in terms)
    reference = [np.sum(np.asarray(t, np.float64), axis=-1) for t in terms]
    scale = [np.sum(np.abs(np.asarray(t, np.float64)), axis=-1) for t in terms]
    for a, b, r, s in zip(ours, theirs, reference, scale, strict=True):
        assert a.dtype == dtype and a.shape == shape[:-1]
        # Both to rounding of the float64 sum (the additions' order is XLA's).
        assert np.all(np.abs(np.asarray(a, np.float64) - r) <= _rounding(dtype) * s)
        assert np.all(np.abs(np.asarray(b, np.float64) - r) <= _rounding(dtype) * s)
    weights = [jnp.asarray(rng.normal(size=shape[:-1]), dtype) for _ in terms]

    def loss(sums, xs):
        # The terms computed from the argument, as in refine (the fused computation).
        values = sums([x * x for x in xs] + [jnp.sin(x) for x in xs])
        return sum(jnp.sum(v * w) for v, w in zip(values, weights + weights, strict=True))

    _grads_equal(
        lambda xs: loss(_xla_cpu.sum_last_axis, xs),
        lambda xs: loss(lambda ts: tuple(jnp.sum(t, axis=-1) for t in ts), xs),
        (terms,),
    )
    # Forward mode too (the custom JVP).
    tangents = [jnp.ones_like(t) for t in terms]
    _, ours_dot = jax.jvp(_xla_cpu.sum_last_axis, (terms,), (tangents,))
    for a, t in zip(ours_dot, terms, strict=True):
        np.testing.assert_array_equal(a, jnp.sum(jnp.ones_like(t), axis=-1))


# ----------------------------------------------------------------------------------------------
# The direct Cholesky solve


def _cho_solve(A, b):
    """The plain twin: `jax.scipy.linalg.cho_solve` of `cho_factor`, for (..., n) right sides."""
    factor = jax.scipy.linalg.cho_factor(A, lower=True)
    return jax.scipy.linalg.cho_solve(factor, b[..., None])[..., 0]


def _spd(rng, batch, n, dtype, condition=1e3):
    Q = np.linalg.qr(rng.normal(size=(batch, n, n)))[0]
    values = np.geomspace(1.0, condition, n)
    A = np.einsum("bij,j,bkj->bik", Q, values, Q)
    return jnp.asarray(0.5 * (A + np.swapaxes(A, -1, -2)), dtype)


@pytest.mark.parametrize("dtype", DTYPES)
def test_cholesky_solve_equals_cho_solve(dtype):
    rng = np.random.default_rng(5)
    A = _spd(rng, 16, 6, dtype)
    b = jnp.asarray(rng.normal(size=(16, 6)), dtype)
    x, ok = jax.jit(_xla_cpu.cholesky_solve)(A, b)
    plain = _cho_solve(A, b)
    reference = np.linalg.solve(np.asarray(A, np.float64), np.asarray(b, np.float64)[..., None])
    reference = reference[..., 0]
    assert x.dtype == dtype and ok.dtype == bool and np.all(ok)
    # Both within cond * eps of the float64 solution (cond = 1e3).
    atol = 1e3 * _rounding(dtype) * np.abs(reference).max()
    assert_close(x, reference, atol=atol)
    assert_close(plain, reference, atol=atol)
    assert_close(x, jnp.linalg.solve(A, b[..., None])[..., 0], atol=atol)
    # Not positive definite: NaN, reported.
    indefinite = A.at[3].set(-A[3])
    x_bad, ok_bad = _xla_cpu.cholesky_solve(indefinite, b)
    assert not ok_bad[3] and np.all(ok_bad[np.arange(16) != 3])
    assert np.all(np.isnan(x_bad[3]))
    # Gradients with respect to a symmetric parametrisation of A, and to b.
    S = jnp.asarray(rng.normal(size=(16, 6, 6)), dtype) * 0.1
    weights = jnp.asarray(rng.normal(size=(16, 6)), dtype)

    def loss(solve, S_, b_):
        return jnp.sum(solve(A + S_ + jnp.swapaxes(S_, -1, -2), b_) * weights)

    _grads_equal(
        lambda S_, b_: loss(lambda M, v: _xla_cpu.cholesky_solve(M, v)[0], S_, b_),
        lambda S_, b_: loss(_cho_solve, S_, b_),
        (S, b),
        exact=False,
        rtol=1e4 * _rounding(dtype),
    )


# ----------------------------------------------------------------------------------------------
# The flattened diagonal


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("shape", [(1, 6, 6), (9, 6, 6), (2, 3, 4, 4)])
def test_diagonal_and_its_write_equal_jnp(dtype, shape):
    rng = np.random.default_rng(6)
    H = jnp.asarray(rng.normal(size=shape), dtype)
    d = jnp.asarray(rng.normal(size=shape[:-1]), dtype)
    np.testing.assert_array_equal(
        jax.jit(_xla_cpu.diagonal)(H), jnp.diagonal(H, axis1=-2, axis2=-1)
    )
    eye = eye_like(H)
    plain_add = H + d[..., None] * eye
    np.testing.assert_array_equal(jax.jit(_xla_cpu.add_to_diagonal)(H, d), plain_add)
    weights = jnp.asarray(rng.normal(size=shape), dtype)
    _grads_equal(
        lambda H_, d_: jnp.sum(_xla_cpu.add_to_diagonal(H_, d_ * _xla_cpu.diagonal(H_)) * weights),
        lambda H_, d_: jnp.sum(
            (H_ + (d_ * jnp.diagonal(H_, axis1=-2, axis2=-1))[..., None] * eye) * weights
        ),
        (H, d),
    )


# ----------------------------------------------------------------------------------------------
# The row-wise retraction


def _retract_plain(R, t, delta):
    """The plain twin: `T @ se3.exp(delta)`."""
    T = jf.from_rotation_translation(R, t)
    T_new = jf.compose(T, jf.se3.exp(delta))
    return T_new[..., :3, :3], T_new[..., :3, 3]


@pytest.mark.parametrize("dtype", DTYPES)
def test_retract_rows_matches_matrix_exponential(dtype):
    """`[R, t] @ exp(delta)`, formed row by row, against scipy's expm of the twist and against
    `T @ se3.exp(delta)`, at angles 0, tiny, small, 1 rad, near pi and pi, with a huge
    translation step."""
    rng = np.random.default_rng(3)
    angles = np.array([0.0, 1e-9, 1e-3, 1.0, np.pi - 1e-3, np.pi])
    axes = rng.normal(size=(angles.size, 3))
    omega = axes / np.linalg.norm(axes, axis=-1, keepdims=True) * angles[:, None]
    v = rng.normal(size=(angles.size, 3)) * np.array([1.0, 1.0, 1.0, 1.0, 1.0, 1e6])[:, None]
    T0 = np.asarray(rigid_frames(rng, angles.size))
    expected = []
    for w, u, T in zip(omega, v, T0, strict=True):
        twist = np.zeros((4, 4))
        twist[:3, :3] = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
        twist[:3, 3] = u
        expected.append(T @ expm(twist))
    expected = np.stack(expected)
    delta = jnp.asarray(np.concatenate([v, omega], axis=-1), dtype)
    R0, t0 = jnp.asarray(T0[:, :3, :3], dtype), jnp.asarray(T0[:, :3, 3], dtype)
    R, t = jax.jit(_xla_cpu.retract_rows)(R0, t0, delta)
    R_plain, t_plain = jax.jit(_retract_plain)(R0, t0, delta)
    assert R.dtype == dtype and t.dtype == dtype
    tol = 1e-12 if dtype == np.float64 else 2e-6
    scale = 1 + np.abs(v).max(axis=-1, keepdims=True)
    for R_, t_ in ((R, t), (R_plain, t_plain)):
        assert_close(R_, expected[:, :3, :3], atol=tol)
        assert_close(np.asarray(t_) / scale, expected[:, :3, 3] / scale, atol=tol)
    assert_close(R, R_plain, atol=tol)
    assert_close(np.asarray(t) / scale, np.asarray(t_plain) / scale, atol=tol)
    # Gradients with respect to the pose and the step (away from the huge step).
    weights_R = jnp.asarray(rng.normal(size=R.shape), dtype)
    weights_t = jnp.asarray(rng.normal(size=t.shape), dtype)

    def loss(retract, R_, t_, d_):
        R1, t1 = retract(R_, t_, d_)
        return jnp.sum(R1 * weights_R) + jnp.sum(t1 * weights_t)

    small = delta.at[:, :3].set(delta[:, :3] / jnp.asarray(scale, dtype))
    _grads_equal(
        lambda *a: loss(_xla_cpu.retract_rows, *a),
        lambda *a: loss(_retract_plain, *a),
        (R0, t0, small),
        exact=False,
        rtol=8 * tol,
    )


# ----------------------------------------------------------------------------------------------
# The packed loop state


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class _Toy:
    M: jax.Array  # (B, 3, 3)
    v: jax.Array  # (B, 3)
    a: jax.Array  # (B,)
    b: jax.Array  # (B,)
    k: jax.Array  # (B,) int32
    h: jax.Array  # (B, 5)


_TOY_GROUPS = (("M", "v"), ("a", "b"), ("k",), ("h",))


def _toy(rng, dtype, batch=4):
    return _Toy(
        M=jnp.asarray(rng.normal(size=(batch, 3, 3)), dtype),
        v=jnp.asarray(rng.normal(size=(batch, 3)), dtype),
        a=jnp.asarray(rng.normal(size=batch), dtype),
        b=jnp.asarray(rng.normal(size=batch), dtype),
        k=jnp.arange(batch, dtype=jnp.int32),
        h=jnp.asarray(rng.normal(size=(batch, 5)), dtype),
    )


def _assert_same_state(x, y):
    assert type(x) is type(y)
    for field in dataclasses.fields(x):
        a, b = getattr(x, field.name), getattr(y, field.name)
        assert a.dtype == b.dtype and a.shape == b.shape, field.name
        np.testing.assert_array_equal(a, b, err_msg=field.name)


@pytest.mark.parametrize("dtype", DTYPES)
def test_packed_layout_round_trip(dtype):
    rng = np.random.default_rng(7)
    state = _toy(rng, dtype)
    layout = _xla_cpu.PackedLayout.of(state, _TOY_GROUPS)
    packed = layout.pack(state)
    assert [p.shape for p in packed] == [(4, 3, 4), (4, 2), (4,), (4, 5)]
    _assert_same_state(layout.unpack(packed), state)
    # refine's own state and packing.
    R0 = jnp.asarray(np.asarray(rigid_frames(rng, 3))[:, :3, :3], dtype)
    t0 = jnp.asarray(rng.normal(size=(3, 3)), dtype)
    options = _pose._Options(
        loss="l2",
        max_iterations=7,
        step_tolerance=1e-4,
        cost_tolerance=1e-4,
        gradient_tolerance=1e-6,
        initial_damping=1e-3,
    )
    initial = _pose._initial_state(R0, t0, options)
    layout = _xla_cpu.PackedLayout.of(initial, _pose._PACKING)
    assert len(layout.pack(initial)) == len(_pose._PACKING)
    _assert_same_state(layout.unpack(layout.pack(initial)), initial)
    # Derivatives pass through unchanged.
    weights = _toy(rng, dtype)

    def loss(s):
        return sum(jnp.sum(getattr(s, f) * getattr(weights, f)) for f in ("M", "v", "a", "b", "h"))

    def round_trip_loss(M, v, a, b, h):
        s = _Toy(M=M, v=v, a=a, b=b, k=state.k, h=h)
        return loss(layout_toy.unpack(layout_toy.pack(s)))

    layout_toy = _xla_cpu.PackedLayout.of(state, _TOY_GROUPS)
    args = (state.M, state.v, state.a, state.b, state.h)
    _grads_equal(
        round_trip_loss,
        lambda M, v, a, b, h: loss(_Toy(M=M, v=v, a=a, b=b, k=state.k, h=h)),
        args,
    )


def test_packed_layout_rejects_bad_groups():
    state = _toy(np.random.default_rng(8), np.float32)
    with pytest.raises(ValueError, match="once"):
        _xla_cpu.PackedLayout.of(state, (("M", "v"), ("a", "b"), ("h",)))  # k missing
    with pytest.raises(ValueError, match="once"):
        _xla_cpu.PackedLayout.of(state, (("M", "v", "v"), ("a", "b"), ("k",), ("h",)))
    with pytest.raises(ValueError, match="must match"):
        _xla_cpu.PackedLayout.of(state, (("M", "v"), ("a", "k"), ("b",), ("h",)))  # dtypes
    with pytest.raises(ValueError, match="must match"):
        _xla_cpu.PackedLayout.of(state, (("M", "h"), ("a", "b"), ("k",), ("v",)))  # shapes


@pytest.mark.parametrize("dtype", DTYPES)
def test_packed_while_loop_equals_while_loop(dtype):
    state = _toy(np.random.default_rng(9), dtype)

    def cond(s):
        return jnp.any(s.k < 6)

    def body(s):
        running = s.k < 6
        return _Toy(
            M=jnp.where(running[:, None, None], s.M @ s.M * 0.5, s.M),
            v=s.v + s.a[:, None],
            a=s.a * s.b,
            b=jnp.cos(s.b),
            k=s.k + 1,
            h=s.h.at[:, 0].add(s.a),
        )

    ours = jax.jit(lambda s: _xla_cpu.packed_while_loop(cond, body, s, _TOY_GROUPS))(state)
    _assert_same_state(ours, jax.jit(lambda s: jax.lax.while_loop(cond, body, s))(state))


# ----------------------------------------------------------------------------------------------
# The general inverse


def _inverse_power_of_two_plain(x):
    info = jnp.finfo(x.dtype)
    _, e = jnp.frexp(x)
    power = jnp.ldexp(jnp.ones_like(x), -jnp.minimum(e - 1, info.maxexp - 2))
    normal = jnp.isfinite(x) & (jnp.abs(x) >= info.smallest_normal)
    return jnp.where(normal, power, jnp.ones_like(x))


@pytest.mark.parametrize("dtype", DTYPES)
def test_inverse_power_of_two_equals_frexp(dtype):
    info = np.finfo(dtype)
    rng = np.random.default_rng(10)
    special = [0.0, -0.0, 1.0, 2.0, 0.5, 3.0, 1.5, np.inf, -np.inf, np.nan, -1.0, -8.0]
    special += [info.tiny, info.tiny / 2, info.max, 2.0 ** (info.maxexp - 1), 2.0**-10]
    special += list(np.nextafter(np.asarray([1.0, 2.0, 4.0], dtype), 0))
    x = np.concatenate(
        [np.asarray(special, dtype), np.exp(rng.uniform(-80, 80, 500)).astype(dtype)]
    )
    x = jnp.asarray(x, dtype)
    ours = jax.jit(_xla_cpu.inverse_power_of_two)(x)
    np.testing.assert_array_equal(ours, _inverse_power_of_two_plain(x))
    normal = np.isfinite(np.asarray(x)) & (np.abs(np.asarray(x)) >= info.tiny)
    scaled = np.abs(np.asarray(x)[normal]) * np.asarray(ours)[normal]
    assert np.all((scaled >= 1) & (scaled < 4))  # below 4 only at the top of the range
    # Piecewise constant: zero derivative, as its twin's.
    _grads_equal(
        lambda y: jnp.sum(_xla_cpu.inverse_power_of_two(y)),
        lambda y: jnp.sum(jax.lax.stop_gradient(_inverse_power_of_two_plain(y))),
        (jnp.asarray([0.3, 5.0, 70.0], dtype),),
    )


@pytest.mark.parametrize("dtype", DTYPES)
def test_rsqrt_within_two_ulp_of_the_exact_root(dtype):
    """Over the whole normal range, the bottom (where `x / 2` is subnormal) and top included,
    against the float64 root (float32) or mpmath (float64); the derivative as its twin's."""
    import mpmath

    info = np.finfo(dtype)
    rng = np.random.default_rng(11)
    count = 50_000 if dtype == np.float32 else 3_000
    logs = rng.uniform(np.log(info.tiny), np.log(info.max), count)
    special = [info.tiny, 2 * info.tiny, info.max, 0.5, 1.0, 2.0, 3.0, 4.0]
    x = np.concatenate([np.asarray(special, dtype), np.exp(logs).astype(dtype)])
    ours = np.asarray(jax.jit(_xla_cpu.rsqrt)(jnp.asarray(x)), np.float64)
    with mpmath.workdps(40):
        exact = np.array([float(1 / mpmath.sqrt(mpmath.mpf(float(v)))) for v in x])
    ulp = np.spacing(exact.astype(dtype)).astype(np.float64)
    assert np.max(np.abs(ours - exact) / ulp) <= 2.0  # 1.0 measured under jit, 1.2 op by op
    assert not np.any(np.isfinite(np.asarray(_xla_cpu.rsqrt(jnp.asarray([np.nan], dtype)))))
    moderate = jnp.asarray(np.exp(rng.uniform(-20, 20, 64)), dtype)
    grad = jax.grad(lambda y: jnp.sum(_xla_cpu.rsqrt(y)))(moderate)
    twin = jax.grad(lambda y: jnp.sum(jax.lax.rsqrt(y)))(moderate)
    assert np.max(np.abs(grad - twin) / np.abs(twin)) <= 4 * info.eps


def _frames_of(rng, dtype, count=64):
    """General frames: random blocks of condition up to 1e3, skewed and scaled columns."""
    M = rng.normal(size=(count, 3, 3)) * np.exp(rng.uniform(-3, 3, (count, 1, 3)))
    T = np.zeros((count, 4, 4))
    T[:, :3, :3], T[:, :3, 3], T[:, 3, 3] = M, rng.normal(size=(count, 3)) * 10, 1.0
    return jnp.asarray(T, dtype)


def _inverse_by_stack(T):
    """The plain twin of the second pass of `invert`: `_frames._inverse_entries`, stacked."""
    m, t, inv_scale, inv_det, _ = _frames._inverse_scalars_of(
        T, "test", "T", _xla_cpu.stack_then_divide
    )
    rows = [jnp.stack(row, axis=-1) for row in _frames._inverse_entries(m, t, inv_scale, inv_det)]
    last = jnp.broadcast_to(jnp.asarray([0, 0, 0, 1], T.dtype), T.shape[:-2] + (1, 4))
    return jnp.concatenate([jnp.stack(rows, axis=-2), last], axis=-2)


@pytest.mark.parametrize("dtype", DTYPES)
def test_inverse_by_select_equals_stacked_entries(dtype):
    rng = np.random.default_rng(11)
    T = _frames_of(rng, dtype)
    ours = jax.jit(jf.invert)(T)
    plain = jax.jit(_inverse_by_stack)(T)
    # The same products in the same order: equal to the last bit but for the compiler's
    # contraction of products and sums (at most a few units of rounding).
    assert_close(ours, plain, atol=0, rtol=4 * float(np.finfo(dtype).eps))
    weights = jnp.asarray(rng.normal(size=(64, 4, 4)), dtype)
    _grads_equal(
        lambda T_: jnp.sum(jf.invert(T_) * weights),
        lambda T_: jnp.sum(_inverse_by_stack(T_) * weights),
        (T,),
        exact=False,
        rtol=1e-3 if dtype == np.float32 else 1e-11,
    )


@pytest.mark.parametrize("dtype", DTYPES)
def test_invert_equals_jnp_linalg_inv(dtype):
    """The whole two-pass, entry-wise inverse against its plain twin `jnp.linalg.inv`, values
    and gradients, and against the float64 NumPy inverse."""
    rng = np.random.default_rng(12)
    T = _frames_of(rng, dtype)
    reference = np.linalg.inv(np.asarray(T, np.float64))
    cond = np.linalg.cond(np.asarray(T, np.float64)[:, :3, :3])[:, None, None]
    scale = np.abs(reference).max(axis=(-2, -1), keepdims=True)
    for inverse in (jax.jit(jf.invert)(T), jnp.linalg.inv(T)):
        assert inverse.dtype == dtype
        error = np.abs(np.asarray(inverse, np.float64) - reference) / scale
        assert np.all(error <= 8 * float(np.finfo(dtype).eps) * cond), error.max()
    weights = jnp.asarray(rng.normal(size=(64, 4, 4)), dtype)
    grads = [
        np.asarray(jax.grad(lambda T_: jnp.sum(f(T_) * weights))(T), np.float64)
        for f in (jf.invert, jnp.linalg.inv)
    ]
    # The last row's gradient is the twin's alone (invert writes [0, 0, 0, 1] itself).
    grads = [g[:, :3, :] for g in grads]
    g_scale = np.abs(grads[1]).max(axis=(-2, -1), keepdims=True)
    error = np.abs(grads[0] - grads[1]) / g_scale
    assert np.all(error <= 64 * float(np.finfo(dtype).eps) * cond**2), error.max()


# ----------------------------------------------------------------------------------------------
# The kernel count of refine's single-problem program


def _hlo():
    """`benchmarks/_hlo.py`, the one home of the kernel count (bench_pose.py prints it)."""
    path = Path(__file__).resolve().parents[1] / "benchmarks" / "_hlo.py"
    spec = importlib.util.spec_from_file_location("_hlo", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


# refine's single-problem program as bench_pose.py compiles it (one problem of 200 points, a
# mask, CPU_COMPILER_OPTIONS), counted on jax 0.10.2: entry 20 kernels, loop body 40, loop
# condition 1, at most 6 ready at once in each. The bounds are these counts: each kernel more is
# latency for a program this small, and undoing a single formulation of `_xla_cpu` adds one or
# more (the plain diagonal and its write: entry 22, loop body 41, 8 ready at once; the plain
# `lax.linalg.cholesky`: entry 21, loop body 41; the unpacked loop state: loop body 49). XLA
# CPU's runtime hands kernels to its thread pool beyond 8 ready at once (`kSplitThreshold`),
# which costs such a program more than its kernels (benchmarks/NOTES.md, "refine").
KERNELS_AT_MOST = {"entry": 20, "loop body": 40, "loop condition": 1}
READY_AT_MOST = 8


@pytest.mark.skipif(
    jax.default_backend() != "cpu",
    reason=f"counts the kernels of XLA CPU's runtime; the default backend is "
    f"{jax.default_backend()}",
)
@pytest.mark.parametrize("dtype", DTYPES)
def test_refine_single_problem_kernel_count(dtype):
    count = _hlo().ready_at_most
    K = jnp.asarray([[520.0, 0.0, 319.5], [0.0, 520.0, 239.5], [0.0, 0.0, 1.0]], dtype)
    args = (
        jnp.broadcast_to(jnp.eye(4, dtype=dtype), (1, 4, 4)),
        jnp.zeros((1, 200, 3), dtype),
        jnp.zeros((1, 200, 2), dtype),
        jnp.ones((1, 200), bool),
    )

    def solve(T, P, uv, mask):
        return jf.pose.refine(K, T, P, uv, mask=mask)

    compiled = jax.jit(solve, compiler_options=jf.pose.CPU_COMPILER_OPTIONS).lower(*args).compile()
    report = count(compiled.as_text())
    roles = sorted(role for role, *_ in report)
    assert roles == ["entry", "loop body", "loop condition"], report
    for role, kernels, ready in report:
        assert kernels <= KERNELS_AT_MOST[role], (role, kernels, report)
        assert ready <= READY_AT_MOST, (role, ready, report)


# Two batched Cholesky factorisations and two triangular solves in one program, called
# repeatedly: under jaxlib 0.10.0-0.10.2 the LAPACK kernels split a batch over XLA's thread
# pool and block the pool's threads waiting for it, and the program never finishes (within
# about 100 calls on two cores). pyproject.toml keeps JAX below 0.10 for that reason.
_LAPACK_BATCHES = """
import jax, jax.numpy as jnp
jax.config.update("jax_enable_x64", True)

def f(A1, A2, b1, b2):
    L1, L2 = jnp.linalg.cholesky(A1), jnp.linalg.cholesky(A2)
    x1 = jax.lax.linalg.triangular_solve(L1, b1, left_side=True, lower=True)
    x2 = jax.lax.linalg.triangular_solve(L2, b2, left_side=True, lower=True)
    return x1.sum() + x2.sum()

k = jax.random.normal(jax.random.key(0), (1024, 12, 12))
A, b = k @ k.transpose(0, 2, 1) + 12 * jnp.eye(12), jnp.ones((1024, 12, 3))
g = jax.jit(f)
for _ in range(400):
    jax.block_until_ready(g(A, A + 1, b, b + 1))
"""


@pytest.mark.skipif(
    jax.default_backend() != "cpu",
    reason=f"runs XLA CPU's LAPACK kernels; the default backend is {jax.default_backend()}",
)
def test_batched_lapack_calls_in_one_program_finish():
    """The installed jaxlib runs batched LAPACK calls inside one program to the end (a deadlock
    in its thread pool would leave every later sparse factorisation hanging)."""
    try:
        done = subprocess.run(
            [sys.executable, "-c", _LAPACK_BATCHES], capture_output=True, text=True, timeout=120
        )
    except subprocess.TimeoutExpired:
        pytest.fail(f"batched LAPACK calls hang under jaxlib {jax.lib.__version__}")
    assert done.returncode == 0, done.stderr
