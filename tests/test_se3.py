"""Tests for `jaxframes.se3`: twists `(v, omega)` (translation first) and rigid frames.

References are independent of jaxframes: `scipy.linalg.expm` / `logm` of the 4x4 Lie-algebra
matrix in float64, `mpmath.expm` / `logm` with 40 digits where float64 is not enough, the SE(3)
left Jacobian as the series `sum ad(xi)^n / (n + 1)!` (evaluated with `scipy.linalg.expm` of a
12x12 block matrix), adjoints assembled column by column from `vee(T hat(e_j) T^-1)` with the
NumPy inverse, and central finite differences for gradients.
"""

from __future__ import annotations

import math
import types

import jax
import jax.numpy as jnp
import mpmath
import numpy as np
import pytest
import scipy.linalg
from _samples import (
    BATCH_SHAPES,
    BROADCAST_PAIR,
    DELICATE_ANGLES,
    DTYPES,
    SAMPLE_KINDS,
    assert_close,
    assert_finite,
    rigid_frames,
    rodrigues,
    rotvecs,
    skew_np,
    tol,
    unit_vectors,
)

import jaxframes as jf
from jaxframes import se3
from jaxframes._numerics import small_angle_threshold

# The delicate rotation angles of the exp accuracy requirement, and the translation sizes.
EXP_ANGLES = (0.0, 1e-12, 1e-8, 1e-4, np.pi - 1e-6, np.pi)
TRANSLATION_SCALES = (1.0, 1e3, 1e6)
# Angles at which gradients must be finite (reverse mode; forward mode too in float64) ...
GRAD_ANGLES = (0.0, 1e-8, np.pi - 1e-6, np.pi)
# ... and where they must also agree with central differences (float64, away from pi).
FD_ANGLES = (0.0, 1e-8, 1e-4, 0.5, 2.0)
# Delicate angles below pi for the Jacobian definitions (log has its branch cut at pi).
JACOBIAN_ANGLES = tuple(a for a in DELICATE_ANGLES if a < np.pi - 1e-4) + (np.pi - 1e-3,)

EYE6 = np.eye(6)

# Compilation dominates the run time. Eager dispatch compiles each primitive once per shape and
# dtype and shares it between functions, so the accuracy tests call the functions eagerly on
# chunks of one fixed batch size (CHUNK, also the batch of test_gradients): after the first few
# calls nearly every primitive is already compiled. jit and vmap are tested separately
# (test_jit_vmap_eager_agree), and broadcasting on the library's own shapes (test_broadcasting_*).
CHUNK = 18
# Core (non-batch) ranks of each argument.
CORE_RANKS = {
    "hat": (1,),
    "vee": (2,),
    "exp": (1,),
    "log": (2,),
    "adjoint": (2,),
    "left_jacobian": (1,),
    "right_jacobian": (1,),
    "left_jacobian_inverse": (1,),
    "right_jacobian_inverse": (1,),
    "retract": (2, 1),
    "local": (2, 2),
    "interpolate": (2, 2, 0),
    "compose": (2, 2),
}


def chunked(fn, core_ranks):
    """fn evaluated eagerly on CHUNK-row slices of the broadcast, flattened batch of its args."""

    def call(*args):
        args = [np.asarray(a) for a in args]
        batches = [a.shape[: a.ndim - r] for a, r in zip(args, core_ranks, strict=True)]
        batch = np.broadcast_shapes(*batches)
        n = math.prod(batch)
        flat = [
            np.broadcast_to(a, batch + a.shape[a.ndim - r :]).reshape((n,) + a.shape[a.ndim - r :])
            for a, r in zip(args, core_ranks, strict=True)
        ]
        outs = []
        for start in range(0, n, CHUNK):
            rows = np.minimum(np.arange(start, start + CHUNK), n - 1)  # pad with the last row
            outs.append(fn(*(a[rows] for a in flat))[: n - start])
        out = jnp.concatenate(outs)
        return out.reshape(batch + out.shape[1:])

    return call


# Jitted, for the tests of the library's own broadcasting (one compile per shape each).
# The means and the sampler take sets and keys, not single frames: tests/test_averaging.py.
ELSEWHERE = {"mean", "sample_uniform"}
NAMES = tuple(n for n in se3.__all__ if n not in ELSEWHERE)
J = types.SimpleNamespace(**{name: jax.jit(getattr(se3, name)) for name in NAMES})
F = types.SimpleNamespace(
    **{name: chunked(getattr(se3, name), CORE_RANKS[name]) for name in NAMES},
    compose=chunked(jf.compose, CORE_RANKS["compose"]),
)


# ---------------------------------------------------------------------------------------------
# Float64 NumPy / SciPy / mpmath references (none of them uses jaxframes).


def hat_np(xi):
    xi = np.asarray(xi, dtype=np.float64)
    H = np.zeros(xi.shape[:-1] + (4, 4))
    H[..., :3, :3] = skew_np(xi[..., 3:])
    H[..., :3, 3] = xi[..., :3]
    return H


def vee_np(X):
    X = np.asarray(X, dtype=np.float64)
    omega = np.stack([X[..., 2, 1], X[..., 0, 2], X[..., 1, 0]], axis=-1)
    return np.concatenate([X[..., :3, 3], omega], axis=-1)


def expm_np(xi):
    """scipy.linalg.expm of the 4x4 hat matrices, float64."""
    return scipy.linalg.expm(hat_np(xi))


def expm_mp(xi, digits=40):
    """mpmath.expm of the 4x4 hat matrices with `digits` digits, rounded to float64."""
    xi = np.asarray(xi, dtype=np.float64)
    out = np.empty(xi.shape[:-1] + (4, 4))
    with mpmath.workdps(digits):
        for idx in np.ndindex(xi.shape[:-1]):
            E = mpmath.expm(mpmath.matrix(hat_np(xi[idx]).tolist()))
            out[idx] = np.array(E.tolist(), dtype=np.float64)
    return out


def logm_mp(T, digits=40):
    """Real mpmath.logm of 4x4 matrices with `digits` digits (only for angles below pi)."""
    T = np.asarray(T, dtype=np.float64)
    out = np.empty(T.shape)
    with mpmath.workdps(digits):
        for idx in np.ndindex(T.shape[:-2]):
            L = mpmath.logm(mpmath.matrix(T[idx].tolist()))
            assert max(abs(mpmath.im(x)) for x in L) < 1e-30
            out[idx] = np.array([[float(mpmath.re(x)) for x in row] for row in L.tolist()])
    return out


def rigid_np(R, t):
    R, t = np.asarray(R, dtype=np.float64), np.asarray(t, dtype=np.float64)
    T = np.zeros(np.broadcast_shapes(R.shape[:-2], t.shape[:-1]) + (4, 4))
    T[..., :3, :3], T[..., :3, 3], T[..., 3, 3] = R, t, 1
    return T


def ad_np(xi):
    """The 6x6 matrix of `ad(xi)` on `(v, omega)` twists: `[[hat(w), hat(v)], [0, hat(w)]]`."""
    xi = np.asarray(xi, dtype=np.float64)
    A = np.zeros(xi.shape[:-1] + (6, 6))
    A[..., :3, :3] = A[..., 3:, 3:] = skew_np(xi[..., 3:])
    A[..., :3, 3:] = skew_np(xi[..., :3])
    return A


def left_jacobian_np(xi):
    """`sum_n ad(xi)^n / (n + 1)!`, the upper-right block of `expm([[ad, I], [0, 0]])`."""
    A = ad_np(xi)
    M = np.zeros(A.shape[:-2] + (12, 12))
    M[..., :6, :6] = A
    M[..., :6, 6:] = EYE6
    return scipy.linalg.expm(M)[..., :6, 6:]


def adjoint_np(T):
    """Ad(T) column by column: column j is `vee(T hat(e_j) T^-1)`, NumPy inverse."""
    T = np.asarray(T, dtype=np.float64)
    T_inv = np.linalg.inv(T)
    cols = [vee_np(T @ hat_np(EYE6[j]) @ T_inv) for j in range(6)]
    return np.stack(cols, axis=-1)


# ---------------------------------------------------------------------------------------------
# Samples and comparison helpers.


def twists(rng, n, kind="uniform", scale=10.0):
    """(n, 6) float64 twists: rotation part of `kind` (see `rotvecs`), translation ~ N(0, scale)."""
    return np.concatenate([rng.normal(scale=scale, size=(n, 3)), rotvecs(rng, n, kind)], axis=-1)


def twists_at_angles(angles, scales=(1.0,), n_axes=2, seed=0):
    """(len(angles) * len(scales) * n_axes, 6) twists with exact rotation angles and |v| = scale."""
    rng = np.random.default_rng(seed)
    axes = unit_vectors(rng, (n_axes,))
    dirs = unit_vectors(rng, (n_axes,))
    rows = [
        np.concatenate([s * dirs[k], a * axes[k]])
        for a in angles
        for s in scales
        for k in range(n_axes)
    ]
    return np.stack(rows)


def rounded(x, dtype):
    """x rounded to dtype and back to float64: the reference input for a float32 computation."""
    return np.asarray(np.asarray(x).astype(dtype), dtype=np.float64)


def frame_errors(got, ref, floor=1.0, last_row=True):
    """(rotation, translation) errors: max abs error of the 3x3 block and the norm error of the
    translation relative to max(|t_ref|, floor). Checks got's last row is exactly [0 0 0 1]."""
    got, ref = np.asarray(got, dtype=np.float64), np.asarray(ref, dtype=np.float64)
    assert got.shape == ref.shape, (got.shape, ref.shape)
    if last_row:
        last = np.broadcast_to([0.0, 0, 0, 1], got.shape[:-1])
        np.testing.assert_array_equal(got[..., 3, :], last)
    rot = np.abs(got[..., :3, :3] - ref[..., :3, :3]).max(initial=0.0)
    scale = np.maximum(np.linalg.norm(ref[..., :3, 3], axis=-1), floor)
    trans = (np.linalg.norm(got[..., :3, 3] - ref[..., :3, 3], axis=-1) / scale).max(initial=0.0)
    return rot, trans


def assert_frames_close(got, ref, rtol, floor=1.0, last_row=True, err_msg=""):
    rot, trans = frame_errors(got, ref, floor, last_row)
    assert rot <= rtol, f"rotation error {rot:.3g} > {rtol:.3g} {err_msg}"
    assert trans <= rtol, f"relative translation error {trans:.3g} > {rtol:.3g} {err_msg}"
    return rot, trans


def assert_twists_close(got, ref, rtol, floor=1.0, err_msg=""):
    """omega within rtol absolutely, v within rtol relative to max(|v_ref|, floor)."""
    got, ref = np.asarray(got, dtype=np.float64), np.asarray(ref, dtype=np.float64)
    assert got.shape == ref.shape, (got.shape, ref.shape)
    w_err = np.abs(got[..., 3:] - ref[..., 3:]).max(initial=0.0)
    scale = np.maximum(np.linalg.norm(ref[..., :3], axis=-1), floor)
    v_err = (np.linalg.norm(got[..., :3] - ref[..., :3], axis=-1) / scale).max(initial=0.0)
    assert w_err <= rtol, f"omega error {w_err:.3g} > {rtol:.3g} {err_msg}"
    assert v_err <= rtol, f"relative v error {v_err:.3g} > {rtol:.3g} {err_msg}"
    return w_err, v_err


def assert_matrices_close(got, ref, rtol, err_msg=""):
    """Max abs error relative to max(1, max |ref|) per matrix (entries carry the scale of v)."""
    got, ref = np.asarray(got, dtype=np.float64), np.asarray(ref, dtype=np.float64)
    assert got.shape == ref.shape, (got.shape, ref.shape)
    scale = np.maximum(np.abs(ref).max(axis=(-2, -1)), 1.0)
    err = (np.abs(got - ref).max(axis=(-2, -1)) / scale).max(initial=0.0)
    assert err <= rtol, f"matrix error {err:.3g} > {rtol:.3g} {err_msg}"
    return err


def rotation_angles_np(T):
    """Rotation angles of frames, arccos((tr R - 1) / 2) in NumPy (fine away from 0 and pi)."""
    T = np.asarray(T, dtype=np.float64)
    return np.arccos(np.clip((np.trace(T[..., :3, :3], axis1=-2, axis2=-1) - 1) / 2, -1, 1))


def angles_of(xi):
    return np.linalg.norm(np.asarray(xi, dtype=np.float64)[..., 3:], axis=-1)


# ---------------------------------------------------------------------------------------------
# hat / vee


def test_hat_known_answer():
    got = F.hat(np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0]))
    expected = [[0, -6, 5, 1], [6, 0, -4, 2], [-5, 4, 0, 3], [0, 0, 0, 0]]
    np.testing.assert_array_equal(np.asarray(got), expected)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("batch", BATCH_SHAPES)
def test_hat_vee(dtype, batch):
    rng = np.random.default_rng(1)
    xi = rng.normal(size=batch + (6,)).astype(dtype)
    Xi = F.hat(xi)
    assert Xi.shape == batch + (4, 4) and Xi.dtype == dtype
    np.testing.assert_array_equal(np.asarray(Xi), hat_np(xi).astype(dtype))
    # hat(xi) acts on homogeneous points as p -> omega x p + v, on directions as omega x d.
    p = rng.normal(size=batch + (3,))
    p_h = np.concatenate([p, np.ones(batch + (1,))], axis=-1)
    expected = np.cross(xi[..., 3:], p) + xi[..., :3]
    assert_close(
        np.einsum("...ij,...j->...i", np.asarray(Xi, np.float64), p_h)[..., :3],
        expected,
        atol=tol(dtype),
    )
    back = F.vee(Xi)
    assert back.shape == batch + (6,) and back.dtype == dtype
    np.testing.assert_array_equal(np.asarray(back), xi)
    np.testing.assert_array_equal(np.asarray(F.vee(hat_np(xi).astype(dtype))), xi)


# ---------------------------------------------------------------------------------------------
# exp


@pytest.mark.parametrize("dtype", DTYPES)
def test_exp_delicate_angles_vs_mpmath(dtype):
    """Angles 0, 1e-12, 1e-8, 1e-4, pi - 1e-6, pi with |v| = 1, 1e3, 1e6, against mpmath."""
    xi = twists_at_angles(EXP_ANGLES, TRANSLATION_SCALES).astype(dtype)
    got = F.exp(xi)
    assert got.dtype == dtype and got.shape == xi.shape[:-1] + (4, 4)
    ref = expm_mp(rounded(xi, dtype))
    # Translations relative to |t_ref| itself (no floor): |t| >= 0.6 |v| on this grid.
    assert_frames_close(got, ref, tol(dtype), floor=0.0)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("kind", SAMPLE_KINDS + ("large",))
def test_exp_random_vs_scipy_expm(dtype, kind):
    rng = np.random.default_rng(2)
    xi = twists(rng, 64, kind).astype(dtype)
    got = F.exp(xi)
    assert got.dtype == dtype
    ref = expm_np(rounded(xi, dtype))
    assert_frames_close(got, ref, tol(dtype))


@pytest.mark.parametrize("dtype", DTYPES)
def test_exp_tiny_rotation_huge_translation(dtype):
    """omega = 1e-4 axis, v = 1e6 unit perpendicular to it: the translation is V v, not R v.

    A peer implementation that uses R in place of V is off by about theta |v| / 2 = 50 here.
    """
    rng = np.random.default_rng(3)
    axis = unit_vectors(rng)
    unit = np.cross(axis, unit_vectors(rng))
    unit /= np.linalg.norm(unit)
    xi = np.concatenate([1e6 * unit, 1e-4 * axis]).astype(dtype)
    xi64 = rounded(xi, dtype)
    ref = expm_mp(xi64)
    got = np.asarray(F.exp(xi), dtype=np.float64)
    t_ref = ref[:3, 3]
    rel_err = np.linalg.norm(got[:3, 3] - t_ref) / np.linalg.norm(t_ref)
    assert rel_err < tol(dtype), rel_err
    # The naive translation R v (with the exact R) misses by ~ theta |v| / 2 = 50: the check
    # above can fail.
    naive = ref[:3, :3] @ xi64[:3]
    naive_err = np.linalg.norm(naive - t_ref)
    assert 49 < naive_err < 51, naive_err
    # Float64 misses by ~1e-10, float32 by ~0.02 (its rounding of t, 6e-8 * 1e6).
    assert rel_err * np.linalg.norm(t_ref) < naive_err / 1000


@pytest.mark.parametrize("dtype", DTYPES)
def test_exp_is_rigid_and_exp_of_negative_is_inverse(dtype):
    rng = np.random.default_rng(4)
    xi = twists(rng, 32, "uniform").astype(dtype)
    T = np.asarray(F.exp(xi), dtype=np.float64)
    R = T[..., :3, :3]
    assert_close(np.swapaxes(R, -1, -2) @ R, np.broadcast_to(np.eye(3), R.shape), tol(dtype))
    assert_close(np.linalg.det(R), np.ones(len(xi)), tol(dtype))
    T_neg = np.asarray(F.exp(-xi), dtype=np.float64)
    # The product's translation R t' + t cancels to 0 from |t| ~ 17: relative to 20.
    assert_frames_close(T @ T_neg, np.broadcast_to(np.eye(4), T.shape), tol(dtype), floor=20.0)


# ---------------------------------------------------------------------------------------------
# log


@pytest.mark.parametrize("kind", ("uniform", "tiny", "small"))
def test_log_vs_mpmath_logm(kind):
    """Float64 log against a 40-digit matrix logarithm, away from pi."""
    rng = np.random.default_rng(5)
    T = rigid_frames(rng, 4, kind)
    T = T[rotation_angles_np(T) < np.pi - 0.1]
    ref = vee_np(logm_mp(T))
    assert_twists_close(F.log(T), ref, tol(np.float64))


@pytest.mark.parametrize("dtype", DTYPES)
def test_log_vs_scipy_logm(dtype):
    rng = np.random.default_rng(6)
    xi = twists(rng, 24, "uniform")
    xi = xi[angles_of(xi) < np.pi - 0.1]
    T = rounded(expm_np(xi), dtype)
    ref = vee_np(np.real(scipy.linalg.logm(T)))
    got = F.log(T.astype(dtype))
    assert got.dtype == dtype
    assert_twists_close(got, ref, tol(dtype))


def _round_trip_twists(dtype):
    """Twists with |omega| < pi (after rounding to dtype): random kinds and delicate angles."""
    rng = np.random.default_rng(7)
    parts = [twists(rng, 32, kind) for kind in ("uniform", "tiny", "small", "near_pi")]
    parts.append(twists_at_angles(EXP_ANGLES[:-1] + (1e-2, 0.5, 2.0), TRANSLATION_SCALES))
    xi = np.concatenate(parts).astype(dtype)
    return xi[angles_of(xi) < np.pi - 1e-7]


@pytest.mark.parametrize("dtype", DTYPES)
def test_log_exp_round_trip(dtype):
    xi = _round_trip_twists(dtype)
    got = F.log(F.exp(xi))
    assert got.dtype == dtype
    ref = rounded(xi, dtype)
    assert_twists_close(got, ref, tol(dtype))


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("kind", SAMPLE_KINDS)
def test_exp_log_round_trip(dtype, kind):
    """exp(log(T)) == T for rigid frames of every kind, half-turns (exactly pi) included."""
    rng = np.random.default_rng(8)
    T = rounded(rigid_frames(rng, 32, kind), dtype)
    xi = F.log(T.astype(dtype))
    assert xi.dtype == dtype
    assert np.all(angles_of(xi) <= np.pi + 4 * tol(dtype))
    assert_frames_close(F.exp(xi), T, tol(dtype))


@pytest.mark.parametrize("dtype", DTYPES)
def test_log_at_exactly_pi(dtype):
    """A half turn: either sign of omega is correct, and exp of the answer is the input."""
    rng = np.random.default_rng(9)
    axes = unit_vectors(rng, (6,))
    T = rounded(rigid_np(rodrigues(np.pi * axes), rng.normal(scale=1e3, size=(6, 3))), dtype)
    xi = np.asarray(F.log(T.astype(dtype)), dtype=np.float64)
    assert_finite(xi)
    assert_close(angles_of(xi), np.full(6, np.pi), atol=4 * tol(dtype))
    sign = np.sign(np.sum(xi[:, 3:] * axes, axis=-1, keepdims=True))
    assert_close(sign * xi[:, 3:], np.pi * axes, atol=4 * tol(dtype))
    assert_frames_close(F.exp(xi.astype(dtype)), T, tol(dtype))


# ---------------------------------------------------------------------------------------------
# adjoint


def _frames_and_twists(rng, n, dtype):
    kinds = ("uniform", "tiny", "near_pi", "delicate")
    T = np.concatenate([rigid_frames(rng, n, kind) for kind in kinds])
    xi = twists(rng, len(T), "uniform")
    return rounded(T, dtype), rounded(xi, dtype)


@pytest.mark.parametrize("dtype", DTYPES)
def test_adjoint_vs_conjugation(dtype):
    rng = np.random.default_rng(10)
    T, xi = _frames_and_twists(rng, 9, dtype)
    Ad = F.adjoint(T.astype(dtype))
    assert Ad.dtype == dtype and Ad.shape == T.shape[:-2] + (6, 6)
    # The adjoint's entries carry |t| ~ 17; compare relative to the largest entry.
    assert_matrices_close(Ad, adjoint_np(T), tol(dtype))
    Ad_xi = np.einsum("...ij,...j->...i", np.asarray(Ad, np.float64), xi)
    ref = vee_np(T @ hat_np(xi) @ np.linalg.inv(T))
    # Each entry is a sum of 6 products: relative to the sum of their magnitudes.
    bound = np.einsum("...ij,...j->...i", np.abs(adjoint_np(T)), np.abs(xi))
    assert_close(Ad_xi / bound, ref / bound, atol=tol(dtype))


@pytest.mark.parametrize("dtype", DTYPES)
def test_adjoint_is_homomorphism(dtype):
    rng = np.random.default_rng(11)
    T1, _ = _frames_and_twists(rng, 6, dtype)
    T2, _ = _frames_and_twists(rng, 6, dtype)

    def Ad(T):
        return np.asarray(F.adjoint(T.astype(dtype)), np.float64)

    assert_matrices_close(Ad(T1 @ T2), Ad(T1) @ Ad(T2), tol(dtype))
    assert_matrices_close(Ad(np.linalg.inv(T1)), np.linalg.inv(Ad(T1)), tol(dtype))


@pytest.mark.parametrize("dtype", DTYPES)
def test_adjoint_moves_exp_across(dtype):
    """T exp(xi) == exp(Ad(T) xi) T."""
    rng = np.random.default_rng(12)
    T, xi = _frames_and_twists(rng, 6, dtype)
    xi = rounded(0.2 * xi, dtype)  # |Ad(T) xi| stays moderate: exp well conditioned
    Ad_xi = np.einsum("...ij,...j->...i", adjoint_np(T), xi)
    lhs = T @ expm_np(xi)
    rhs = expm_np(Ad_xi) @ T
    assert_frames_close(lhs, rhs, tol(dtype), last_row=False)  # the identity, on references
    got_lhs = np.asarray(F.compose(T.astype(dtype), F.exp(xi.astype(dtype))), np.float64)
    Ad = F.adjoint(T.astype(dtype))
    got_Ad_xi = jnp.einsum("...ij,...j->...i", Ad, jnp.asarray(xi.astype(dtype)))
    got_rhs = np.asarray(F.compose(F.exp(got_Ad_xi), T.astype(dtype)), np.float64)
    # Products of frames with |t| ~ 20: errors relative to 20 rather than to |t|.
    assert_frames_close(got_lhs, lhs, tol(dtype), floor=20.0)
    assert_frames_close(got_rhs, lhs, tol(dtype), floor=20.0)


# ---------------------------------------------------------------------------------------------
# Jacobians


def _jacobian_twists(n_random=16):
    """The JACOBIAN_ANGLES with |v| = 1 and 10, and random twists (|v| ~ 5)."""
    rng = np.random.default_rng(13)
    return np.concatenate(
        [twists_at_angles(JACOBIAN_ANGLES, (1.0, 10.0), n_axes=1), twists(rng, n_random, scale=3.0)]
    )


@pytest.mark.parametrize("dtype", DTYPES)
def test_jacobians_vs_series(dtype):
    xi = _jacobian_twists().astype(dtype)
    xi = np.concatenate([xi, twists_at_angles((np.pi,), (1.0, 10.0)).astype(dtype)])
    x64 = rounded(xi, dtype)
    Jl_ref = left_jacobian_np(x64)
    Jr_ref = left_jacobian_np(-x64)
    cases = {
        "left_jacobian": (F.left_jacobian, Jl_ref),
        "right_jacobian": (F.right_jacobian, Jr_ref),
        "left_jacobian_inverse": (F.left_jacobian_inverse, np.linalg.inv(Jl_ref)),
        "right_jacobian_inverse": (F.right_jacobian_inverse, np.linalg.inv(Jr_ref)),
    }
    for name, (fn, ref) in cases.items():
        got = fn(xi)
        assert got.dtype == dtype and got.shape == xi.shape[:-1] + (6, 6), name
        # Entries of the Q block are ~ |v|; errors are relative to the largest entry.
        assert_matrices_close(got, ref, tol(dtype), err_msg=name)


def _jacobian_at_zero(f, x):
    """(n, 6, 6) Jacobians of f: (n, 6) -> (n, 6) at d = 0, one forward-mode column at a time."""
    zeros = jnp.zeros_like(x)
    cols = [
        jax.jvp(f, (zeros,), (jnp.broadcast_to(zeros[0].at[j].set(1), x.shape),))[1]
        for j in range(6)
    ]
    return jnp.stack(cols, axis=-1)


def _right_jacobian_by_autodiff(x):
    T = se3.exp(x)
    return _jacobian_at_zero(lambda d: se3.local(T, se3.exp(x + d)), x)


def _left_jacobian_by_autodiff(x):
    T_inv = jnp.linalg.inv(se3.exp(x))  # a general inverse, not jaxframes' rigid one
    return _jacobian_at_zero(lambda d: se3.log(jnp.matmul(se3.exp(x + d), T_inv)), x)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("which", ("left", "right"))
def test_jacobians_vs_autodiff_of_definition(which, dtype):
    """Jr = d/dd local(exp(xi), exp(xi + d)), Jl = d/dd log(exp(xi + d) exp(xi)^-1) at d = 0."""
    xi = _jacobian_twists(n_random=CHUNK - 2 * len(JACOBIAN_ANGLES)).astype(dtype)
    if which == "right":
        got, by_autodiff = F.right_jacobian(xi), _right_jacobian_by_autodiff
    else:
        got, by_autodiff = F.left_jacobian(xi), _left_jacobian_by_autodiff
    ref = chunked(by_autodiff, (1,))(xi)
    assert ref.dtype == dtype
    assert_matrices_close(got, ref, tol(dtype))


@pytest.mark.parametrize("dtype", DTYPES)
def test_exp_and_jacobians_at_the_taylor_switch(dtype):
    """Just below and above the angle where the coefficients switch from Taylor series to closed
    forms: the closed forms are least accurate there (cancellation in t - sin t etc.)."""
    switch = small_angle_threshold(dtype)
    angles = (switch * (1 - 1e-3), switch * (1 + 1e-3), 1.5 * switch, 2 * switch)
    xi = twists_at_angles(angles, (1.0, 10.0, 1e3), n_axes=1).astype(dtype)
    x64 = rounded(xi, dtype)
    assert_frames_close(F.exp(xi), expm_mp(x64), tol(dtype), floor=0.0)
    Jl, Jr = left_jacobian_np(x64), left_jacobian_np(-x64)
    assert_matrices_close(F.left_jacobian(xi), Jl, tol(dtype))
    assert_matrices_close(F.right_jacobian(xi), Jr, tol(dtype))
    assert_matrices_close(F.left_jacobian_inverse(xi), np.linalg.inv(Jl), tol(dtype))
    assert_matrices_close(F.right_jacobian_inverse(xi), np.linalg.inv(Jr), tol(dtype))
    assert_twists_close(F.log(F.exp(xi)), x64, tol(dtype))


@pytest.mark.parametrize("dtype", DTYPES)
def test_jacobian_identities(dtype):
    xi = _jacobian_twists().astype(dtype)
    xi = np.concatenate([xi, twists_at_angles((np.pi,), (1.0, 10.0)).astype(dtype)])
    Jl, Jr = F.left_jacobian(xi), F.right_jacobian(xi)
    assert_matrices_close(Jl, F.right_jacobian(-xi), tol(dtype) / 100)
    assert_matrices_close(Jr, F.left_jacobian(-xi), tol(dtype) / 100)
    eye = np.broadcast_to(EYE6, Jl.shape)
    for J, J_inv in ((Jl, F.left_jacobian_inverse(xi)), (Jr, F.right_jacobian_inverse(xi))):
        J, J_inv = np.asarray(J, np.float64), np.asarray(J_inv, np.float64)
        assert_matrices_close(J @ J_inv, eye, tol(dtype))
        assert_matrices_close(J_inv @ J, eye, tol(dtype))
    # Ad(exp(xi)) = Jl Jr^-1 (Barfoot 2017, eq 7.94 with exp(xi) = exp(xi) exp(xi) exp(-xi)).
    Ad = np.asarray(F.adjoint(F.exp(xi)), np.float64)
    JlJr_inv = np.asarray(Jl, np.float64) @ np.asarray(F.right_jacobian_inverse(xi), np.float64)
    assert_matrices_close(Ad, JlJr_inv, tol(dtype))


# ---------------------------------------------------------------------------------------------
# retract / local / interpolate


def _relative_frames(rng, dtype, kinds=SAMPLE_KINDS, n=8):
    """Pairs (T_0, T_1) whose relative rotation is of each kind (half turns included)."""
    T_0 = np.concatenate([rigid_frames(rng, n) for _ in kinds])
    T_01 = np.concatenate([rigid_frames(rng, n, kind) for kind in kinds])
    return rounded(T_0, dtype), rounded(T_0 @ T_01, dtype)


@pytest.mark.parametrize("dtype", DTYPES)
def test_retract_is_right_perturbation(dtype):
    rng = np.random.default_rng(20)
    T = rounded(np.concatenate([rigid_frames(rng, 8, kind) for kind in SAMPLE_KINDS]), dtype)
    delta = rounded(twists(rng, len(T), "uniform", scale=2.0), dtype)
    got = F.retract(T.astype(dtype), delta.astype(dtype))
    assert got.dtype == dtype
    # t = R t_delta' + t_T: the error is relative to |t_T| + |t_delta'| ~ 20, not to |t|.
    assert_frames_close(got, T @ expm_np(delta), tol(dtype), floor=20.0)


@pytest.mark.parametrize("dtype", DTYPES)
def test_retract_local_round_trips(dtype):
    rng = np.random.default_rng(21)
    T_0, T_1 = _relative_frames(rng, dtype)
    d = F.local(T_0.astype(dtype), T_1.astype(dtype))
    assert d.dtype == dtype
    # Products of frames with |t| ~ 20: errors relative to 20, as in the test above.
    assert_frames_close(F.retract(T_0.astype(dtype), d), T_1, tol(dtype), floor=20.0)
    delta = rounded(_round_trip_twists(dtype), dtype)[: len(T_0)]
    T = rounded(T_0[: len(delta)], dtype)
    back = F.local(T.astype(dtype), F.retract(T.astype(dtype), delta.astype(dtype)))
    # v = Jl^-1(omega) (R^T (t_1 - t_0)): cancellation of |t| ~ 20 into |v|.
    assert_twists_close(back, delta, tol(dtype), floor=20.0)


def test_local_vs_mpmath_logm():
    rng = np.random.default_rng(22)
    T_0, T_1 = _relative_frames(rng, np.float64, kinds=("uniform", "small"), n=3)
    T_01 = np.linalg.inv(T_0) @ T_1
    keep = rotation_angles_np(T_01) < np.pi - 0.1
    ref = vee_np(logm_mp(T_01[keep]))
    got = F.local(T_0[keep], T_1[keep])
    assert_twists_close(got, ref, tol(np.float64))


@pytest.mark.parametrize("dtype", DTYPES)
def test_interpolate_endpoints_and_midpoint(dtype):
    rng = np.random.default_rng(23)
    T_0, T_1 = _relative_frames(rng, dtype)
    T_0, T_1 = T_0.astype(dtype), T_1.astype(dtype)
    n = len(T_0)
    s0, s1, half = (np.full(n, x, dtype=dtype) for x in (0.0, 1.0, 0.5))
    # Frames of |t| ~ 20 composed with exp of local: errors relative to 20, not to |t|.
    assert_frames_close(F.interpolate(T_0, T_1, s0), rounded(T_0, dtype), tol(dtype), floor=20.0)
    assert_frames_close(F.interpolate(T_0, T_1, s1), rounded(T_1, dtype), tol(dtype), floor=20.0)
    # Midpoint: half of the twist from T_0 to T_1, away from half turns (where its sign flips).
    d = np.asarray(F.local(T_0, T_1), np.float64)
    keep = angles_of(d) < np.pi - 1e-3
    mid = F.interpolate(T_0, T_1, half)
    twice = 2 * np.asarray(F.local(T_0, mid), np.float64)
    assert_twists_close(twice[keep], d[keep], tol(dtype), floor=20.0)
    # Both halves are the same step: local(T_0, mid) == local(mid, T_1).
    assert_twists_close(F.local(mid, T_1)[keep], twice[keep] / 2, tol(dtype), floor=20.0)


def test_interpolate_vs_scipy():
    rng = np.random.default_rng(24)
    T_0, T_1 = _relative_frames(rng, np.float64, kinds=("uniform", "small"), n=6)
    s = rng.uniform(-0.5, 1.5, len(T_0))
    L = np.real(scipy.linalg.logm(np.linalg.inv(T_0) @ T_1))
    keep = angles_of(vee_np(L)) < np.pi - 0.1
    ref = T_0 @ scipy.linalg.expm(s[:, None, None] * L)
    got = F.interpolate(T_0, T_1, s)
    assert_frames_close(got[keep], ref[keep], tol(np.float64), floor=20.0)


@pytest.mark.parametrize("dtype", DTYPES)
def test_interpolate_broadcasts_s(dtype):
    rng = np.random.default_rng(25)
    T_0, T_1 = (x[0].astype(dtype) for x in _relative_frames(rng, dtype, kinds=("uniform",)))
    s = np.linspace(-0.25, 1.25, 7).astype(dtype)
    got = J.interpolate(T_0, T_1, s)
    assert got.shape == (7, 4, 4) and got.dtype == dtype
    each = F.interpolate(np.broadcast_to(T_0, (7, 4, 4)), np.broadcast_to(T_1, (7, 4, 4)), s)
    assert_frames_close(got, each, tol(dtype), floor=20.0)
    # A Python float s keeps the frames' dtype (traced only, no compilation).
    assert jax.eval_shape(lambda a, b: se3.interpolate(a, b, 0.5), T_0, T_1).dtype == dtype


# ---------------------------------------------------------------------------------------------
# Gradients: finite at 0 and pi (both dtypes, reverse and forward mode), equal to central
# differences in float64 away from pi.


def _grad_inputs(angles, seed=30):
    """Per-case float64 arguments (batched over the sample axis) at rotation angles `angles`."""
    rng = np.random.default_rng(seed)
    xi = twists_at_angles(angles, (2.0,), n_axes=2, seed=seed)
    n = len(xi)
    X = rigid_np(rodrigues(xi[:, 3:]), xi[:, :3])  # exact rotation angle, pi included
    T_0 = rigid_frames(rng, n, scale=2.0)
    T = rigid_frames(rng, n, scale=2.0)
    s = np.full(n, 0.3)
    return {
        "hat": (xi,),
        "vee": (hat_np(xi),),
        "exp": (xi,),
        "log": (X,),
        "adjoint": (X,),
        "left_jacobian": (xi,),
        "right_jacobian": (xi,),
        "left_jacobian_inverse": (xi,),
        "right_jacobian_inverse": (xi,),
        "retract": (T, xi),
        "local": (T_0, T_0 @ X),
        "interpolate": (T_0, T_0 @ X, s),
    }


GRAD_CASES = NAMES


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("name", GRAD_CASES)
def test_gradients(name, dtype):
    """Reverse mode finite at 0, 1e-8, pi - 1e-6, pi in both dtypes; float64 also forward mode,
    and both equal to central differences away from pi.

    Every argument is perturbed at once along a random direction `d` per sample. Forward mode
    `J d` is compared with central differences of `f` along `d`, and reverse mode through
    `<grad <W, f>, d> == <W, J d>`. Calls are eager on one batch size (CHUNK) for every function,
    so their primitives compile once for all of them. (Forward mode in float32 is exercised at
    delicate angles by test_jacobians_vs_autodiff_of_definition.)
    """
    fn = getattr(se3, name)
    args = tuple(a.astype(dtype) for a in _grad_inputs(GRAD_ANGLES + FD_ANGLES)[name])
    rng = np.random.default_rng(50)
    dirs = tuple(rng.normal(size=a.shape).astype(dtype) for a in args)
    W = rng.normal(size=jax.eval_shape(fn, *args).shape).astype(dtype)

    def projection(*a):  # sum over the batch of <W, f>: samples are independent
        return jnp.sum(fn(*a) * W)

    grads = jax.grad(projection, argnums=tuple(range(len(args))))(*args)
    assert_finite(grads, f"{name} reverse mode, {dtype.__name__}")
    assert all(g.dtype == dtype for g in grads)
    if dtype != np.float64:
        return
    _, tangent = jax.jvp(fn, args, dirs)
    assert_finite(tangent, f"{name} forward mode")

    def per_sample(x):
        return np.sum(x, axis=tuple(range(1, x.ndim)))

    tangent = np.asarray(tangent)
    fwd = per_sample(tangent * W)
    rev = sum(per_sample(np.asarray(g) * d) for g, d in zip(grads, dirs, strict=True))
    scale = per_sample(np.abs(tangent * W)) + 1
    # Reverse and forward mode are the same derivative: equal up to rounding of the sums.
    assert_close(rev / scale, fwd / scale, atol=tol(dtype), err_msg=name)
    h = 1e-6
    plus = fn(*(a + h * d for a, d in zip(args, dirs, strict=True)))
    minus = fn(*(a - h * d for a, d in zip(args, dirs, strict=True)))
    fd = (np.asarray(plus) - np.asarray(minus)) / (2 * h)
    rows = slice(2 * len(GRAD_ANGLES), None)  # the FD_ANGLES rows (2 axes per angle)
    # Central differences with h = 1e-6 are accurate to about eps |f| / h + h^2 |f3| (f3 the
    # third derivative), ~ 1e-9 for |f| ~ 10: compare at 1e-7 of the largest entry.
    scale = max(1.0, float(np.abs(fd[rows]).max()))
    assert_close(tangent[rows], fd[rows], atol=1e-7 * scale, err_msg=name)


# ---------------------------------------------------------------------------------------------
# Broadcasting, jit / vmap, dtypes


def test_broadcasting_retract_local_interpolate():
    rng = np.random.default_rng(40)
    shape_a, shape_b = BROADCAST_PAIR
    full = np.broadcast_shapes(shape_a, shape_b)
    n_a, n_b = math.prod(shape_a), math.prod(shape_b)
    T_a = rigid_frames(rng, n_a).reshape(shape_a + (4, 4))
    T_b = rigid_frames(rng, n_b).reshape(shape_b + (4, 4))
    d_b = twists(rng, n_b, scale=2.0).reshape(shape_b + (6,))
    s_a = rng.uniform(size=shape_a)

    def flat(x, core):
        x = np.asarray(x)
        return np.broadcast_to(x, full + x.shape[x.ndim - core :]).reshape((-1,) + x.shape[-core:])

    got = J.retract(T_a, d_b)
    assert got.shape == full + (4, 4)
    ref = flat(T_a, 2) @ expm_np(flat(d_b, 1))
    assert_frames_close(np.asarray(got).reshape(-1, 4, 4), ref, tol(np.float64), floor=20.0)

    got = J.local(T_a, T_b)
    assert got.shape == full + (6,)
    each = F.local(flat(T_a, 2), flat(T_b, 2))
    assert_close(np.asarray(got).reshape(-1, 6), each, atol=tol(np.float64))

    for s in (0.25, s_a):
        got = J.interpolate(T_a, T_b, s)
        assert got.shape == full + (4, 4)
        s_flat = np.broadcast_to(s, full).reshape(-1)
        each = F.interpolate(flat(T_a, 2), flat(T_b, 2), s_flat)
        assert_close(np.asarray(got).reshape(-1, 4, 4), each, atol=tol(np.float64))

    # Fewer batch axes on one side are padded with leading ones (no implicit rank promotion).
    cases = [
        (se3.retract, (T_a[0, 0, 0], d_b), shape_b + (4, 4)),
        (se3.retract, (T_a, d_b[0, 0, 0]), shape_a + (4, 4)),
        (se3.local, (T_a[0, 0, 0], T_b), shape_b + (6,)),
        (se3.local, (T_a, T_b[0, 0]), shape_a + (6,)),
        (se3.interpolate, (T_a, T_b[0, 0, 0], s_a[0]), shape_a + (4, 4)),
        (se3.interpolate, (T_a[0, 0, 0], T_b[0, 0, 0], s_a), shape_a + (4, 4)),
    ]
    for fn, args, shape in cases:
        assert jax.eval_shape(fn, *args).shape == shape, fn.__name__


OUT_SHAPES = {
    "hat": (4, 4),
    "vee": (6,),
    "exp": (4, 4),
    "log": (6,),
    "adjoint": (6, 6),
    "left_jacobian": (6, 6),
    "right_jacobian": (6, 6),
    "left_jacobian_inverse": (6, 6),
    "right_jacobian_inverse": (6, 6),
    "retract": (4, 4),
    "local": (6,),
    "interpolate": (4, 4),
}


def _sample_args(name, batch, seed=41):
    """Float64 arguments of `name` with leading shape `batch`, rotation angles 0, 0.5, 2, pi."""
    n = math.prod(batch)
    args = _grad_inputs((0.0, 0.5, 2.0, np.pi), seed=seed)[name]
    return tuple(np.resize(a, (n,) + a.shape[1:]).reshape(batch + a.shape[1:]) for a in args)


@pytest.mark.parametrize("name", NAMES)
def test_jit_vmap_eager_agree(name):
    """Eager on a batch == jit(vmap(fn)) per sample (a (3, 1, 2) batch: test_broadcasting_*)."""
    fn = getattr(se3, name)
    args = _sample_args(name, (CHUNK,))
    eager = np.asarray(fn(*args))
    assert eager.shape == (CHUNK,) + OUT_SHAPES[name]
    scale = max(1.0, float(np.abs(eager).max()))
    # XLA may fuse and reorder differently under jit: a few ulps of the largest entry.
    assert_close(jax.jit(jax.vmap(fn))(*args), eager, atol=tol(np.float64) * scale)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("name", NAMES)
def test_output_shapes_and_dtypes(name, dtype):
    """Every batch shape gives batch + core shape, in the input dtype (traced only)."""
    fn = getattr(se3, name)
    for batch in BATCH_SHAPES:
        args = tuple(a.astype(dtype) for a in _sample_args(name, batch))
        out = jax.eval_shape(fn, *args)
        assert out.shape == batch + OUT_SHAPES[name] and out.dtype == dtype, batch
    flat_args = tuple(a.astype(dtype) for a in _sample_args(name, (5,)))
    out = jax.eval_shape(jax.vmap(fn), *flat_args)
    assert out.shape == (5,) + OUT_SHAPES[name] and out.dtype == dtype


def test_integers_and_lists_are_promoted():
    """Integer arrays, lists and Python scalars become the default float (traced only)."""
    default = jnp.zeros(()).dtype  # float64 here (x64 on)
    eye = np.eye(4, dtype=np.int32)
    zero = [0, 0, 0, 0, 0, 0]
    calls = {
        "hat": lambda: se3.hat(np.arange(6)),
        "vee": lambda: se3.vee(np.zeros((4, 4), dtype=np.int64)),
        "exp": lambda: se3.exp(zero),
        "log": lambda: se3.log(eye),
        "adjoint": lambda: se3.adjoint(eye.tolist()),
        "left_jacobian": lambda: se3.left_jacobian(zero),
        "right_jacobian_inverse": lambda: se3.right_jacobian_inverse(np.zeros(6, dtype=np.int8)),
        "retract": lambda: se3.retract(eye, zero),
        "local": lambda: se3.local(eye, eye.tolist()),
        "interpolate": lambda: se3.interpolate(eye, eye, 1),
    }
    for name, call in calls.items():
        assert jax.eval_shape(call).dtype == default, name
    # Values, with the lists and integer arrays as constants of one compiled function.
    exp_of_list, log_of_ints = jax.jit(lambda: (se3.exp(zero), se3.log(eye)))()
    np.testing.assert_array_equal(np.asarray(exp_of_list), np.eye(4))
    np.testing.assert_array_equal(np.asarray(log_of_ints), np.zeros(6))
    # A float32 array fixes the dtype; lists and Python scalars adopt it.
    T32 = np.eye(4, dtype=np.float32)
    assert jax.eval_shape(lambda T: se3.retract(T, zero), T32).dtype == np.float32
    out = jax.eval_shape(lambda T: se3.interpolate(T, np.eye(4).tolist(), 0.5), T32)
    assert out.dtype == np.float32


_T = np.eye(4)
_XI = np.zeros(6)
BAD_SHAPES = [
    ("hat", (np.zeros(3),), "xi", (3,)),
    ("vee", (np.zeros((3, 3)),), "Xi", (3, 3)),
    ("exp", (np.zeros((2, 3)),), "xi", (2, 3)),
    ("log", (np.zeros((3, 4)),), "T", (3, 4)),
    ("adjoint", (np.zeros(16),), "T", (16,)),
    ("left_jacobian", (np.zeros(7),), "xi", (7,)),
    ("right_jacobian", (np.zeros((6, 1)),), "xi", (6, 1)),
    ("left_jacobian_inverse", (np.zeros(()),), "xi", ()),
    ("right_jacobian_inverse", (np.zeros(3),), "xi", (3,)),
    ("retract", (np.zeros((4, 3)), _XI), "T", (4, 3)),
    ("retract", (_T, np.zeros(3)), "delta", (3,)),
    ("local", (np.zeros((3, 3)), _T), "T_0", (3, 3)),
    ("local", (_T, np.zeros((4,))), "T_1", (4,)),
    ("interpolate", (np.zeros((4, 5)), _T, 0.5), "T_0", (4, 5)),
    ("interpolate", (_T, np.zeros((5, 4)), 0.5), "T_1", (5, 4)),
    # Batch axes that do not broadcast name every argument and its shape.
    ("retract", (np.zeros((3, 4, 4)), np.zeros((5, 6))), "delta", (5, 6)),
    ("local", (np.zeros((3, 4, 4)), np.zeros((2, 4, 4))), "T_1", (2, 4, 4)),
    ("interpolate", (np.zeros((3, 4, 4)), _T, np.zeros(5)), "s", (5,)),
]


@pytest.mark.parametrize(("name", "args", "arg_name", "shape"), BAD_SHAPES)
def test_bad_shapes_raise(name, args, arg_name, shape):
    fn = getattr(se3, name)
    for f in (fn, jax.jit(fn)):
        with pytest.raises(ValueError, match=arg_name) as info:
            f(*args)
        assert str(shape) in str(info.value)


BAD_DTYPES = [
    ("hat", lambda x: (x(6),), "xi"),
    ("vee", lambda x: (x((4, 4)),), "Xi"),
    ("exp", lambda x: (x(6),), "xi"),
    ("log", lambda x: (x((4, 4)),), "T"),
    ("adjoint", lambda x: (x((4, 4)),), "T"),
    ("left_jacobian", lambda x: (x(6),), "xi"),
    ("right_jacobian_inverse", lambda x: (x(6),), "xi"),
    ("retract", lambda x: (_T, x(6)), "delta"),
    ("retract", lambda x: (x((4, 4)), _XI), "T"),
    ("local", lambda x: (_T, x((4, 4))), "T_1"),
    ("interpolate", lambda x: (_T, _T, x(())), "s"),
]


@pytest.mark.parametrize("dtype", (np.bool_, np.complex64, np.complex128))
@pytest.mark.parametrize(("name", "make_args", "arg_name"), BAD_DTYPES)
def test_bad_dtypes_raise(name, make_args, arg_name, dtype):
    args = make_args(lambda shape: np.zeros(shape, dtype=dtype))
    with pytest.raises(TypeError, match=arg_name):
        getattr(se3, name)(*args)
