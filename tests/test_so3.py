"""Tests of `jaxframes.so3` (Euler angles are in test_euler.py).

References are independent of jaxframes: SciPy's `Rotation` and `Slerp`, float64 NumPy (SVD,
Gram-Schmidt, closed-form Jacobians) and mpmath at 60 digits (the coefficient functions of
Rodrigues' formula and of the Jacobians). Float32 results are compared with the float64 reference
computed from the same float32-rounded inputs.

Speed: compilation dominates, so every compiled function is created once at module level (or
cached) and called on batches of a few fixed sizes, and eager calls use batch shape () only.
"""

from __future__ import annotations

import functools
import re
import zlib

import jax
import jax.numpy as jnp
import mpmath
import numpy as np
import pytest
from _samples import (
    BATCH_SHAPES,
    BROADCAST_PAIR,
    DELICATE_ANGLES,
    DTYPES,
    SAMPLE_KINDS,
    assert_close,
    assert_finite,
    assert_quaternions_close,
    rotation_matrices,
    rotvecs,
    skew_np,
    tol,
    unit_vectors,
)
from scipy.spatial.transform import Rotation, Slerp

from jaxframes import so3
from jaxframes._numerics import small_angle_threshold

N = 4000  # samples per kind in the accuracy tests

# The delicate angles, plus both sides of the Taylor switch points (float64 and float32), a
# large angle and pi - 1e-3, along coordinate axes (ties in Shepperd's pivot), diagonals and
# random axes.
_THRESHOLDS = [small_angle_threshold(np.float64), small_angle_threshold(np.float32)]
ANGLES = np.array(
    sorted(
        set(DELICATE_ANGLES)
        | {t * f for t in _THRESHOLDS for f in (0.999, 1.001)}
        | {3.0, np.pi - 1e-3}
    )
)
_AXES = np.concatenate(
    [
        np.eye(3),
        -np.eye(3),
        np.array([[1.0, 1.0, 0.0], [1.0, -1.0, 1.0]]) / np.sqrt([[2.0], [3.0]]),
        unit_vectors(np.random.default_rng(7), (4,)),
    ]
)
DELICATE_PHI = (ANGLES[:, None, None] * _AXES[None]).reshape(-1, 3)
# The angles of the gradient tests: 0, 1e-8, pi - 1e-6 and pi exactly, and two between.
GRADIENT_PHI = (
    np.array([0.0, 1e-8, 1e-4, 0.5, np.pi - 1e-6, np.pi])[:, None, None] * _AXES[None]
).reshape(-1, 3)


def _rng(*key) -> np.random.Generator:
    """A generator seeded by the test's own key (reproducible, independent of test order)."""
    return np.random.default_rng(zlib.crc32(repr(key).encode()))


def _cast(x, dtype):
    """Rounds to dtype; returns (the rounded array, its exact float64 value for references)."""
    x = np.asarray(x, dtype=dtype)
    return x, x.astype(np.float64)


def _np(x) -> np.ndarray:
    return np.array(x, dtype=np.float64)  # a writable copy (SciPy rejects read-only buffers)


def _angle(phi):
    return np.linalg.norm(np.asarray(phi, dtype=np.float64), axis=-1)


def _sample_rotvecs(kind, n=N, *key):
    """n rotation vectors of a _samples kind, or "axes": DELICATE_PHI tiled to n."""
    if kind == "axes":
        return np.resize(DELICATE_PHI, (n, 3))
    return rotvecs(_rng(kind, *key), n, kind)


# Compiled once per shape and dtype for the whole module.
_exp = jax.jit(so3.exp)
_log = jax.jit(so3.log)
_log_exp = jax.jit(lambda phi: so3.log(so3.exp(phi)))
_exp_log = jax.jit(lambda R: so3.exp(so3.log(R)))
_project = jax.jit(so3.project)
_angle_between = jax.jit(so3.angle_between)
_slerp = jax.jit(so3.slerp)


# ----------------------------------------------------------------------------------------
# Independent references.


def _scipy_exp(phi):
    phi = np.asarray(phi, dtype=np.float64)
    return Rotation.from_rotvec(phi.reshape(-1, 3)).as_matrix().reshape(phi.shape[:-1] + (3, 3))


def _scipy_log(R):
    R = np.asarray(R, dtype=np.float64)
    return Rotation.from_matrix(R.reshape(-1, 3, 3)).as_rotvec().reshape(R.shape[:-2] + (3,))


def _scipy_quat_wxyz(R):
    R = np.asarray(R, dtype=np.float64)
    return Rotation.from_matrix(R.reshape(-1, 3, 3)).as_quat(scalar_first=True)


def _mp_coefficients(phi):
    """Float64 values, from 60-digit mpmath, of the functions of t = |phi|:

    sin t / t, (1 - cos t) / t^2, (t - sin t) / t^3, (1 - (t/2) cot(t/2)) / t^2, cos t.
    """
    phi = np.asarray(phi, dtype=np.float64)
    out = np.empty(phi.shape[:-1] + (5,))
    for idx in np.ndindex(phi.shape[:-1]):
        out[idx] = _mp_coefficients_of(tuple(phi[idx].tolist()))
    return out


@functools.cache
def _mp_coefficients_of(phi: tuple[float, float, float]) -> tuple[float, ...]:
    with mpmath.workdps(60):
        t = mpmath.sqrt(sum(mpmath.mpf(v) ** 2 for v in phi))
        if t == 0:
            return (1.0, 0.5, 1 / 6, 1 / 12, 1.0)
        sin = mpmath.sin(t)
        return (
            float(sin / t),
            float(2 * mpmath.sin(t / 2) ** 2 / t**2),
            float((t - sin) / t**3),
            float((1 - t / 2 * mpmath.cot(t / 2)) / t**2),
            float(mpmath.cos(t)),
        )


def _mp_exp(phi):
    """Rodrigues' formula `cos t I + sin t/t K + (1 - cos t)/t^2 phi phi^T`, coefficients from
    mpmath: within a few ulps (absolute) of the exact rotation, near pi too."""
    a, b, _, _, cos = np.moveaxis(_mp_coefficients(phi), -1, 0)
    outer = phi[..., :, None] * phi[..., None, :]
    return (
        cos[..., None, None] * np.eye(3)
        + a[..., None, None] * skew_np(phi)
        + (b[..., None, None] * outer)
    )


def _ref_jacobians(phi):
    """Float64 closed forms (Barfoot 2017, section 7.1; Sola et al. 2018, appendix B) with
    mpmath coefficients.

    Returns Jl, Jr, Jl^-1, Jr^-1.
    """
    _, b, c, d, _ = np.moveaxis(_mp_coefficients(phi), -1, 0)
    K = skew_np(phi)
    K2 = K @ K
    eye = np.eye(3)
    b, c, d = b[..., None, None], c[..., None, None], d[..., None, None]
    return (
        eye + b * K + c * K2,
        eye - b * K + c * K2,
        eye - 0.5 * K + d * K2,
        eye + 0.5 * K + d * K2,
    )


def _svd_nearest_rotation(M):
    """Float64 NumPy nearest rotation with the determinant correction, and its conditioning.

    The condition number of the rotation factor is s1 / (s2 + s3) for det(M) > 0 and
    s1 / (s2 - s3) for det(M) < 0 (the denominators are the smallest eigenvalue of
    tr(S) I - S, S the symmetric factor): a backward-stable SVD gives eps * cond, no better.
    """
    M = np.asarray(M, dtype=np.float64)
    U, S, Vt = np.linalg.svd(M)
    d = np.sign(np.linalg.det(U @ Vt))
    U = U.copy()
    U[..., :, 2] *= d[..., None]
    gap = np.where(d > 0, S[..., 1] + S[..., 2], S[..., 1] - S[..., 2])
    return U @ Vt, S[..., 0] / gap


def _gram_schmidt(x):
    x = np.asarray(x, dtype=np.float64)
    a, b = x[..., :3], x[..., 3:]
    c0 = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b - np.sum(c0 * b, axis=-1, keepdims=True) * c0
    c1 = b / np.linalg.norm(b, axis=-1, keepdims=True)
    return np.stack([c0, c1, np.cross(c0, c1)], axis=-1)


def _assert_rotvecs_close(actual, expected, atol, err_msg=""):
    """Rotation vectors equal; where the expected angle is within atol/2 of pi, up to sign.

    There `-phi` is the same rotation as `phi` to within atol, and either is a correct log.
    """
    actual, expected = _np(actual), _np(expected)
    at_pi = (np.pi - _angle(expected) < atol / 2)[..., None]
    flip = at_pi & (np.sum(actual * expected, axis=-1, keepdims=True) < 0)
    assert_close(actual, np.where(flip, -expected, expected), atol, err_msg=err_msg)


# ----------------------------------------------------------------------------------------
# exp and log.


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("kind", SAMPLE_KINDS + ("axes", "large"))
def test_exp_matches_scipy(kind, dtype):
    phi, phi64 = _cast(_sample_rotvecs(kind, N, "exp"), dtype)
    R = _exp(phi)
    assert R.dtype == dtype and R.shape == (N, 3, 3)
    assert_close(R, _scipy_exp(phi64), tol(dtype))


@pytest.mark.parametrize("dtype", DTYPES)
def test_exp_of_many_turns_matches_scipy(dtype):
    """Angles of 10 to 6000 rad (and 1e6 in float64): reduced modulo 2 pi with an error of
    about eps * |phi|, that of computing |phi| itself."""
    rng = _rng("many turns")
    top = 6000.0 if dtype == np.float32 else 1e6
    angles = np.concatenate([np.geomspace(10.0, top, 400), np.arange(1, 400) * np.pi])
    angles = angles[angles <= top]
    phi, phi64 = _cast(unit_vectors(rng, (len(angles),)) * angles[:, None], dtype)
    R = np.asarray(_exp(phi), np.float64)
    error = np.max(np.abs(R - _scipy_exp(phi64)), axis=(-2, -1))
    np.testing.assert_array_less(error, 8 * np.finfo(dtype).eps * np.maximum(angles, 1))


@pytest.mark.parametrize("dtype", DTYPES)
def test_exp_matches_mpmath_at_delicate_angles(dtype):
    phi, phi64 = _cast(_sample_rotvecs("axes"), dtype)
    assert_close(_exp(phi), _mp_exp(phi64), tol(dtype))


def test_rotvec_aliases():
    assert so3.from_rotvec is so3.exp and so3.to_rotvec is so3.log


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("kind", ["uniform", "tiny", "small", "large"])
def test_log_matches_scipy(kind, dtype):
    R, R64 = _cast(_scipy_exp(_sample_rotvecs(kind, N, "log")), dtype)
    phi = _log(R)
    assert phi.dtype == dtype
    expected = _scipy_log(R64)
    _assert_rotvecs_close(phi, expected, tol(dtype))
    assert np.all(_angle(phi) <= np.pi)
    if kind == "tiny":
        # Tiny angles: also relatively accurate (the absolute tolerance says nothing there).
        assert_close(phi, expected, atol=1e-300, rtol=tol(dtype))


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("kind", ["near_pi", "delicate", "axes"])
def test_log_near_pi(kind, dtype):
    """At and near pi: exp(log R) == R and |log R| == angle; log R == phi up to sign at pi.

    Float64 inputs are Rodrigues' formula with mpmath coefficients, so the exact answer is the
    generating rotation vector (angle <= pi). Float32 inputs are those matrices rounded to
    float32; their reference is SciPy's float64 log of the rounded matrix.
    """
    phi = _sample_rotvecs(kind, N // 2, "log_pi")  # (mpmath's cost)
    R, R64 = _cast(_mp_exp(phi), dtype)
    expected = phi if dtype == np.float64 else _scipy_log(R64)
    L = _log(R)
    assert L.dtype == dtype
    assert_close(_scipy_exp(_np(L)), R64, tol(dtype))
    assert_close(_angle(L), _angle(expected), tol(dtype))
    assert np.all(_angle(L) <= np.pi * (1 + np.finfo(dtype).eps))
    _assert_rotvecs_close(L, expected, tol(dtype))


@pytest.mark.parametrize("dtype", DTYPES)
def test_log_of_exact_half_turns(dtype):
    # Half-turns whose matrices are exact in floating point: 2 n n^T - I.
    axes = np.array(
        [[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [1, 0, -1], [0, -1, 1]], dtype=np.float64
    )
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    R = (2 * axes[:, :, None] * axes[:, None, :] - np.eye(3)).astype(dtype)
    L = _log(R)
    _assert_rotvecs_close(L, np.pi * axes, tol(dtype))
    assert_close(_angle(L), np.full(len(axes), np.pi), tol(dtype))


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("kind", SAMPLE_KINDS + ("axes",))
def test_log_exp_round_trip(kind, dtype):
    phi, phi64 = _cast(_sample_rotvecs(kind, N, "rt"), dtype)
    back = _log_exp(phi)
    # float32(pi * axis) can exceed pi, where -phi is the right answer: compared up to sign.
    _assert_rotvecs_close(back, phi64, tol(dtype))
    assert_close(_scipy_exp(_np(back)), _scipy_exp(phi64), tol(dtype))


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("kind", SAMPLE_KINDS + ("axes",))
def test_exp_log_round_trip(kind, dtype):
    R, R64 = _cast(_scipy_exp(_sample_rotvecs(kind, N, "rt2")), dtype)
    assert_close(_exp_log(R), R64, tol(dtype))


# ----------------------------------------------------------------------------------------
# Quaternions, xyzw, 6D.


def _unit_quaternions(rng, n):
    """(n, 4) wxyz unit quaternions of both signs, with w = 0, w = +-1 and w = +-1e-9 rows."""
    q = rng.normal(size=(n, 4))
    q[:4] = [[1, 0, 0, 0], [-1, 0, 0, 0], [0, 1, 0, 0], [0, 0.6, 0, -0.8]]
    q[4:8] = np.concatenate([[[1e-9], [-1e-9], [1e-9], [-1e-9]], unit_vectors(rng, (4,))], 1)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


_to_quaternion = jax.jit(so3.to_quaternion)
_to_quaternion_xyzw = jax.jit(so3.to_quaternion_xyzw)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("kind", SAMPLE_KINDS + ("axes",))
def test_to_quaternion_matches_scipy(kind, dtype):
    R, R64 = _cast(_scipy_exp(_sample_rotvecs(kind, N, "q")), dtype)
    q = _to_quaternion(R)
    assert q.dtype == dtype
    assert_quaternions_close(q, _scipy_quat_wxyz(R64), tol(dtype))
    assert np.all(_np(q)[:, 0] >= 0), "not canonical"
    q_xyzw = _to_quaternion_xyzw(R)
    assert_quaternions_close(q_xyzw, Rotation.from_matrix(R64).as_quat(), tol(dtype))
    assert np.all(_np(q_xyzw)[:, 3] >= 0), "not canonical"


@pytest.mark.parametrize("dtype", DTYPES)
def test_from_quaternion_matches_scipy(dtype):
    q, q64 = _cast(_unit_quaternions(_rng("fq"), N), dtype)
    expected = Rotation.from_quat(q64, scalar_first=True).as_matrix()
    assert_close(jax.jit(so3.from_quaternion)(q), expected, tol(dtype))
    q_xyzw, q_xyzw64 = _cast(np.roll(q64, -1, axis=-1), dtype)
    R = jax.jit(so3.from_quaternion_xyzw)(q_xyzw)
    assert R.dtype == dtype
    assert_close(R, Rotation.from_quat(q_xyzw64).as_matrix(), tol(dtype))


@jax.jit
def _quaternion_round_trips(q_wxyz, q_xyzw, R):
    return (
        so3.to_quaternion(so3.from_quaternion(q_wxyz)),
        so3.to_quaternion_xyzw(so3.from_quaternion_xyzw(q_xyzw)),
        so3.from_quaternion(so3.to_quaternion(R)),
    )


@pytest.mark.parametrize("dtype", DTYPES)
def test_quaternion_round_trips(dtype):
    q, q64 = _cast(_unit_quaternions(_rng("qrt"), N), dtype)
    R, R64 = _cast(rotation_matrices(_rng("qrt2"), N), dtype)
    wxyz, xyzw, R_back = _quaternion_round_trips(q, q[:, [1, 2, 3, 0]], R)
    assert_quaternions_close(wxyz, q64, tol(dtype))
    assert np.all(_np(wxyz)[:, 0] >= 0)
    assert_quaternions_close(xyzw, q64[:, [1, 2, 3, 0]], tol(dtype))
    assert np.all(_np(xyzw)[:, 3] >= 0)
    assert_close(R_back, R64, tol(dtype))


@pytest.mark.parametrize("dtype", DTYPES)
def test_6d(dtype):
    R, R64 = _cast(rotation_matrices(_rng("6d"), N), dtype)
    to_6d, from_6d = jax.jit(so3.to_6d), jax.jit(so3.from_6d)
    x = to_6d(R)
    assert x.shape == (N, 6) and x.dtype == dtype
    np.testing.assert_array_equal(_np(x), np.concatenate([R64[:, :, 0], R64[:, :, 1]], -1))
    assert_close(from_6d(x), R64, tol(dtype))
    # A perturbed, non-orthonormal 6D vector, with halves scaled by 1e-3 and 1e3: Gram-Schmidt.
    noisy = _np(x) + 0.3 * _rng("6d-noise").normal(size=(N, 6))
    noisy *= np.repeat([[1e-3, 1e3]], 3, axis=-1)
    noisy, noisy64 = _cast(noisy, dtype)
    out = from_6d(noisy)
    assert out.dtype == dtype
    assert_close(out, _gram_schmidt(noisy64), tol(dtype))
    assert_close(np.linalg.det(_np(out)), np.ones(N), tol(dtype))


def test_from_6d_parallel_halves_give_nan():
    # Documented: parallel or zero halves have no Gram-Schmidt frame. Parallel halves whose
    # orthogonal part is exactly zero in any rounding (fused or not), then a zero `a` and a
    # zero `b`.
    x = np.array([[0.0, 3.0, 0.0, 0.0, -2.0, 0.0], [0, 0, 0, 1, 0, 0], [1, 0, 0, 0, 0, 0]])
    R = _np(so3.from_6d(x))
    assert np.all(np.isnan(R[:, :, 1:]))  # the first column is a / |a|, finite where a != 0
    assert np.all(np.isnan(R[1]))


# ----------------------------------------------------------------------------------------
# project.


def _assert_projection_close(P, expected, cond, dtype):
    # Loosened by the condition number of the polar factor (see _svd_nearest_rotation).
    err = np.max(np.abs(_np(P) - expected), axis=(-2, -1))
    assert np.all(err <= tol(dtype) * np.maximum(cond, 1)), np.max(err / cond)


@pytest.mark.parametrize("dtype", DTYPES)
def test_project_matches_svd_reference(dtype):
    M, M64 = _cast(_rng("proj").normal(size=(N, 3, 3)), dtype)
    P = _project(M)
    assert P.dtype == dtype
    expected, cond = _svd_nearest_rotation(M64)
    assert np.any(np.linalg.det(M64) < 0)  # reflections are among the samples
    _assert_projection_close(P, expected, cond, dtype)  # cond is up to ~200 here
    assert_close(np.linalg.det(_np(P)), np.ones(N), tol(dtype))


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("scale", [1e-20, 1e20, 1e-300, 1e300])
def test_project_is_scale_invariant(scale, dtype):
    if dtype == np.float32 and abs(np.log10(scale)) > 30:
        pytest.skip("not representable in float32")
    M64 = np.eye(3) + 0.5 * _rng("proj-scale").normal(size=(N, 3, 3))
    scaled, scaled64 = _cast(M64 * scale, dtype)
    expected, cond = _svd_nearest_rotation(scaled64 / scale)
    _assert_projection_close(_project(scaled), expected, cond, dtype)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize(
    "d", [(1e-8, 1.0, 1.0), (1e-3, 1.0, 1e3), (1e-6, 1.0, 1e6), (1e-8, 1.0, 1e8), (1e-3, 1e-3, 1)]
)
def test_project_anisotropic_scaling(d, dtype):
    """Polar decomposition: project(R D) == project(D R) == R for a positive diagonal D.

    Within eps * cond, cond = max(d) / (the sum of the two smaller d) (up to 1e8 here), which
    is where a backward-stable SVD stops resolving the small directions; skipped where that
    bound is vacuous (cond > 1e-2 / eps).
    """
    d = np.asarray(d)
    cond = d.max() / (np.sum(d) - d.max())
    if tol(dtype) * cond > 1e-2:
        pytest.skip("ill-conditioned beyond the dtype's precision")
    R, R64 = _cast(rotation_matrices(_rng("aniso"), N), dtype)
    for M64 in (R64 * d[None, None, :], d[None, :, None] * R64):
        P = _project(M64.astype(dtype))
        assert_close(P, R64, tol(dtype) * max(cond, 1))


@pytest.mark.parametrize("dtype", DTYPES)
def test_project_reflections(dtype):
    """M = U diag(3, 2, -1) V^T (det -1) projects to U V^T, a proper rotation."""
    rng = _rng("refl")
    U, V = rotation_matrices(rng, N), rotation_matrices(rng, N)
    M, M64 = _cast(U @ np.diag([3.0, 2.0, -1.0]) @ np.swapaxes(V, -1, -2), dtype)
    P = _np(_project(M))
    assert_close(P, U @ np.swapaxes(V, -1, -2), tol(dtype) * 3)  # cond = 3 / (2 - 1)
    assert_close(P, _svd_nearest_rotation(M64)[0], tol(dtype) * 3)
    assert_close(np.linalg.det(P), np.ones(N), tol(dtype))


@pytest.mark.parametrize("dtype", DTYPES)
def test_project_of_rotation_is_identity(dtype):
    R, R64 = _cast(_scipy_exp(_sample_rotvecs("axes")), dtype)
    assert_close(_project(R), R64, tol(dtype))


# ----------------------------------------------------------------------------------------
# Jacobians (their jacfwd-of-the-definition check is with the gradients, test_jacobians_ad).


def _jacobian_points(dtype):
    """Delicate, uniform and near-pi angles, and angles in [pi, 1.5 pi] (the inverses' closed
    forms hold below 2 pi)."""
    rng = _rng("jac")
    beyond_pi = unit_vectors(rng, (200,)) * np.linspace(np.pi, 1.5 * np.pi, 200)[:, None]
    phi = np.concatenate([DELICATE_PHI, rotvecs(rng, 400), rotvecs(rng, 200, "near_pi"), beyond_pi])
    return _cast(phi, dtype)


@jax.jit
def _all_jacobians(phi):
    return (
        so3.left_jacobian(phi),
        so3.right_jacobian(phi),
        so3.left_jacobian_inverse(phi),
        so3.right_jacobian_inverse(phi),
        so3.right_jacobian(-phi),
        so3.right_jacobian_inverse(-phi),
    )


@pytest.mark.parametrize("dtype", DTYPES)
def test_jacobians(dtype):
    phi, phi64 = _jacobian_points(dtype)
    outputs = _all_jacobians(phi)
    assert all(out.dtype == dtype for out in outputs)
    Jl, Jr, Jl_inv, Jr_inv, Jr_neg, Jr_inv_neg = map(_np, outputs)
    refs = _ref_jacobians(phi64)
    # Against the closed forms with 60-digit coefficients.
    for name, out, ref in zip(["Jl", "Jr", "Jl^-1", "Jr^-1"], [Jl, Jr, Jl_inv, Jr_inv], refs):
        assert_close(out, ref, tol(dtype), err_msg=name)
    # The inverse's closed form, independently: NumPy's inverse of the float64 Jacobian (up to
    # 1.5 pi, where |Jl^-1| grows to ~10).
    assert_close(refs[2], np.linalg.inv(refs[0]), 1e-13)
    # Identities. |Jl| |Jl^-1| is at most ~10 here: products accurate to that many ulps.
    eye = np.broadcast_to(np.eye(3), Jl.shape)
    assert_close(Jl @ Jl_inv, eye, 10 * tol(dtype))
    assert_close(Jl_inv @ Jl, eye, 10 * tol(dtype))
    assert_close(Jr @ Jr_inv, eye, 10 * tol(dtype))
    assert_close(Jl, Jr_neg, tol(dtype))
    assert_close(Jl_inv, Jr_inv_neg, tol(dtype))
    assert_close(Jl, np.swapaxes(Jr, -1, -2), tol(dtype))
    assert_close(Jl_inv, np.swapaxes(Jr_inv, -1, -2), tol(dtype))


# ----------------------------------------------------------------------------------------
# hat and vee.


@pytest.mark.parametrize("dtype", DTYPES)
def test_hat_vee(dtype):
    rng = _rng("hat")
    a, a64 = _cast(rng.normal(size=(N, 3)), dtype)
    b64 = rng.normal(size=(N, 3))
    hat, vee = jax.jit(so3.hat), jax.jit(so3.vee)
    K = hat(a)
    assert K.dtype == dtype
    K = _np(K)
    np.testing.assert_array_equal(K, -np.swapaxes(K, -1, -2))
    assert_close(np.einsum("nij,nj->ni", K, b64), np.cross(a64, b64), 1e-14)
    np.testing.assert_array_equal(_np(vee(K.astype(dtype))), a64)
    # vee reads the antisymmetric part of a general matrix.
    M, M64 = _cast(rng.normal(size=(N, 3, 3)), dtype)
    expected = 0.5 * np.stack(
        [M64[:, 2, 1] - M64[:, 1, 2], M64[:, 0, 2] - M64[:, 2, 0], M64[:, 1, 0] - M64[:, 0, 1]], -1
    )
    assert_close(vee(M), expected, tol(dtype))
    np.testing.assert_array_equal(_np(hat(vee(M))), skew_np(_np(vee(M))))


# ----------------------------------------------------------------------------------------
# angle_between and slerp.


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("kind", SAMPLE_KINDS + ("axes",))
def test_angle_between_matches_scipy(kind, dtype):
    phi = _sample_rotvecs(kind, N, "angle")
    R_a, R_a64 = _cast(rotation_matrices(_rng("angle-a", kind), N), dtype)
    R_b, R_b64 = _cast(R_a64 @ _scipy_exp(phi), dtype)
    angle = _angle_between(R_a, R_b)
    assert angle.dtype == dtype and angle.shape == (N,)
    expected = (Rotation.from_matrix(R_a64).inv() * Rotation.from_matrix(R_b64)).magnitude()
    assert_close(angle, expected, tol(dtype))
    assert_close(_angle_between(R_b, R_a), expected, tol(dtype))
    assert_close(_angle_between(R_a, R_a), np.zeros(N), tol(dtype))


@pytest.mark.parametrize("dtype", DTYPES)
def test_angle_between_relative_accuracy_near_zero(dtype):
    # From the identity the matrix product is exact, so tiny angles are resolved relatively.
    phi = np.concatenate([rotvecs(_rng("tiny-angle"), N // 2, "tiny"), _sample_rotvecs("axes")])
    R, R64 = _cast(_scipy_exp(phi[:N]), dtype)
    eye = np.broadcast_to(np.eye(3, dtype=dtype), R.shape)
    expected = Rotation.from_matrix(R64).magnitude()
    assert_close(_angle_between(eye, R), expected, atol=1e-300, rtol=tol(dtype))


@pytest.mark.parametrize("dtype", DTYPES)
def test_slerp(dtype):
    """Endpoints, SciPy's Slerp inside [0, 1], extrapolation, constant angular speed."""
    rng = _rng("slerp")
    s = np.linspace(-0.5, 1.5, 9)  # steps of 1/4: 0, 1/2 and 1 are among them
    phi = np.concatenate(
        [unit_vectors(rng, (60,)) * rng.uniform(0, np.pi, (60, 1)), GRADIENT_PHI[::4]]
    )
    n = len(phi)
    R_0, R_064 = _cast(rotation_matrices(rng, n), dtype)
    R_1, R_164 = _cast(R_064 @ _scipy_exp(phi), dtype)
    out = _slerp(R_0[:, None], R_1[:, None], s.astype(dtype)[None, :])
    assert out.shape == (n, len(s), 3, 3) and out.dtype == dtype
    out = _np(out)
    assert_close(out[:, s == 0], R_064[:, None], tol(dtype))
    assert_close(out[:, s == 1], R_164[:, None], tol(dtype))
    # Constant speed along a geodesic (for half-turn pairs, either one).
    total = (Rotation.from_matrix(R_064).inv() * Rotation.from_matrix(R_164)).magnitude()
    steps = Rotation.from_matrix(out[:, :-1].reshape(-1, 3, 3)).inv() * Rotation.from_matrix(
        out[:, 1:].reshape(-1, 3, 3)
    )
    # 1.5 ~ |s|: the step between two results carries both their errors.
    assert_close(
        steps.magnitude().reshape(n, -1), np.repeat(total[:, None] / 4, 8, 1), 2 * tol(dtype)
    )
    # SciPy, for pairs away from the half-turn (which has two geodesics).
    inside = (s >= 0) & (s <= 1)
    for i in np.flatnonzero(np.pi - total > 1e-3):
        keys = Rotation.from_matrix(np.stack([R_064[i], R_164[i]]))
        assert_close(out[i, inside], Slerp([0, 1], keys)(s[inside]).as_matrix(), tol(dtype))
        rel = (keys[0].inv() * keys[1]).as_rotvec()
        expected = (keys[0] * Rotation.from_rotvec(s[:, None] * rel)).as_matrix()
        assert_close(out[i], expected, 2 * tol(dtype))  # |s| <= 1.5 scales the angle's error


# ----------------------------------------------------------------------------------------
# Derivatives. Compiling a derivative costs several times the function itself, so each
# function's jacrev (and in float64 its jacfwd) is compiled once, at the points GRADIENT_PHI,
# and every derivative check below reads them: finiteness (both dtypes), finite differences
# (float64), and by the chain rule the Jacobians' definitions and the derivatives of log.


def _matrices_at(phi, dtype):
    return _scipy_exp(phi).astype(dtype)


def _quaternions_at(phi, dtype):
    return _scipy_quat_wxyz(_scipy_exp(phi)).astype(dtype)


def _pairs_at(phi, dtype):
    R_a = rotation_matrices(_rng("pairs", len(phi)), len(phi))
    return R_a.astype(dtype), (R_a @ _scipy_exp(phi)).astype(dtype)


def _6d_at(phi, dtype):
    R = _scipy_exp(phi)
    return np.concatenate([R[:, :, 0], R[:, :, 1]], -1).astype(dtype)


def _project_args(phi, dtype):
    """Rotations (I at angle 0) in even rows; generic well-conditioned matrices in odd rows,
    and the reflection diag(1, -2, 3) in row 1."""
    M = _scipy_exp(phi)
    noise = _rng("project-args", len(phi)).normal(size=M[1::2].shape)
    M[1::2] = M[1::2] @ (np.eye(3) + 0.2 * noise)
    M[1 : min(2, len(M))] = np.diag([1.0, -2.0, 3.0])
    return (M.astype(dtype),)


# name -> (function, builder of its batched arguments from (n, 3) float64 rotation vectors).
# from_rotvec / to_rotvec are the same functions as exp / log (test_rotvec_aliases).
FUNCTIONS = {
    "exp": (so3.exp, lambda p, dt: (p.astype(dt),)),
    "log": (so3.log, lambda p, dt: (_matrices_at(p, dt),)),
    "hat": (so3.hat, lambda p, dt: (p.astype(dt),)),
    "vee": (so3.vee, lambda p, dt: (skew_np(p).astype(dt),)),
    "left_jacobian": (so3.left_jacobian, lambda p, dt: (p.astype(dt),)),
    "right_jacobian": (so3.right_jacobian, lambda p, dt: (p.astype(dt),)),
    "left_jacobian_inverse": (so3.left_jacobian_inverse, lambda p, dt: (p.astype(dt),)),
    "right_jacobian_inverse": (so3.right_jacobian_inverse, lambda p, dt: (p.astype(dt),)),
    "project": (so3.project, _project_args),
    "angle_between": (so3.angle_between, _pairs_at),
    "slerp": (so3.slerp, lambda p, dt: _pairs_at(p, dt) + (np.full(len(p), 0.3, dt),)),
    "retract": (so3.retract, lambda p, dt: (_pairs_at(p, dt)[0], p.astype(dt))),
    "local": (so3.local, _pairs_at),
    "to_6d": (so3.to_6d, lambda p, dt: (_matrices_at(p, dt),)),
    "from_6d": (so3.from_6d, lambda p, dt: (_6d_at(p, dt),)),
    "to_quaternion": (so3.to_quaternion, lambda p, dt: (_matrices_at(p, dt),)),
    "from_quaternion": (so3.from_quaternion, lambda p, dt: (_quaternions_at(p, dt),)),
    "to_quaternion_xyzw": (so3.to_quaternion_xyzw, lambda p, dt: (_matrices_at(p, dt),)),
    "from_quaternion_xyzw": (
        so3.from_quaternion_xyzw,
        lambda p, dt: (_quaternions_at(p, dt)[:, [1, 2, 3, 0]],),
    ),
}


def test_every_function_is_covered():
    aliases = {"from_rotvec", "to_rotvec"}
    # The means and the sampler take sets and keys: tests/test_averaging.py.
    elsewhere = {"mean", "median", "sample_uniform"}
    assert set(FUNCTIONS) | aliases | elsewhere == {n for n in so3.__all__ if "euler" not in n}


@functools.cache
def _derivative_program(name, forward_mode):
    fn = FUNCTIONS[name][0]

    def run(*args):
        argnums = tuple(range(len(args)))
        rev = jax.vmap(jax.jacrev(fn, argnums=argnums))(*args)
        fwd = jax.vmap(jax.jacfwd(fn, argnums=argnums))(*args) if forward_mode else None
        return fn(*args), rev, fwd

    return jax.jit(run)


# Forward mode is left out for the compositions of log (their forward-mode rules are those of
# log and exp, which have it); reverse mode is the transpose of the same rules. Reverse mode is
# also the stricter test of finiteness: a where's untaken branch reaches it as 0 * (its
# derivative), so an infinite or NaN derivative there shows as NaN, which forward mode masks.
_REVERSE_ONLY = {"slerp", "angle_between", "to_quaternion", "to_quaternion_xyzw"}


def _forward_mode(name, dtype):
    return dtype == np.float64 and name not in _REVERSE_ONLY


def _derivatives(name, dtype):
    """Arguments at GRADIENT_PHI, and (values, jacrev, jacfwd or None) there, one tuple entry
    per argument of the function."""
    args = FUNCTIONS[name][1](GRADIENT_PHI, dtype)
    return args, _derivative_program(name, _forward_mode(name, dtype))(*args)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("name", sorted(FUNCTIONS))
def test_gradients_finite_at_delicate_angles(name, dtype):
    """At angles 0, 1e-8, 1e-4, 0.5, pi - 1e-6 and pi exactly; float32 stays float32."""
    args, (out, rev, fwd) = _derivatives(name, dtype)
    assert out.dtype == dtype
    for mode, jac in [("jacrev", rev), ("jacfwd", fwd)]:
        assert all(j.dtype == dtype for j in jax.tree_util.tree_leaves(jac))
        assert_finite(jac, f"{name} {mode}")
    if name == "project":  # scale-invariant: also for badly scaled input
        for scale in (dtype(1e-20), dtype(1e20)):
            _, rev, fwd = _derivative_program(name, _forward_mode(name, dtype))(args[0] * scale)
            assert_finite((rev, fwd), f"project, scale {scale}")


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


# Functions with a branch at pi (log's sign, the canonical quaternion's sign, the geodesic of
# slerp) are compared below pi - 1e-4 only (a step must not cross the branch); angle_between
# has a kink at 0 too, and a curvature 1 / angle that limits the differences' accuracy.
_BRANCH_AT_PI = {"log", "local", "to_quaternion", "to_quaternion_xyzw", "slerp", "angle_between"}


@pytest.mark.parametrize("name", sorted(FUNCTIONS))
def test_gradients_match_finite_differences(name):
    """jacrev and jacfwd equal central differences (float64, atol 1e-8 for an FD error ~1e-10)
    in every entry of every argument (also off SO(3), for the matrix functions)."""
    args, (_, rev, fwd) = _derivatives(name, np.float64)
    fds = _central_differences(name, args)
    angle = _angle(GRADIENT_PHI)
    rows = np.ones(len(angle), bool)
    if name in _BRANCH_AT_PI:
        rows &= angle < np.pi - 1e-4
    if name == "angle_between":
        rows &= angle > 0.1
    for k, fd in enumerate(fds):
        assert_close(_np(rev[k])[rows], fd[rows], 1e-8, err_msg=f"{name} jacrev, argument {k}")
        if fwd is not None:
            assert_close(_np(fwd[k])[rows], fd[rows], 1e-8, err_msg=f"{name} jacfwd, arg {k}")
            assert_close(rev[k], fwd[k], tol(np.float64), err_msg=f"{name} jacrev vs jacfwd")


def test_project_derivative_closed_form():
    """At a rotation R, project's derivative is dM -> R skew(R^T dM)."""
    (M,), (_, _, (fwd,)) = _derivatives("project", np.float64)
    R, fwd = M[0::2], _np(fwd)[0::2]  # the rotations among the points
    X = np.einsum("bji,jkmn->bikmn", R, np.eye(9).reshape(3, 3, 3, 3))  # R^T dM, dM = E_mn
    expected = np.einsum("bij,bjkmn->bikmn", R, 0.5 * (X - np.swapaxes(X, 1, 2)))
    assert_close(fwd, expected, tol(np.float64))


def _jacobian(dtype, name):
    """Values of FUNCTIONS[name] at GRADIENT_PHI, and the Jacobian wrt its first argument
    (jacfwd where compiled, else jacrev)."""
    _, (out, rev, fwd) = _derivatives(name, dtype)
    return _np(out), _np((fwd if fwd is not None else rev)[0])


@pytest.mark.parametrize("dtype", DTYPES)
def test_jacobians_ad(dtype):
    """Jr = jacfwd of d -> log(exp(phi)^T exp(phi + d)) at d = 0, and Jl of
    d -> log(exp(phi + d) exp(phi)^T), written by the chain rule from the Jacobians of log at
    I and of exp at phi (jacfwd in float64, jacrev in float32). Since log is differentiated
    at I, pi is included."""
    R, dexp = _jacobian(dtype, "exp")  # (B, 3, 3), (B, 3, 3, 3)
    _, dlog = _jacobian(dtype, "log")
    dlog_at_identity = dlog[0]  # row 0 of GRADIENT_PHI is angle 0, R = I exactly
    assert_close(FUNCTIONS["log"][1](GRADIENT_PHI[:1], dtype)[0], np.eye(3)[None], 0)
    Jr_ad = np.einsum("ijl,bjlk->bik", dlog_at_identity, np.einsum("bmj,bmlk->bjlk", R, dexp))
    Jl_ad = np.einsum("ijl,bjlk->bik", dlog_at_identity, np.einsum("bjmk,blm->bjlk", dexp, R))
    Jl_ref, Jr_ref, _, _ = _ref_jacobians(GRADIENT_PHI.astype(dtype).astype(np.float64))
    assert_close(Jr_ad, Jr_ref, tol(dtype))
    assert_close(Jl_ad, Jl_ref, tol(dtype))
    assert_close(_jacobian(dtype, "right_jacobian")[0], Jr_ad, tol(dtype))
    assert_close(_jacobian(dtype, "left_jacobian")[0], Jl_ad, tol(dtype))


@pytest.mark.parametrize("dtype", DTYPES)
def test_derivatives_of_log(dtype):
    """By the chain rule from the Jacobians of log and exp, at d = 0:
    d/dphi log(exp(phi)) = I, d/dd log(exp(d) R0) = Jl^-1(log R0) and
    d/dd log(R0 exp(d)) = Jr^-1(log R0), for angles below pi (pi - 1e-6 included; at pi the
    log's sign is a branch)."""
    _, dlog = _jacobian(dtype, "log")
    R0 = FUNCTIONS["log"][1](GRADIENT_PHI, dtype)[0].astype(np.float64)
    _, dexp = _jacobian(dtype, "exp")
    rows = _angle(GRADIENT_PHI) < np.pi - 1e-9
    _, _, Jl_inv, Jr_inv = _ref_jacobians(_scipy_log(R0))
    hats = skew_np(np.eye(3))  # hat(e_k)
    left = np.einsum("bijl,kjm,bml->bik", dlog, hats, R0)
    right = np.einsum("bijl,bjm,kml->bik", dlog, R0, hats)
    log_exp = np.einsum("bijl,bjlk->bik", dlog, dexp)
    eye = np.broadcast_to(np.eye(3), log_exp.shape)
    assert_close(log_exp[rows], eye[rows], tol(dtype))
    assert_close(left[rows], Jl_inv[rows], tol(dtype))
    assert_close(right[rows], Jr_inv[rows], tol(dtype))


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
    args = build(rotvecs(_rng("jit", name), 6), np.float64)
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


def test_angle_between_broadcasts():
    (a, b), rng = BROADCAST_PAIR, _rng("bc-angle")
    R_a = rotation_matrices(rng, 6).reshape(a + (3, 3))
    R_b = rotation_matrices(rng, 5).reshape(b + (3, 3))
    out = jax.jit(so3.angle_between)(R_a, R_b)
    assert out.shape == (3, 5, 2)
    A, B = (np.broadcast_to(R, (3, 5, 2, 3, 3)).reshape(-1, 3, 3) for R in (R_a, R_b))
    expected = (Rotation.from_matrix(A).inv() * Rotation.from_matrix(B)).magnitude()
    assert_close(out, expected.reshape(3, 5, 2), tol(np.float64))


def test_slerp_broadcasts():
    (a, b), rng = BROADCAST_PAIR, _rng("bc-slerp")
    R_0 = rotation_matrices(rng, 6).reshape(a + (3, 3))
    R_1 = rotation_matrices(rng, 5).reshape(b + (3, 3))
    s = rng.uniform(0, 1, (5, 2))  # a third batch shape, of lower rank
    out = jax.jit(so3.slerp)(R_0, R_1, s)
    assert out.shape == (3, 5, 2, 3, 3)
    A, B = (np.broadcast_to(R, (3, 5, 2, 3, 3)).reshape(-1, 3, 3) for R in (R_0, R_1))
    S = np.broadcast_to(s, (3, 5, 2)).reshape(-1)
    rel = (Rotation.from_matrix(A).inv() * Rotation.from_matrix(B)).as_rotvec()
    expected = Rotation.from_matrix(A) * Rotation.from_rotvec(S[:, None] * rel)
    assert_close(out, expected.as_matrix().reshape(out.shape), tol(np.float64))


@pytest.mark.parametrize("name", ["angle_between", "slerp"])
def test_binary_batch_mismatch_raises(name):
    fn = getattr(so3, name)
    R, R4 = np.broadcast_to(np.eye(3), (2, 3, 3)), np.broadcast_to(np.eye(3), (4, 3, 3))
    args = (R, R4) + ((0.5,) if name == "slerp" else ())
    for f in (fn, jax.jit(fn)):
        with pytest.raises(ValueError, match=r"R_\w \(2, 3, 3\), R_\w \(4, 3, 3\)"):
            f(*args)
    if name == "slerp":
        with pytest.raises(ValueError, match=r"s \(3,\)"):
            fn(R, R, np.zeros(3))


# Per argument name: a valid integer-valued example and a wrongly shaped array.
_EXAMPLES = {
    "phi": ([0, 0, 1], np.zeros((2, 4))),
    "R": (np.eye(3, dtype=int).tolist(), np.zeros((2, 3, 4))),
    "M": ([[2, 0, 0], [0, 1, 0], [0, 0, 3]], np.zeros((3,))),
    "Phi": ([[0, -3, 2], [3, 0, -1], [-2, 1, 0]], np.zeros((3, 3, 1))),
    "x": ([1, 0, 0, 1, 1, 0], np.zeros((2, 3))),
    "q": ([1, 0, 0, 0], np.zeros((3,))),
    "q_xyzw": ([0, 0, 0, 1], np.zeros((5,))),
    "R_a": (np.eye(3, dtype=int).tolist(), np.zeros((3, 2))),
    "R_b": ([[0, -1, 0], [1, 0, 0], [0, 0, 1]], np.zeros((4, 4))),
    "R_0": (np.eye(3, dtype=int).tolist(), np.zeros((2, 2))),
    "R_1": ([[0, -1, 0], [1, 0, 0], [0, 0, 1]], np.zeros((1, 9))),
    "s": (1, None),  # any batch shape; mismatches are test_binary_batch_mismatch_raises
    "delta": ([0, 0, 1], np.zeros((2, 4))),
}
ARGUMENTS = {
    "exp": ["phi"],
    "log": ["R"],
    "hat": ["phi"],
    "vee": ["Phi"],
    "left_jacobian": ["phi"],
    "right_jacobian": ["phi"],
    "left_jacobian_inverse": ["phi"],
    "right_jacobian_inverse": ["phi"],
    "project": ["M"],
    "angle_between": ["R_a", "R_b"],
    "slerp": ["R_0", "R_1", "s"],
    "retract": ["R", "delta"],
    "local": ["R_0", "R_1"],
    "to_6d": ["R"],
    "from_6d": ["x"],
    "to_quaternion": ["R"],
    "from_quaternion": ["q"],
    "to_quaternion_xyzw": ["R"],
    "from_quaternion_xyzw": ["q_xyzw"],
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
    # Integer arrays and Python lists and scalars adopt the dtype of the float arrays beside
    # them (traced only: the dtype is decided at trace time).
    for i in range(len(arrays)):
        mixed = [arrays[i].astype(np.float32) if j == i else a for j, a in enumerate(arrays)]
        assert jax.eval_shape(fn, *mixed).dtype == jnp.float32
        mixed = [arrays[i].astype(np.float32) if j == i else a for j, a in enumerate(lists)]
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


@pytest.mark.parametrize(("name", "index"), [c for c in ARGUMENT_CASES if c != ("slerp", 2)])
def test_bad_shapes_raise_value_error(name, index):
    fn, arg = FUNCTIONS[name][0], ARGUMENTS[name][index]
    args = [np.asarray(_EXAMPLES[a][0], dtype=np.float64) for a in ARGUMENTS[name]]
    args[index] = bad = _EXAMPLES[arg][1]
    for f in (fn, jax.jit(fn)):
        with pytest.raises(ValueError, match=rf"^{arg} .*{re.escape(str(bad.shape))}"):
            f(*args)


# ----------------------------------------------------------------------------------------
# The angle terms of log: the polynomial form against mpmath and against its plain twin.

# Half angles a = atan2(n, w) in [0, pi/2]: 0, tiny, both sides of the reduction's bounds
# pi/8 and 3 pi/8, random, and pi/2 (a half-turn), each at scales 1 and 3.7 of the quaternion.
_HALF_ANGLES = np.array(
    [0.0, 1e-30, 1e-12, 1e-6, 1e-3, 0.2, 0.7, 1.0, 1.3, np.pi / 2 - 1e-6, np.pi / 2]
    + [np.pi / 8 * f for f in (1 - 1e-7, 1 + 1e-7)]
    + [3 * np.pi / 8 * f for f in (1 - 1e-7, 1 + 1e-7)]
    + list(np.random.default_rng(3).uniform(0, np.pi / 2, 40))
)


def _quaternion_parts(dtype):
    """(w, n^2) in dtype for every half angle and scale, and their exact float64 values."""
    scale = np.array([1.0, 3.7])[:, None]
    w = (scale * np.cos(_HALF_ANGLES)).astype(dtype).ravel()
    n = (scale * np.sin(_HALF_ANGLES)).astype(dtype).ravel()
    n_sq = (n * n).astype(dtype)
    return w, n_sq


def _mp_terms(w, n_sq):
    """(f, c, g) of `_xla_cpu.log_angle` for mpmath numbers (at the caller's precision)."""
    if n_sq == 0:
        return 2 / w, mpmath.mpf(1), 1 / (3 * w * w)
    n = mpmath.sqrt(n_sq)
    a = mpmath.atan2(n, w)
    c = a * w / n
    return 2 * a / n, c, (1 - c) / n_sq


def _mp_log_angle(w, n_sq):
    """(f, c, g) at 200 digits (1 - c cancels at tiny n), from the given (rounded) w and n^2,
    (3, ...), and their derivatives in w and n^2, (3, 2, ...)."""
    values, derivatives = [], []
    with mpmath.workdps(200):
        for wi, ni in zip(w.tolist(), n_sq.tolist()):
            wi, ni = mpmath.mpf(wi), mpmath.mpf(ni)
            values.append([float(x) for x in _mp_terms(wi, ni)])
            h = mpmath.mpf(10) ** -80
            # One-sided in n^2 (never negative), central in w.
            derivatives.append(
                [
                    [
                        float((_mp_terms(wi + h, ni)[k] - _mp_terms(wi - h, ni)[k]) / (2 * h)),
                        float((_mp_terms(wi, ni + h)[k] - _mp_terms(wi, ni)[k]) / h),
                    ]
                    for k in range(3)
                ]
            )
    return np.array(values).T, np.moveaxis(np.array(derivatives), 0, -1)


def _terms(w, n_sq, fn):
    return jnp.stack(fn(w, n_sq))


_terms_jit = jax.jit(_terms, static_argnums=2)
_terms_jacobian = jax.jit(
    jax.vmap(jax.jacfwd(_terms, argnums=(0, 1)), (0, 0, None)), static_argnums=2
)


@pytest.mark.parametrize("dtype", DTYPES)
def test_log_angle_matches_mpmath(dtype):
    """Values and derivatives of the polynomial form and of its plain twin. Errors of g are
    relative to 1 / |q|^2, its size as the coefficient of `u u^T` in se3.log (1 - c cancels
    between the reduction's bounds in both forms)."""
    from jaxframes import _so3, _xla_cpu

    w, n_sq = _quaternion_parts(dtype)
    expected, expected_grad = _mp_log_angle(w, n_sq)
    w64, n_sq64 = w.astype(np.float64), n_sq.astype(np.float64)
    scales = np.stack([np.abs(expected[0]), np.abs(expected[1]), 1 / (w64**2 + n_sq64)])
    eps = np.finfo(dtype).eps
    args = (jnp.asarray(w), jnp.asarray(n_sq))
    for name, fn in (("polynomial", _xla_cpu.log_angle), ("plain", _so3._log_angle)):
        actual = _terms_jit(*args, fn)
        assert actual.dtype == dtype
        error = np.abs(np.asarray(actual, np.float64) - expected) / scales
        # The plain twin's closed forms cancel just above its series' threshold, its values
        # like eps / theta^2 and its derivatives like eps / theta^4.
        bound, grad_bound = (16, 256) if name == "polynomial" else (1000, 2**20)
        assert np.max(error) < bound * eps, (name, np.max(error, axis=1) / eps)
        grad = np.stack([np.asarray(g, np.float64).T for g in _terms_jacobian(*args, fn)], axis=1)
        grad_scales = np.maximum(np.abs(expected_grad), scales[:, None] / (w64**2 + n_sq64))
        grad_error = np.abs(grad - expected_grad) / grad_scales
        assert np.all(np.isfinite(grad))
        assert np.max(grad_error) < grad_bound * eps, (name, np.max(grad_error, axis=2) / eps)


def test_retract_and_local_are_inverse_and_match_scipy():
    rng = np.random.default_rng(11)
    R0 = Rotation.random(50, random_state=rng)
    delta = rng.normal(size=(50, 3))
    delta *= np.minimum(1.0, 3.0 / np.linalg.norm(delta, axis=-1, keepdims=True))  # |delta| < pi
    R1 = np.asarray(so3.retract(R0.as_matrix(), delta))
    np.testing.assert_allclose(R1, (R0 * Rotation.from_rotvec(delta)).as_matrix(), atol=1e-14)
    np.testing.assert_allclose(np.asarray(so3.local(R0.as_matrix(), R1)), delta, atol=1e-12)
    with pytest.raises(ValueError, match=r"delta must have shape \(\.\.\., 3\)"):
        so3.retract(R0.as_matrix(), delta[:, :2])
