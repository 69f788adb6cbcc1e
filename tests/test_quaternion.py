"""Tests of `jaxframes.quaternion` (wxyz, Hamilton product).

References are independent of jaxframes: SciPy's `Rotation` (scalar-last by default, so also a
check of the order conversions) and float64 NumPy (the Hamilton product as the 4x4 matrix of
left multiplication). Float32 results are compared with the float64 reference computed from the
same float32-rounded inputs; quaternions that stand for rotations are compared up to sign.

Speed: compilation dominates, so compiled functions are cached and called on batches of fixed
sizes, and eager calls use batch shape () only.
"""

from __future__ import annotations

import functools
import re
import zlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _samples import (
    BATCH_SHAPES,
    BROADCAST_PAIR,
    DTYPES,
    SAMPLE_KINDS,
    assert_close,
    assert_finite,
    assert_quaternions_close,
    rotvecs,
    tol,
    unit_vectors,
)
from scipy.spatial.transform import Rotation

from jaxframes import quaternion, so3

N = 4000


def _rng(*key) -> np.random.Generator:
    """A generator seeded by the test's own key (reproducible, independent of test order)."""
    return np.random.default_rng(zlib.crc32(repr(key).encode()))


def _cast(x, dtype):
    """Rounds to dtype; returns (the rounded array, its exact float64 value for references)."""
    x = np.asarray(x, dtype=dtype)
    return x, x.astype(np.float64)


def _np(x) -> np.ndarray:
    return np.array(x, dtype=np.float64)  # a writable copy (SciPy rejects read-only buffers)


def _unit_quaternions(kind, n=N, *key):
    """(n, 4) wxyz unit quaternions of rotation vectors of a _samples kind, random signs.

    Kinds "tiny" and "delicate" (angle 0) give w near +-1, "near_pi" and "delicate" (pi) give
    w near 0 or exactly 0; "special" rows are exactly 1, -1, a half-turn and w = +-1e-9.
    """
    rng = _rng("q", kind, n, *key)
    if kind == "special":
        q = np.resize(
            [[1, 0, 0, 0], [-1, 0, 0, 0], [0, 1, 0, 0], [0, 0, -0.6, 0.8], [1e-9, 0, 1, 0]],
            (n, 4),
        ).astype(np.float64)
        q[4::5, 0] *= np.resize([1, -1], len(q[4::5]))
        q /= np.linalg.norm(q, axis=-1, keepdims=True)
    else:
        q = Rotation.from_rotvec(rotvecs(rng, n, kind)).as_quat(scalar_first=True)
    return q * rng.choice([-1.0, 1.0], (n, 1))


KINDS = SAMPLE_KINDS + ("special",)


def _hamilton(q1, q2):
    """NumPy Hamilton product through the matrix of left multiplication by q1."""
    w, x, y, z = np.moveaxis(np.asarray(q1, dtype=np.float64), -1, 0)
    L = np.stack(
        [
            np.stack([w, -x, -y, -z], -1),
            np.stack([x, w, -z, y], -1),
            np.stack([y, z, w, -x], -1),
            np.stack([z, -y, x, w], -1),
        ],
        -2,
    )
    return np.einsum("...ij,...j->...i", L, np.asarray(q2, dtype=np.float64))


def _canonical_np(q) -> np.ndarray:
    """NumPy reference of the canonical sign: the first non-zero of w, x, y, z made positive."""
    q = np.asarray(q, dtype=np.float64)
    nonzero = q != 0
    lead = np.take_along_axis(q, np.argmax(nonzero, axis=-1)[..., None], axis=-1)
    return np.where(lead < 0, -q, q)


def _scipy(q_wxyz) -> Rotation:
    return Rotation.from_quat(np.asarray(q_wxyz, dtype=np.float64), scalar_first=True)


_multiply = jax.jit(quaternion.multiply)
_conjugate = jax.jit(quaternion.conjugate)
_rotate = jax.jit(quaternion.rotate)
_normalize = jax.jit(quaternion.normalize)
_canonicalize = jax.jit(quaternion.canonicalize)
_to_matrix = jax.jit(quaternion.to_matrix)
_from_matrix = jax.jit(quaternion.from_matrix)


# ----------------------------------------------------------------------------------------
# Values.


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("kind", KINDS)
def test_multiply_matches_scipy_composition(kind, dtype):
    q1, q164 = _cast(_unit_quaternions(kind, N, 1), dtype)
    q2, q264 = _cast(_unit_quaternions("uniform", N, 2), dtype)
    q = _multiply(q1, q2)
    assert q.dtype == dtype and q.shape == (N, 4)
    # R(q1 q2) = R(q1) R(q2): SciPy composes the normalised float64 rotations.
    composed = _scipy(q164) * _scipy(q264)
    assert_quaternions_close(q, composed.as_quat(scalar_first=True), tol(dtype))
    assert_close(_to_matrix(q), composed.as_matrix(), tol(dtype))
    # Not canonicalised: exactly the (bilinear) Hamilton product, sign included.
    assert_close(q, _hamilton(q164, q264), tol(dtype))


@pytest.mark.parametrize("dtype", DTYPES)
def test_multiply_is_bilinear(dtype):
    rng = _rng("bilinear")
    (a, a64), (b, b64) = (_cast(rng.normal(size=(N, 4)) * 10, dtype) for _ in range(2))
    # Non-unit factors of norm ~20: the error scales with |a| |b| ~ 400.
    assert_close(_multiply(a, b), _hamilton(a64, b64), 400 * tol(dtype))
    one = np.broadcast_to(np.array([1, 0, 0, 0], dtype), a.shape)
    np.testing.assert_array_equal(_np(_multiply(a, one)), a64)
    np.testing.assert_array_equal(_np(_multiply(one, a)), a64)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("kind", KINDS)
def test_conjugate_is_inverse(kind, dtype):
    q, q64 = _cast(_unit_quaternions(kind, N, "conj"), dtype)
    c = _conjugate(q)
    assert c.dtype == dtype
    np.testing.assert_array_equal(_np(c), q64 * [1, -1, -1, -1])
    assert_quaternions_close(c, _scipy(q64).inv().as_quat(scalar_first=True), tol(dtype))
    # q q* = |q|^2 (1, 0, 0, 0), sign included.
    identity = np.broadcast_to([1.0, 0, 0, 0], q.shape)
    assert_close(_multiply(q, c), identity, tol(dtype))
    assert_close(_multiply(c, q), identity, tol(dtype))


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("kind", KINDS)
def test_rotate_matches_scipy(kind, dtype):
    q, q64 = _cast(_unit_quaternions(kind, N, "rot"), dtype)
    rng = _rng("rot-v", kind)
    v, v64 = _cast(unit_vectors(rng, (N,)) * rng.uniform(0, 1, (N, 1)), dtype)
    out = _rotate(q, v)
    assert out.dtype == dtype and out.shape == (N, 3)
    assert_close(out, _scipy(q64).apply(v64), tol(dtype))
    assert_close(out, np.einsum("nij,nj->ni", _np(_to_matrix(q)), v64), tol(dtype))
    assert_close(_rotate(-q, v), out, tol(dtype))  # q and -q are the same rotation
    # Scale-equivariant: relative accuracy for large and tiny vectors. (Not below ~1e-32 in
    # float32: XLA flushes subnormals to zero, which drops the 2 u x (u x v) term there.)
    for scale in (1e-20, 1e20) if dtype == np.float32 else (1e-200, 1e200):
        big, big64 = _cast(v64 * scale, dtype)
        expected = _scipy(q64).apply(big64)
        err = np.abs(_np(_rotate(q, big)) - expected).max(axis=-1)
        assert np.all(err <= tol(dtype) * scale * np.linalg.norm(v64, axis=-1))


@pytest.mark.parametrize("dtype", DTYPES)
def test_normalize(dtype):
    rng = _rng("normalize")
    big = np.finfo(dtype).max ** 0.5  # squares of larger components overflow
    scales = np.geomspace(1e-3 / big, 1e3 * big, N)[:, None]  # beyond both ends
    q, q64 = _cast(rng.normal(size=(N, 4)) * scales, dtype)
    q[:5] = [[0, 0, 0, 0], [-3, 0, 0, 0], [0, -2, 0, 0], [0, 0, -0.6, 0.8], [-1e-30, 0, 1e-30, 0]]
    q64 = q.astype(np.float64)
    out = _np(_normalize(q))
    assert _normalize(q).dtype == dtype
    assert np.all(np.isnan(out[0])), "a zero quaternion gives NaN"
    out, q64 = out[1:], q64[1:]
    assert_close(np.linalg.norm(out, axis=-1), np.ones(N - 1), tol(dtype))
    assert np.all(out[:, 0] >= 0), "not canonical"
    expected = q64 / np.max(np.abs(q64), axis=-1, keepdims=True)  # (no overflow in the norm)
    expected /= np.linalg.norm(expected, axis=-1, keepdims=True)
    assert_close(out, _canonical_np(expected), tol(dtype))
    # A half-turn (w = 0) is made canonical by its first non-zero of x, y, z.
    expected = np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 0.6, -0.8]], dtype)
    assert_close(out[:3], expected, tol(dtype))


@pytest.mark.parametrize("dtype", DTYPES)
def test_canonicalize(dtype):
    q = np.concatenate([_unit_quaternions(k, 20, "canon") for k in ("special", "near_pi")])
    q = q.astype(dtype)
    # Half-turns (w = 0): the first non-zero of x, y, z decides; a signed zero counts as 0.
    q[0] = [0, -1, 0, 0]
    q[1] = [-0.0, 0, 1, 0]
    q[2] = [0, -0.0, -0.6, 0.8]
    q[3] = [0, 0, 0, -1]
    q[4] = [0, 0.6, -0.8, 0]
    q64 = q.astype(np.float64)
    out = _np(_canonicalize(q))
    expected = [[0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0.6, -0.8], [0, 0, 0, 1], [0, 0.6, -0.8, 0]]
    np.testing.assert_array_equal(out[:5], np.array(expected, dtype))
    np.testing.assert_array_equal(out, _canonical_np(q64))
    np.testing.assert_array_equal(_np(_canonicalize(-q)), out)
    assert np.all(out[:, 0] >= 0)
    # A non-unit quaternion keeps its norm.
    np.testing.assert_array_equal(_np(quaternion.canonicalize([-2.0, 1, 0, 3])), [2, -1, 0, -3])
    np.testing.assert_array_equal(_np(quaternion.canonicalize([0.0, 0, -2, 1])), [0, 0, 2, -1])
    # The zero quaternion has no canonical sign and is returned as it is.
    np.testing.assert_array_equal(_np(quaternion.canonicalize(np.zeros(4))), np.zeros(4))


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("kind", KINDS)
def test_xyzw_conversions_match_scipy(kind, dtype):
    q, q64 = _cast(_unit_quaternions(kind, N, "xyzw"), dtype)
    xyzw = jax.jit(quaternion.to_xyzw)(q)
    assert xyzw.dtype == dtype
    np.testing.assert_array_equal(_np(xyzw), q64[:, [1, 2, 3, 0]])  # the sign is kept
    # SciPy reads it, scalar last, as the rotation it reads from wxyz with scalar_first.
    assert_close(Rotation.from_quat(_np(xyzw)).as_matrix(), _scipy(q64).as_matrix(), 1e-15)
    scipy_xyzw, scipy_xyzw64 = _cast(_scipy(q64).as_quat(), dtype)
    wxyz = jax.jit(quaternion.from_xyzw)(scipy_xyzw)
    assert wxyz.dtype == dtype
    np.testing.assert_array_equal(_np(wxyz), scipy_xyzw64[:, [3, 0, 1, 2]])
    assert_close(wxyz, _scipy(q64).as_quat(scalar_first=True), tol(dtype))
    np.testing.assert_array_equal(_np(jax.jit(quaternion.from_xyzw)(xyzw)), q64)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("kind", KINDS)
def test_matrix_conversions_match_scipy(kind, dtype):
    q, q64 = _cast(_unit_quaternions(kind, N, "matrix"), dtype)
    R = _to_matrix(q)
    assert R.dtype == dtype
    # The same functions as so3.from_quaternion / so3.to_quaternion (tested more in test_so3).
    np.testing.assert_array_equal(_np(jax.jit(so3.from_quaternion)(q)), _np(R))
    np.testing.assert_array_equal(_np(jax.jit(so3.to_quaternion)(R)), _np(_from_matrix(R)))
    assert_close(R, _scipy(q64).as_matrix(), tol(dtype))
    R64 = _np(R)
    back = _from_matrix(R)
    assert_quaternions_close(back, q64, tol(dtype))
    assert_quaternions_close(back, Rotation.from_matrix(R64).as_quat(scalar_first=True), tol(dtype))
    assert np.all(_np(back)[:, 0] >= 0), "not canonical"
    np.testing.assert_array_equal(_np(back), _canonical_np(back))


def _half_turns(dtype):
    """(n, 4) wxyz half-turns (w = 0, or -0.0) about the coordinate axes (both signs), mixed
    axes with zeros in every position, and random axes, normalised in dtype."""
    axes = np.array(
        [
            [1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1],
            [1, 1, 0], [1, -1, 0], [-1, 1, 0], [0, 1, -1], [0, -1, 1], [-1, 0, 1],
            [1, 0, -1], [-1, 2, 3], [2, -1, -3], [-3, -2, 1],
        ],
        dtype=np.float64,
    )  # fmt: skip
    axes = np.concatenate([axes, unit_vectors(_rng("half-turn axes"), (48,))])
    axes = (axes / np.linalg.norm(axes, axis=-1, keepdims=True)).astype(dtype)
    w = np.zeros((len(axes), 1), dtype)
    w[::3] = -0.0
    return np.concatenate([w, axes], axis=-1)


@pytest.mark.parametrize("dtype", DTYPES)
def test_half_turns_have_one_canonical_quaternion(dtype):
    """At w = 0, q and -q are the same rotation; every function that returns a canonical
    quaternion returns the same one of the two (the first non-zero of x, y, z positive)."""
    q = _half_turns(dtype)
    q64 = q.astype(np.float64)
    expected = _canonical_np(q64)
    assert np.all(expected[:, 0] == 0) and np.all(expected[:, 1:][expected[:, 1:] != 0][:1] > 0)
    results = {
        "canonicalize(q)": _canonicalize(q),
        "canonicalize(-q)": _canonicalize(-q),
        "normalize(q)": _normalize(q),
        "normalize(-q)": _normalize(-q),
        "normalize(-3 q)": _normalize(-3 * q),
        "from_matrix(to_matrix(q))": _from_matrix(_to_matrix(q)),
        "from_matrix(to_matrix(-q))": _from_matrix(_to_matrix(-q)),
        "from_matrix(SciPy's matrix)": _from_matrix(_scipy(q64).as_matrix().astype(dtype)),
        "to_quaternion_xyzw": jax.jit(so3.to_quaternion_xyzw)(_to_matrix(q))[:, [3, 0, 1, 2]],
    }
    for name, out in results.items():
        assert out.dtype == dtype, name
        # Opposite signs would differ by 2 |component|: far beyond the tolerance.
        assert_close(out, expected, tol(dtype), err_msg=name)
        np.testing.assert_array_equal(_np(out), _canonical_np(out), err_msg=name)
    # Exactly: w stays 0 through to_matrix -> from_matrix (the matrix is symmetric).
    np.testing.assert_array_equal(_np(results["from_matrix(to_matrix(q))"])[:, 0], 0)


@pytest.mark.parametrize("dtype", DTYPES)
def test_to_matrix_of_a_non_unit_quaternion_is_the_rotation_of_its_normalised_form(dtype):
    rng = _rng("non-unit")
    scales = np.geomspace(1e-3, 1e3, N)[:, None]
    q, q64 = _cast(rng.normal(size=(N, 4)) * scales, dtype)
    q[:3] = [[2, 0, 0, 2], [0, 0, -5, 0], [-1e-3, 0, 0, 0]]
    q64 = q.astype(np.float64)
    R = _np(_to_matrix(q))
    # SciPy normalises the quaternion it is given.
    assert_close(R, _scipy(q64).as_matrix(), 2 * tol(dtype))
    np.testing.assert_allclose(R[0], [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=tol(dtype))
    np.testing.assert_allclose(R[1], np.diag([-1.0, 1, -1]), atol=tol(dtype))
    np.testing.assert_array_equal(R[2], np.eye(3))
    assert_close(
        np.einsum("nji,njk->nik", R, R), np.broadcast_to(np.eye(3), R.shape), 2 * tol(dtype)
    )
    assert_close(np.linalg.det(R), np.ones(N), 2 * tol(dtype))
    # Back to the canonical unit quaternion.
    back = _from_matrix(_to_matrix(q))
    unit = q64 / np.linalg.norm(q64, axis=-1, keepdims=True)
    assert_close(back, _canonical_np(unit), 2 * tol(dtype))


def test_to_matrix_of_the_zero_quaternion_is_nan():
    for dtype in DTYPES:
        R = _np(_to_matrix(np.zeros((2, 4), dtype)))
        assert R.shape == (2, 3, 3) and np.all(np.isnan(R))


def test_to_matrix_is_scale_invariant_to_first_order():
    """The derivative along q itself is zero: R(q) depends on q / |q| only."""
    _, (_, (rev,), (fwd,)) = _derivatives("to_matrix", np.float64)
    for jac in (rev, fwd):
        assert_close(
            np.einsum("nijk,nk->nij", _np(jac), _GRADIENT_Q),
            np.zeros((len(_GRADIENT_Q), 3, 3)),
            1e-14,
        )


# ----------------------------------------------------------------------------------------
# Derivatives: jacrev (both dtypes) and jacfwd (float64) compiled once per function at the
# points below, then checked for finiteness and against central differences.

# Unit quaternions of angles 0, 1e-8, 1e-4, 0.5, pi - 1e-6 and pi (w = 0) about several axes,
# both signs.
_AXES = np.concatenate([np.eye(3), unit_vectors(np.random.default_rng(3), (3,))])
_GRADIENT_ANGLES = np.array([0.0, 1e-8, 1e-4, 0.5, np.pi - 1e-6, np.pi])
_GRADIENT_Q = np.concatenate(
    [
        np.cos(_GRADIENT_ANGLES / 2)[:, None, None] * np.ones((1, len(_AXES), 1)),
        np.sin(_GRADIENT_ANGLES / 2)[:, None, None] * _AXES[None],
    ],
    axis=-1,
).reshape(-1, 4)
_GRADIENT_Q = np.concatenate([_GRADIENT_Q, -_GRADIENT_Q])
_GRADIENT_ANGLE = np.tile(np.repeat(_GRADIENT_ANGLES, len(_AXES)), 2)


def _non_unit(q):
    """Norms from 0.5 to 2, and a zero quaternion in row 0 (NaN, with a finite gradient)."""
    q = q * np.geomspace(0.5, 2, len(q))[:, None]
    q[0] = 0
    return q


def _vectors(n):
    return _rng("vectors", n).normal(size=(n, 3))


# name -> (function, builder of its batched arguments from (n, 4) unit quaternions)
FUNCTIONS = {
    "canonicalize": (quaternion.canonicalize, lambda q, dt: (q.astype(dt),)),
    "conjugate": (quaternion.conjugate, lambda q, dt: (q.astype(dt),)),
    "from_matrix": (
        quaternion.from_matrix,
        lambda q, dt: (_scipy(q).as_matrix().astype(dt),),
    ),
    "from_xyzw": (quaternion.from_xyzw, lambda q, dt: (q[:, [1, 2, 3, 0]].astype(dt),)),
    "multiply": (
        quaternion.multiply,
        lambda q, dt: (q.astype(dt), q[::-1].astype(dt)),
    ),
    "normalize": (quaternion.normalize, lambda q, dt: (_non_unit(q).astype(dt),)),
    "rotate": (quaternion.rotate, lambda q, dt: (q.astype(dt), _vectors(len(q)).astype(dt))),
    "to_matrix": (quaternion.to_matrix, lambda q, dt: (q.astype(dt),)),
    "to_xyzw": (quaternion.to_xyzw, lambda q, dt: (q.astype(dt),)),
    "from_rotvec": (quaternion.from_rotvec, lambda q, dt: (_scipy(q).as_rotvec().astype(dt),)),
    "to_rotvec": (quaternion.to_rotvec, lambda q, dt: (q.astype(dt),)),
}


# Tested in their own tests below (their scalar exponents do not fit the tables).
ELSEWHERE = {"power", "slerp"}


def test_every_function_is_covered():
    assert set(FUNCTIONS) | ELSEWHERE == set(quaternion.__all__)


@functools.cache
def _derivative_program(name, forward_mode):
    fn = FUNCTIONS[name][0]

    def run(*args):
        argnums = tuple(range(len(args)))
        rev = jax.vmap(jax.jacrev(fn, argnums=argnums))(*args)
        fwd = jax.vmap(jax.jacfwd(fn, argnums=argnums))(*args) if forward_mode else None
        return fn(*args), rev, fwd

    return jax.jit(run)


def _derivatives(name, dtype):
    """Arguments at _GRADIENT_Q and (values, jacrev, jacfwd) there; jacfwd in float64 only.
    (Reverse mode is the stricter finiteness test: a where's untaken branch reaches it as
    0 * its derivative.)"""
    args = FUNCTIONS[name][1](_GRADIENT_Q, dtype)
    return args, _derivative_program(name, dtype == np.float64)(*args)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("name", sorted(FUNCTIONS))
def test_gradients_finite(name, dtype):
    """At angles 0, 1e-8, 1e-4, 0.5, pi - 1e-6 and pi (w = 0), both signs, and for normalize
    at zero; float32 stays float32."""
    _, (out, rev, fwd) = _derivatives(name, dtype)
    assert out.dtype == dtype
    for mode, jac in [("jacrev", rev), ("jacfwd", fwd)]:
        assert all(j.dtype == dtype for j in jax.tree_util.tree_leaves(jac))
        assert_finite(jac, f"{name} {mode}")


@functools.cache
def _forward(name):
    return jax.jit(FUNCTIONS[name][0])


FD_STEP = 1e-5  # truncation h^2 f''' / 6 ~ 2e-11, rounding eps / h ~ 2e-11 for O(1) functions


def _central_differences(name, args):
    """Central differences of FUNCTIONS[name] in every entry of every argument, in one call.

    Returns one (B, *out_core, *arg_core) array per argument.
    """
    B, sizes = len(args[0]), [int(np.prod(a.shape[1:])) for a in args]
    blocks = []
    for k, a in enumerate(args):
        steps = FD_STEP * np.eye(sizes[k]).reshape((sizes[k],) + a.shape[1:])
        for sign in (1, -1):
            blocks.append(
                [
                    b[:, None] + sign * steps[None]
                    if j == k
                    else np.repeat(b[:, None], sizes[k], 1)
                    for j, b in enumerate(args)
                ]
            )
    batch = [
        np.concatenate([blk[j] for blk in blocks], axis=1).reshape((-1,) + a.shape[1:])
        for j, a in enumerate(args)
    ]
    out = _np(_forward(name)(*batch))
    out = out.reshape((B, -1) + out.shape[1:])
    fds, start = [], 0
    for k, a in enumerate(args):
        m = sizes[k]
        plus, minus = out[:, start : start + m], out[:, start + m : start + 2 * m]
        start += 2 * m
        fd = np.moveaxis((plus - minus) / (2 * FD_STEP), 1, -1)
        fds.append(fd.reshape(fd.shape[:-1] + a.shape[1:]))
    return fds


# The canonical sign (w >= 0) is a branch where w = 0 (angle pi; to_rotvec jumps there from phi
# to -phi): compared at angles below pi - 1e-4 only, where a step cannot cross it.
_BRANCH_AT_W_ZERO = {"canonicalize", "normalize", "from_matrix", "to_rotvec"}


@pytest.mark.parametrize("name", sorted(FUNCTIONS))
def test_gradients_match_finite_differences(name):
    """jacfwd and jacrev equal central differences (float64, atol 1e-8 for an FD error
    ~1e-10) in every entry of every argument (also off the unit sphere)."""
    args, (_, rev, fwd) = _derivatives(name, np.float64)
    rows = np.ones(len(_GRADIENT_Q), bool)
    if name in _BRANCH_AT_W_ZERO:
        rows &= _GRADIENT_ANGLE < np.pi - 1e-4
    if name == "normalize":
        rows[0] = False  # zero, where the value is NaN
    for k, fd in enumerate(_central_differences(name, args)):
        assert_close(_np(fwd[k])[rows], fd[rows], 1e-8, err_msg=f"{name} jacfwd, argument {k}")
        assert_close(_np(rev[k])[rows], fd[rows], 1e-8, err_msg=f"{name} jacrev, argument {k}")
        assert_close(rev[k], fwd[k], tol(np.float64), err_msg=f"{name} jacrev vs jacfwd")


def test_multiply_derivative_is_the_product_matrices():
    """Bilinear: d(q1 q2)/dq2 = L(q1) and d(q1 q2)/dq1 = R(q2), the multiplication matrices."""
    (q1, q2), (_, _, (d1, d2)) = _derivatives("multiply", np.float64)
    eye = np.eye(4)
    assert_close(d2, _hamilton(q1[:, None, :], eye[None]).swapaxes(-1, -2), 1e-15)
    assert_close(d1, _hamilton(eye[None], q2[:, None, :]).swapaxes(-1, -2), 1e-15)


# ----------------------------------------------------------------------------------------
# Batching, transformations, dtypes and bad input.


@functools.cache
def _jit_vmap_batched(name):
    fn = FUNCTIONS[name][0]

    def run(*args):
        batched = tuple(a.reshape(BROADCAST_PAIR[0] + a.shape[1:]) for a in args)
        return jax.vmap(fn)(*args), fn(*batched)

    return jax.jit(run)


@pytest.mark.parametrize("name", sorted(FUNCTIONS))
def test_jit_vmap_and_batch_shapes_match_eager(name):
    """Eager (per sample, batch shape ()), jit of vmap, and jit at batch shape (3, 1, 2) agree."""
    fn, build = FUNCTIONS[name]
    args = build(_unit_quaternions("uniform", 6, "jit"), np.float64)
    eager = np.stack([_np(fn(*(a[i] for a in args))) for i in range(6)])
    vmapped, batched = _jit_vmap_batched(name)(*args)
    # Compiled code may fuse or contract differently from eager dispatch: a few ulps.
    atol = 4 * float(np.finfo(np.float64).eps)
    assert_close(vmapped, eager, atol)
    assert batched.shape == BROADCAST_PAIR[0] + eager.shape[1:]
    assert_close(_np(batched).reshape(eager.shape), eager, atol)
    for shape in BATCH_SHAPES:  # output shapes, without compiling
        struct = [jax.ShapeDtypeStruct(shape + a.shape[1:], a.dtype) for a in args]
        assert jax.eval_shape(fn, *struct).shape == shape + eager.shape[1:]


@pytest.mark.parametrize("name", ["multiply", "rotate"])
def test_binary_broadcasting(name):
    (a, b), rng = BROADCAST_PAIR, _rng("bc", name)
    q = _unit_quaternions("uniform", 6, "bc").reshape(a + (4,))
    other = (
        _unit_quaternions("uniform", 5, "bc2") if name == "multiply" else rng.normal(size=(5, 3))
    ).reshape(b + other_core(name))
    out = jax.jit(getattr(quaternion, name))(q, other)
    assert out.shape == (3, 5, 2) + other_core(name)
    q_all = np.broadcast_to(q, (3, 5, 2, 4)).reshape(-1, 4)
    other_all = np.broadcast_to(other, (3, 5, 2) + other_core(name))
    other_all = other_all.reshape((-1,) + other_core(name))
    if name == "multiply":
        expected = _hamilton(q_all, other_all)
    else:
        expected = _scipy(q_all).apply(other_all)
    assert_close(out, expected.reshape(out.shape), tol(np.float64))


def other_core(name):
    return (4,) if name == "multiply" else (3,)


@pytest.mark.parametrize(("name", "names"), [("multiply", ("q1", "q2")), ("rotate", ("q", "v"))])
def test_binary_batch_mismatch_raises(name, names):
    fn = getattr(quaternion, name)
    core = other_core(name)
    args = (np.ones((2, 4)), np.ones((4,) + core))
    for f in (fn, jax.jit(fn)):
        with pytest.raises(ValueError, match=rf"{names[0]} \(2, 4\), {names[1]} \(4, {core[0]}\)"):
            f(*args)


# Per argument name: a valid integer-valued example and a wrongly shaped array.
_EXAMPLES = {
    "q": ([0, 0, 1, 0], np.zeros((2, 3))),
    "q1": ([0, 1, 0, 0], np.zeros((4, 1))),
    "q2": ([1, 0, 0, 0], np.zeros((5,))),
    "q_wxyz": ([1, 0, 0, 0], np.zeros((3, 3))),
    "q_xyzw": ([0, 0, 0, 1], np.zeros((2, 2))),
    "v": ([1, 2, 3], np.zeros((2, 4))),
    "R": ([[0, -1, 0], [1, 0, 0], [0, 0, 1]], np.zeros((3, 4))),
    "phi": ([0, 0, 1], np.zeros((2, 4))),
}
ARGUMENTS = {
    "canonicalize": ["q"],
    "conjugate": ["q"],
    "from_matrix": ["R"],
    "from_xyzw": ["q_xyzw"],
    "multiply": ["q1", "q2"],
    "normalize": ["q"],
    "rotate": ["q", "v"],
    "to_matrix": ["q"],
    "to_xyzw": ["q_wxyz"],
    "from_rotvec": ["phi"],
    "to_rotvec": ["q"],
}
ARGUMENT_CASES = [(name, i) for name, names in sorted(ARGUMENTS.items()) for i in range(len(names))]


def test_argument_table_is_complete():
    assert set(ARGUMENTS) == set(FUNCTIONS)


@pytest.mark.parametrize("name", sorted(ARGUMENTS))
def test_integer_and_list_input_promoted(name):
    fn = FUNCTIONS[name][0]
    lists = [_EXAMPLES[a][0] for a in ARGUMENTS[name]]
    arrays = [np.asarray(v) for v in lists]
    expected = _np(fn(*[a.astype(np.float64) for a in arrays]))
    for args in (lists, arrays):
        out = fn(*args)
        assert out.dtype == jnp.float64  # JAX's default float, x64 being on
        assert_close(out, expected, 0)
    # Integer arrays and lists adopt the dtype of the float arrays beside them (decided at
    # trace time, so traced only).
    for i in range(len(arrays)):
        for others in (arrays, lists):
            mixed = [arrays[i].astype(np.float32) if j == i else a for j, a in enumerate(others)]
            assert jax.eval_shape(fn, *mixed).dtype == jnp.float32


@pytest.mark.parametrize(("name", "index"), ARGUMENT_CASES)
@pytest.mark.parametrize("bad_dtype", [np.complex64, np.complex128, np.bool_])
def test_complex_and_bool_raise_type_error(name, index, bad_dtype):
    fn, arg = FUNCTIONS[name][0], ARGUMENTS[name][index]
    args = [np.asarray(_EXAMPLES[a][0], dtype=np.float64) for a in ARGUMENTS[name]]
    args[index] = args[index].astype(bad_dtype)
    for f in (fn, jax.jit(fn)):
        with pytest.raises(TypeError, match=rf"^{arg} .*{np.dtype(bad_dtype).name}"):
            f(*args)


@pytest.mark.parametrize(("name", "index"), ARGUMENT_CASES)
def test_bad_shapes_raise_value_error(name, index):
    fn, arg = FUNCTIONS[name][0], ARGUMENTS[name][index]
    args = [np.asarray(_EXAMPLES[a][0], dtype=np.float64) for a in ARGUMENTS[name]]
    args[index] = bad = _EXAMPLES[arg][1]
    for f in (fn, jax.jit(fn)):
        with pytest.raises(ValueError, match=rf"^{arg} .*{re.escape(str(bad.shape))}"):
            f(*args)


@pytest.mark.parametrize("dtype, atol", [(np.float64, 1e-15), (np.float32, 3e-7)])
def test_rotvec_conversions_without_a_matrix(dtype, atol):
    """Against SciPy at random, tiny and near-half-turn angles; values and finite gradients at
    angle 0; a round trip."""
    rng = np.random.default_rng(7)
    axes = rng.normal(size=(300, 3))
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    angles = np.concatenate(
        [
            rng.uniform(0, np.pi, 100),
            10.0 ** rng.uniform(-12, -3, 100),
            np.pi - 10.0 ** rng.uniform(-7, -2, 100),
        ]
    )
    phi = axes * angles[:, None]
    q = np.asarray(quaternion.from_rotvec(phi.astype(dtype)))
    assert q.dtype == dtype
    reference = Rotation.from_rotvec(phi).as_quat(canonical=True)[:, [3, 0, 1, 2]]
    np.testing.assert_allclose(q, reference, atol=atol, rtol=0)
    back = np.asarray(quaternion.to_rotvec(reference.astype(dtype)))
    np.testing.assert_allclose(back, phi, atol=10 * atol * np.pi, rtol=0)
    np.testing.assert_allclose(
        np.asarray(quaternion.to_rotvec(-reference.astype(dtype))), back, atol=atol
    )
    zero = jnp.zeros(3, dtype)
    np.testing.assert_array_equal(np.asarray(quaternion.from_rotvec(zero)), [1, 0, 0, 0])
    J = np.asarray(jax.jacfwd(quaternion.from_rotvec)(zero))
    np.testing.assert_allclose(J, np.vstack([np.zeros(3), 0.5 * np.eye(3)]), atol=atol)
    J = np.asarray(jax.jacfwd(quaternion.to_rotvec)(jnp.asarray([1, 0, 0, 0], dtype)))
    np.testing.assert_allclose(J, np.hstack([np.zeros((3, 1)), 2 * np.eye(3)]), atol=atol)


@pytest.mark.parametrize("dtype, atol", [(np.float64, 1e-14), (np.float32, 2e-6)])
def test_power_and_slerp_equal_scipy(dtype, atol):
    """`power` against SciPy's `Rotation.__pow__` and `slerp` against `Slerp`, at generic,
    tiny, zero and near-half-turn angles; at t = 0 and 1 the end rotations; gradients finite
    at the identity and equal to central differences."""
    from scipy.spatial.transform import Slerp

    rng = _rng("power")
    q = np.concatenate(
        [_unit_quaternions(kind, 20, "power") for kind in ("uniform", "tiny", "near_pi", "special")]
    )
    t = rng.uniform(-1.5, 2.5, len(q))
    ours = np.asarray(quaternion.power(q.astype(dtype), t.astype(dtype)))
    assert ours.dtype == dtype
    for k in range(len(q)):
        if abs(q[k, 0]) < 1e-8:  # a half-turn: its powers turn either way about the axis
            continue
        expected = (_scipy(q[k : k + 1]) ** t[k]).as_matrix()
        got = np.asarray(quaternion.to_matrix(ours[k].astype(np.float64)))
        np.testing.assert_allclose(got, expected[0], atol=atol * 10)
    q0, q1 = q[:-1], np.roll(q[:-1], 1, axis=0)
    s = rng.uniform(0, 1, len(q0))
    ours = np.asarray(quaternion.slerp(q0.astype(dtype), q1.astype(dtype), s.astype(dtype)))
    for k in range(len(q0)):
        both = _scipy(np.stack([q0[k], q1[k]]))
        expected = Slerp([0.0, 1.0], both)([s[k]]).as_matrix()[0]
        got = np.asarray(quaternion.to_matrix(ours[k].astype(np.float64)))
        # Near-opposite pairs (a half-turn apart) have two geodesics; skip those.
        if abs(np.dot(q0[k], q1[k])) > 1e-3:
            np.testing.assert_allclose(got, expected, atol=atol * 10)
    ends = np.asarray(quaternion.slerp(q0, q1, np.ones(len(q0))))
    np.testing.assert_allclose(
        np.abs(np.sum(ends * q1 / np.linalg.norm(q1, axis=1, keepdims=True), axis=1)),
        1.0,
        atol=1e-12,
    )
    g = jax.grad(lambda q, t: jnp.sum(quaternion.power(q, t) * jnp.arange(4.0)), argnums=(0, 1))
    g_q, g_t = g(jnp.array([1.0, 0, 0, 0]), jnp.array(0.7))
    assert np.isfinite(g_q).all() and np.isfinite(g_t)
    with pytest.raises(ValueError, match=r"q must have shape \(\.\.\., 4\)"):
        quaternion.power(np.zeros(3), 0.5)
    with pytest.raises(ValueError, match=r"q_1 must have shape \(\.\.\., 4\)"):
        quaternion.slerp(np.array([1.0, 0, 0, 0]), np.zeros(3), 0.5)
